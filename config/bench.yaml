# Simulated bench of Castaneda-Medina et al. (ONERA / Obs. Paris), "Reinforcement learning
# for post-coronagraphic wavefront control". SI units (REP-103) unless the name says px or
# lambda/D. This file is both the core's configuration (darkhole_ros.optics.load_config)
# and a ROS 2 parameter file (--ros-args --params-file config/bench.yaml).
# Each parameter's comment (on its line, or the lines right above it) is also its ROS parameter
# description (ros2 param describe) and its entry in the dataclass docstrings (help(BenchConfig)):
# the one place its meaning is written (a parameter left out: a commented-out line).
/**:
  ros__parameters:
    bench:
      wavelength: 5.0e-7          # [m] monochromatic wavelength
      precision: single           # propagation precision: single (complex64, fast) | double (complex128)
      pupil:
        diameter_px: 80           # [px] pupil diameter (the array's width): circular, unobstructed, centred between pixels
        lyot_stop_ratio: 1.0      # Lyot-stop / pupil diameter (paper silent: full size)
      dm:
        actuators_across: 8       # actuators per side of the square grid spanning the pupil (8: pitch 10 px)
        coupling: 0.15            # Gaussian influence function's value one pitch from its actuator
        # [px] (x, y) shift of the actuator grid from the pupil centre: this registration gives the
        # paper's 62 active actuators (a centred 8x8 grid is four-fold symmetric: 60 or 64)
        grid_offset_px: [1.0, 0.0]
        active_threshold: 0.03    # an actuator is active above this in-pupil influence volume / the largest
        max_stroke: 1.0e-7        # [m] OPD limit per actuator, clamped by the DM driver
      coronagraph:
        # coronagraph: fqpm, the paper's simulator (the sampled FQPM and Lyot stop on the field minus its
        # projection on the unaberrated pupil mode: a flat wavefront gives exactly no light, the mask
        # still acts on the aberrated light) | ideal (that projection removed, no mask) | physical (the
        # whole field through the sampled FQPM: its own diffraction residual sets a floor)
        model: fqpm
        fqpm_sampling: 32.0       # [samples per lambda/D] FQPM intermediate focal plane (converged, README)
        fqpm_field_radius: 40.0   # [lambda/D] half-width of the FQPM focal plane, <= diameter_px / 2 (the pupil's full band)
      detector:
        size_px: 48               # [px] camera width and height (16 lambda/D field of view)
        sampling: 3.0             # [px per lambda/D] camera sampling
      dark_hole:
        shape: square             # dark-hole shape: square (max(|x|, |y|) <= radius) | circle (hypot(x, y) <= radius)
        outer_radius: 4.0         # [lambda/D] dark-hole outer radius (square: |x|, |y| <= 4, 576 pixels)
        inner_radius: 0.0         # [lambda/D] dark-hole inner radius, same metric as the shape (closer pixels excluded)
        side: both                # dark-hole side: both | left (x < 0) | right (x > 0)
      aberration:
        rms: 0.1                  # [rad] static aberration RMS over the pupil, piston removed
        psd_knee: 4.3             # knee rho_c of the aberration PSD 1 / (1 + (rho / rho_c)^2), in FFT bins of the actuator grid
        # aberration basis: all, the paper's 8x8 influence-function basis (the 2 inactive actuators'
        # in-pupil tails are a phase the DM cannot cancel: a median loop floor of 1.4e-11 with fqpm,
        # 7.9e-11 with ideal) | active, only the 62 controlled ones
        # (no floor)
        basis: all
      noise:
        snr: .inf                 # mean dark-hole Poisson SNR <sqrt(I beta N_tel)>_DH (paper); .inf = noiseless
      truth:                      # how the bench differs from the controllers' model (issue 13)
        dm_shift_px: [0.0, 0.0]   # [px] (x, y) true actuator grid minus the model's
        dm_rotation_deg: 0.0      # [deg] true DM grid rotation about the pupil centre
        dm_magnification: 1.0     # true actuator pitch / the model's (the influence functions scale with it)
        dm_coupling: 0.0          # true influence at one pitch; 0 = the model's dm.coupling
        gain_rms: 0.0             # rms of the per-actuator relative gain errors e_k (true OPD = (1 + e_k) u_k)
        # dead_actuators: [3, 17] # active-actuator indices that do not move (gain 0; none when absent)
        drift_rms: 0.0            # [rad] pupil rms of the aberration added after each step (a random walk, static PSD)
        # domain randomisation: at each reset the shift, rotation, magnification and coupling errors and
        # the gain errors are each multiplied by a factor drawn from U(-1, 1) (the gain rms is then
        # uniform in [0, gain_rms])
        randomise: false
        coronagraph: ''           # the true coronagraph model (fqpm | ideal | physical); '' = the model's
        fqpm_phase_error: 0.0     # [rad] error of the true mask's pi phase step (fqpm, physical)
        read_noise: 0.0           # [e- rms per pixel per exposure] read noise (needs a finite noise.snr: the photon budget)
        dark_current: 0.0         # [e- per pixel per exposure], dark-subtracted: its noise remains (needs a finite noise.snr)
        jitter_rms: 0.0           # [lambda/D rms per axis] tip-tilt of each exposure, drawn per image
        # where the true DM (gains, geometry, randomised factors) is drawn from: -1, each episode's reset
        # seed (a new DM every episode); >= 0, this seed, once for every episode (a lab's one bench,
        # calibrated once); the drift, jitter and detector streams stay the episode's
        seed: -1
