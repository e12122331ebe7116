# SAC hyperparameters in the rl-baselines3-zoo layout (hyperparams/sac.yml: one entry per
# environment id, SB3 SAC keyword arguments plus n_timesteps and policy), with this
# project's extras in two typed sections (darkhole_ros.rl.config: BehaviourCloningConfig,
# TrainingConfig). Read by scripts/train.py; `make policy` trains the shipped policy with it.
# In those two sections each key's comment (on its line, or the lines right above it) is its
# entry in the class's docstring (help(TrainingConfig)).
DarkHole-v0:
  n_timesteps: 30000              # SAC interactions (after the warm start, if any)
  policy: ContrastPolicy          # SB3 SAC with the physics-shaped critic (rl/critic.py)
  learning_rate: 3.0e-4
  buffer_size: 30000              # every interaction; x 64 float32 (observation: compact), twice: 15 MB
  batch_size: 128
  learning_starts: 2000           # uniform random actions before (SB3), teaching the critic
  gamma: 0.95                     # 5-step episodes
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: 0.001                 # fixed: the automatic target (-62) would widen the noise
  replay_buffer_kwargs:           # the 5-step episode is the task: its end is terminal. SB3's
    handle_timeout_termination: false  # default bootstraps past it from Q(s_5), a state never
                                  # acted in, and the critic diverged (docs/rl_critic.md)
  policy_kwargs:
    net_arch: {pi: [], qf: [64, 64]}  # a linear actor; qf: the critic's value head g (3 inputs)
  # --- darkhole_ros extras (not SAC arguments) ---
  behaviour_cloning:              # warm start of the actor from simulator labels (rl/bc.py)
    episodes: 0                   # labelled episodes (wfsc.steps labels each); 0: no warm start
    epochs: 150                   # passes over the labels
    batch_size: 256               # labels per Adam step
    learning_rate: 1.0e-3         # initial Adam learning rate (decayed linearly to 0)
    # contrast: the first-order contrast the action error leaves, |G e|^2 / |G a*|^2 (rl/bc.py
    # contrast_metric) | mse: the squared action error
    loss: contrast
    excess_floor: 1.0             # contrast loss denominators floored at this x their median
  training:
    n_envs: 1                     # environment copies stepped per SAC update
    exploration_log_std: -3.5     # initial pre-tanh log std of the actor at contrast 1e-4 (-3.5: 0.03 action units)
    # exploration_contrast_power: 0.5  # initial std ~ C_m ** this (absent: 0, alike in every state; > 0 needs a linear actor)
    # learn_exploration: false    # the std stays the initial one (absent: true, SAC learns it; false: the entropy term moves only the mean)
    # critic-only updates after learning_starts (actor frozen): the critic learns PWP+EFC's values
    # before it may move the actor
    actor_warmup_steps: 20000
    actor_learning_rate_factor: 0.01  # actor lr = this x learning_rate (rl/training.py FineTuneSAC)
    final_learning_rate_factor: 0.01  # both rates fall exponentially to this x their start at n_timesteps (1: constant)
    eval_freq: 10000              # interactions between evaluations (SB3 EvalCallback)
    eval_seeds: 20                # held-out seeds 0..N-1 (training draws 63-bit seeds)
    checkpoint_freq: 10000        # interactions between checkpoints (SB3 CheckpointCallback)
    save_replay_buffer: false     # true: checkpoints also write the replay buffer (buffer_size observations, twice)
