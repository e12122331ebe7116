# Domain randomisation for a policy that needs no calibration (issue 21, item 2): every
# episode's true DM is drawn from its own seed (bench.truth.seed -1), with per-actuator gain
# errors whose rms is uniform in [0, 0.2] (randomise: the 0.2 scaled by U(-1, 1)). The other
# randomised quantities (shift, rotation, magnification, coupling) are 0 in bench.yaml.
# An overlay of bench.yaml:
#   scripts/train.py --bench-config config/bench.yaml config/lab_randomised.yaml ...
/**:
  ros__parameters:
    bench:
      truth:
        gain_rms: 0.2
        randomise: true
        seed: -1
