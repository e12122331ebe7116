# Wavefront sensing and control (PWP + EFC) of the simulated bench; same SI conventions as
# config/bench.yaml. This file is both the core's configuration
# (darkhole_ros.wfsc.load_wfsc_config) and a ROS 2 parameter file
# (--ros-args --params-file config/wfsc.yaml). ROS 2 arrays are flat and homogeneous.
# Each parameter's comment (on its line, or the lines right above it) is also its ROS parameter
# description (ros2 param describe) and its entry in the dataclass docstrings (help(WfscConfig)):
# the one place its meaning is written (a parameter left out: a commented-out line).
/**:
  ros__parameters:
    wfsc:
      steps: 5                    # correction steps per episode (paper: 5), the RL episodes' too
      pwp:
        # One single-actuator poke per probe: indices into the active-actuator vector (row-major over
        # the 8x8 grid, 62 active).
        # 27 and 35 are the vertically adjacent pair right of the pupil centre: single
        # central pokes as in Asterix; see darkhole_ros/wfsc/estimation.py for the choice.
        probe_actuators: [27, 35]
        probe_amplitude: 2.0e-8   # [m] OPD of each signed probe (paper: 20 nm)
        probe_model: flat         # model probe fields: flat (paper: iC[A phi_k] at flat DM) | relinearised (at the current DM)
        max_condition: 100.0      # largest trusted per-pixel probe-matrix condition number (others invalid, estimate 0)
      efc:
        # EFC regularisation of the SVD of the real dark-hole Jacobian: tikhonov (singular values filtered
        # by s / (s^2 + alpha^2)) | truncation (modes with s^2 < alpha^2 dropped)
        regularisation: tikhonov
        # log10(alpha^2 / s_max^2) per step, the last entry repeating (FALCO's log10reg schedules).
        schedule: [-6.0]
        gain: 1.0                 # loop gain on the EFC increment
        relinearise: false        # rebuild the Jacobian at the current DM command every step, not at flat DM (~30 ms a step)
      iefc:                       # implicit EFC on the same probes: calibrated on the bench, no model
        poke_amplitude: 2.0e-8    # [m] OPD of each signed calibration poke
        calibration_rounds: 3     # calibrations: at flat DM, then after each dig around the state it reached
        calibration_steps: 5      # iEFC steps of each calibration dig
        calibration_schedule: [-3.5]  # Tikhonov log10(alpha^2 / s_max^2) of the calibration digs, per step
        schedule: [-3.0, -4.0]    # Tikhonov log10(alpha^2 / s_max^2) of the loop, per step (the last repeating)
        gain: 1.0                 # loop gain on the iEFC increment
      adaptive:                   # PWP + EFC whose DM gains are fitted from the loop's own field changes
        regularisation: 0.1       # weight of the fit's prior (gains 1) relative to the first step's mean normal-matrix diagonal
