# Simulated bench of Castaneda-Medina et al. (ONERA / Obs. Paris), "Reinforcement learning
# for post-coronagraphic wavefront control". SI units (REP-103) unless the name says px or
# lambda/D. This file is both the core's configuration (darkhole_ros.optics.load_config)
# and a ROS 2 parameter file (--ros-args --params-file config/bench.yaml).
# Each parameter's comment (on its line, or the lines right above it) is also its ROS parameter
# description (ros2 param describe).
/**:
  ros__parameters:
    bench:
      wavelength: 5.0e-7          # [m] monochromatic wavelength
      precision: single           # propagation precision: single (complex64) | double (complex128)
      pupil:
        diameter_px: 80           # [px] pupil diameter: circular, unobstructed, centred between pixels
        lyot_stop_ratio: 1.0      # Lyot-stop / pupil diameter (paper silent: full size)
      dm:
        actuators_across: 8       # actuators per side of the square grid spanning the pupil (8: pitch 10 px)
        coupling: 0.15            # Gaussian influence function at one pitch
        grid_offset_px: [1.0, 0.0]  # [px] (x, y) actuator-grid registration offset; gives 62 active
        active_threshold: 0.03    # an actuator is active above this in-pupil influence volume / the largest
        max_stroke: 1.0e-7        # [m] OPD limit per actuator, clamped by the DM driver
      coronagraph:
        model: fqpm               # coronagraph: fqpm (paper: FQPM on the aberrated light) | ideal | physical
        fqpm_sampling: 32.0       # [samples per lambda/D] FQPM intermediate focal plane (converged, README)
        fqpm_field_radius: 40.0   # [lambda/D] half-width of the FQPM focal plane (full pupil band)
      detector:
        size_px: 48               # [px] camera width and height (16 lambda/D field of view)
        sampling: 3.0             # [px per lambda/D] camera sampling
      dark_hole:
        shape: square             # dark-hole shape: square | circle
        outer_radius: 4.0         # [lambda/D] dark-hole outer radius (square: |x|, |y| <= 4, 576 pixels)
        inner_radius: 0.0         # [lambda/D] dark-hole inner radius
        side: both                # dark-hole side: both | left | right
      aberration:
        rms: 0.1                  # [rad] static aberration RMS over the pupil, piston removed
        psd_knee: 4.3             # aberration PSD knee rho_c, in FFT bins of the actuator grid
        # aberration basis: all, the paper's 8x8 influence-function basis (the 2 inactive actuators'
        # in-pupil tails leave a loop floor of 1.4e-11 with fqpm) | active, only the 62 controlled ones
        # (no floor)
        basis: all
      noise:
        snr: .inf                 # mean dark-hole Poisson SNR; .inf = noiseless
      truth:                      # how the bench differs from the controllers' model (issue 13)
        dm_shift_px: [0.0, 0.0]   # [px] (x, y) true actuator grid minus the model's
        dm_rotation_deg: 0.0      # [deg] true DM grid rotation about the pupil centre
        dm_magnification: 1.0     # true actuator pitch / the model's
        dm_coupling: 0.0          # true influence at one pitch; 0 = the model's
        gain_rms: 0.0             # rms of the per-actuator relative gain errors
        # dead_actuators: [3, 17] # active-actuator indices that do not move (none when absent)
        drift_rms: 0.0            # [rad] rms of the aberration added after each correction step
        randomise: false          # domain randomisation, per episode: shift, rotation, magnification, coupling, gains x U(-1, 1)
        coronagraph: ''           # the true coronagraph model (fqpm | ideal | physical); '' = the model's
        fqpm_phase_error: 0.0     # [rad] error of the true mask's pi phase step
        read_noise: 0.0           # [e- rms per pixel per exposure] (needs a finite noise.snr)
        dark_current: 0.0         # [e- per pixel per exposure], dark-subtracted (its noise remains)
        jitter_rms: 0.0           # [lambda/D rms per axis] tip-tilt of each exposure
        seed: -1                  # true DM drawn from: -1 each episode's seed; >= 0 this seed, once (one lab bench)
