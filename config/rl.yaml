# RL wavefront control (paper, "RL-based wavefront control"): the gymnasium environment
# and the action/observation conventions of training (darkhole_ros.rl.load_rl_config,
# scripts/train.py --rl-config). A trained policy keeps a copy of this section in its zip,
# and the ROS rl_policy node reads that copy, not this file: a policy acts only with the
# conventions it was trained with. SI units. The episode length is wfsc.steps (config/wfsc.yaml).
# Each parameter's comment (on its line, or the lines right above it) is its entry in help(RLConfig).
/**:
  ros__parameters:
    rl:
      # residual: increment = EFC increment + kappa * max(rms(EFC increment), min_scale) * action
      #           (the untrained, zero-output policy is exactly PWP+EFC);
      # plain:    increment = stroke * action (the paper's formulation)
      formulation: residual
      # paper:   science image, estimate, estimate change, EFC increment, 2 scale scalars
      #          (5 n_dh + n_act + 2 = 2944 entries);
      # compact: EFC increment and the 2 scalars (n_act + 2 = 64 entries; ~10x cheaper SAC updates);
      # see rl/observation.py
      observation: compact
      kappa: 2.0                  # residual action scale, in units of the EFC increment's rms
      stroke: 3.0e-8              # [m] plain action scale per actuator (10 nm clips step-1 EFC: 1.9)
      # plain actions' axes: actuators (increment = stroke * action, the paper's) | field (increment =
      # stroke * T action, T = s_max (G^T G + alpha^2)^(-1/2) on the model's dark-hole Jacobian G: one
      # action unit moves the dark-hole field by stroke * s_max along every direction stronger than
      # alpha; rl/observation.py)
      action_basis: actuators
      # log10(alpha^2 / s_max^2) of the field basis: -3 amplifies an isotropic action 11x per actuator
      # (at most 32x; -4: 25x and 99x, whose exploration left the linear regime, docs/rl_map_error.md)
      field_regularisation: -3.0
      min_scale: 1.0e-13          # [m] floor of the residual action scale (EFC increment ~ 0)
      divergence_factor: 10.0     # early termination: noiseless dark-hole contrast above this * its initial value
      observation_clip: 100.0     # normalised observation entries are clipped to +-this
      snr: .nan                   # photon-noise SNR of the episodes; .nan keeps bench.noise.snr
      # whose EFC increment the observation holds and the residual adds to: nominal (PWP+EFC on
      # the model) | adaptive (on the model whose DM gains each episode fits from its own steps: a
      # fresh fit, no calibration; wfsc/adaptive.py)
      proposal: nominal
      # -1: a new aberration each episode (the task); a seed >= 0: every episode, training and
      # evaluation alike, on that one aberration (the learning ladder's first rung, darkhole-ladder)
      aberration_seed: -1
