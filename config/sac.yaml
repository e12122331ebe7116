# SAC hyperparameters in the rl-baselines3-zoo layout (hyperparams/sac.yml: one entry per
# environment id, SB3 SAC keyword arguments plus n_timesteps and policy), with this
# project's training extras in their own sections. Read by scripts/train.py.
DarkHole-v0:
  n_timesteps: 30000              # SAC fine-tuning interactions after the warm start
  policy: MlpPolicy
  learning_rate: 1.0e-4
  buffer_size: 50000              # x 2944 float32 observations: 0.6 GB with the option below
  optimize_memory_usage: true     # next observations not stored twice
  replay_buffer_kwargs:
    # Required by optimize_memory_usage; the 5th step ends the task, so it is terminal anyway.
    handle_timeout_termination: false
  batch_size: 256
  learning_starts: 1000           # uniform random actions before (SB3), teaching the critic
  gamma: 0.95                     # 5-step episodes
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: 0.001                 # fixed: the automatic target (-62) would widen the noise
  policy_kwargs:
    net_arch: [256, 256]
    log_std_init: -3.0            # pre-tanh std 0.05 action units at the start
    share_features_extractor: true
    features_extractor_class: LinearFeatures
    features_extractor_kwargs: {features_dim: 128}
  # --- darkhole_ros extras (not SAC arguments) ---
  behaviour_cloning:
    episodes: 4000                # labelled episodes of 5 steps (20000 interactions)
    epochs: 150
    batch_size: 256
    learning_rate: 1.0e-3
    loss: contrast                # contrast: |G e|^2 / |G a*|^2 (rl/bc.py contrast_metric) | mse
    excess_floor: 1.0             # contrast loss denominators floored at this x their median
  training:
    n_envs: 1
    actor_warmup_steps: 5000      # critic-only updates after learning_starts (actor frozen)
    actor_learning_rate_factor: 0.01  # actor lr = this x learning_rate (rl/training.py FineTuneSAC)
    eval_freq: 2500               # interactions between evaluations
    eval_seeds: 20                # held-out seeds 0..N-1 (training draws others)
    checkpoint_freq: 2500         # interactions between resumable checkpoints
  ensemble:                       # scripts/build_ensemble.py (rl/ensemble.py): the shipped policy
    # members: the SAC zips given on the command line, then the noise-gated linear experts
    gated:                        # rl/gated.py: one closed-form ridge fit of the first-step labels per SNR
      snrs: [.inf, 300.0, 100.0, 30.0, 10.0]  # noiseless first, then decreasing
      fade_out_snr: 3.0           # the member's output has faded to 0 (= EFC) at this SNR
      band_margin: 1.2            # noise band: above band_margin / sampling cycles per pixel
      regularisation: 1.0e-7      # ridge: x tr(Gram)/(n+1)
    first_step: [0, 1, 2, 2]      # members averaged (pre-tanh) at the first step; repeats weigh
    later_steps: [0]              # members averaged at later steps
    critic_net_arch: [64, 64]     # unused (no SAC fine-tuning of the ensemble), kept small
