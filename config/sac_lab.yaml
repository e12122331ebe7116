# Fine-tuning on one lab's bench (issue 21): the residual formulation (the untrained policy is
# PWP+EFC with the nominal model) learnt from the reward on a bench that is not the model,
# with the fix the plain run measured (issue 19): a greedy critic and a constant learning rate.
#   scripts/train.py --sac-config config/sac_lab.yaml --bench-config config/bench.yaml \
#       config/lab_gain10.yaml --run-dir runs/lab_gain10
DarkHole-v0:
  n_timesteps: 100000             # SAC interactions (5 bench exposures each)
  policy: ContrastPolicy          # SB3 SAC with the physics-shaped critic (rl/critic.py)
  learning_rate: 1.0e-3
  buffer_size: 100000             # every interaction; x 64 float32, twice: 51 MB
  batch_size: 128
  learning_starts: 1000           # uniform random actions before (SB3), teaching the critic
  gamma: 0.0                      # greedy: the reward credits each step's own improvement
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: 0.001                 # fixed: the automatic target (-62) would widen the noise
  replay_buffer_kwargs:           # the 5-step episode is the task: its end is terminal. SB3's
    handle_timeout_termination: false  # default bootstraps past it from Q(s_5), a state never
                                  # acted in, and the critic diverged (docs/rl_critic.md)
  policy_kwargs:
    net_arch: {pi: [], qf: [64, 64]}  # a linear actor; qf: the critic's value head g (3 inputs)
    actuator_neighbourhood: 1.5   # [pitches] each action reads its 8 neighbours' EFC increment (rl/critic.py)
  # --- darkhole_ros extras (not SAC arguments) ---
  behaviour_cloning:              # warm start from simulator labels (rl/bc.py); 0 episodes: none
    episodes: 0
    epochs: 150
    batch_size: 256
    learning_rate: 1.0e-3
    loss: contrast                # contrast: |G e|^2 / |G a*|^2 (rl/bc.py contrast_metric) | mse
    excess_floor: 1.0             # contrast loss denominators floored at this x their median
  training:
    n_envs: 1
    exploration_log_std: -3.5     # initial pre-tanh std 0.03 action units in every state
    actor_warmup_steps: 2000      # critic-only updates after learning_starts (actor frozen)
    actor_learning_rate_factor: 1.0
    final_learning_rate_factor: 1.0   # constant
    eval_freq: 10000              # interactions between evaluations (SB3 EvalCallback)
    eval_seeds: 20                # held-out seeds 0..N-1 (training draws 63-bit seeds)
    checkpoint_freq: 10000        # interactions between checkpoints (SB3 CheckpointCallback)
    save_replay_buffer: true      # a resumed run keeps its buffer (51 MB per checkpoint)
