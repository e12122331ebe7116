# The paper's formulation from scratch (rl.formulation: plain; increment = rl.stroke x action),
# learnt from the reward alone: issue 11's first target. Same layout as sac.yaml.
#   scripts/train.py --formulation plain --sac-config config/sac_plain.yaml --run-dir runs/plain
DarkHole-v0:
  n_timesteps: 300000
  policy: ContrastPolicy          # SB3 SAC with the physics-shaped critic (rl/critic.py)
  learning_rate: 1.0e-3
  buffer_size: 300000             # x 64 float32 (observation: compact), twice: 0.15 GB in memory
  batch_size: 128
  learning_starts: 1000
  gamma: 0.95
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: 0.001
  replay_buffer_kwargs:           # the episode's end is terminal, as in sac.yaml (runs/plain's
    handle_timeout_termination: false  # 6e4 interactions were made before, bootstrapping past it)
  policy_kwargs:
    net_arch: {pi: [], qf: [64, 64]}  # a linear actor: its error stays relative at every depth
  training:
    exploration_log_std: -3.1     # 0.045 x 30 nm = 1.4 nm rms at 1e-4 contrast ...
    exploration_contrast_power: 0.5   # ... falling with the field amplitude
    actor_warmup_steps: 2000
    actor_learning_rate_factor: 1.0
    final_learning_rate_factor: 0.01  # exponential decay: coarse first, precise at the end
    eval_freq: 10000
    eval_seeds: 20
    checkpoint_freq: 10000
