# The paper's formulation from scratch (rl.formulation: plain; increment = rl.stroke x action),
# learnt from the reward alone, with the fixes measured on the learning ladder (issue 19): a
# greedy critic (gamma 0: the paper's reward already credits each step's own improvement), a
# learning rate falling only to 10 % (to 1 % starved the critic; constant, Adam's noise stayed),
# an exploration width that is not learnt (learnt, it collapsed 30x below what the critic
# needs to locate the best action), an actor that reads only the EFC increment, with no offset
# (an offset's error does not shrink with the field), and actions along the dark-hole field's
# directions (rl.action_basis: field, --action-basis field: in the actuator basis a map error
# leaks the later steps' weak-direction increments into the strong directions); four envs
# stepped together, still one update per interaction (SB3's loop then runs once per four
# interactions: the throughput of issue 19's target 3). Same layout as sac.yaml.
#   scripts/train.py --formulation plain --action-basis field --sac-config config/sac_plain.yaml --run-dir runs/plain
DarkHole-v0:
  n_timesteps: 300000
  policy: ContrastPolicy          # SB3 SAC with the physics-shaped critic (rl/critic.py)
  learning_rate: 1.0e-3
  buffer_size: 300000             # x 64 float32 (observation: compact), twice: 0.15 GB in memory
  batch_size: 128
  learning_starts: 1000
  gamma: 0.0                      # 0.95 (the last run): 2.5e-5 at 6e4; 0.5: 8.8e-7; 0: 6.4e-8
  tau: 0.005
  train_freq: 1
  gradient_steps: -1              # SB3: one update per interaction collected (n_envs per env step)
  ent_coef: 0.001
  replay_buffer_kwargs:           # the episode's end is terminal, as in sac.yaml (runs/plain's
    handle_timeout_termination: false  # 6e4 interactions were made before, bootstrapping past it)
  policy_kwargs:
    net_arch: {pi: [], qf: [64, 64]}  # a linear actor: its error stays relative at every depth
    actuator_neighbourhood: .inf  # its mean (and the critic's best action) read the EFC increment alone
  behaviour_cloning:              # no warm start: the reward alone
    episodes: 0
    epochs: 150
    batch_size: 256
    learning_rate: 1.0e-3
    loss: contrast
    excess_floor: 1.0
  training:
    n_envs: 4                     # copies stepped together: SB3's loop runs once per 4 interactions
    exploration_log_std: -3.84    # 0.65 nm per field direction at 1e-4 (actuator basis: -3.1, the same field power) ...
    exploration_contrast_power: 0.5   # ... falling with the field amplitude
    learn_exploration: false      # held there (learnt, 0.04 nm at 200 nm per unit: rung (b) 1.6x worse)
    actor_warmup_steps: 2000
    actor_learning_rate_factor: 1.0
    final_learning_rate_factor: 0.1   # 10 % at n_timesteps (rung (b) at 1e5: constant 2.8x, 3 % 1.3x worse)
    eval_freq: 20000
    eval_seeds: 20
    checkpoint_freq: 20000
    save_replay_buffer: true      # 0.15 GB per checkpoint: a resumed run keeps its buffer
