# One lab's bench (issue 21): the true DM has 10 % rms per-actuator gain errors, drawn once
# from truth seed 424242 (the robustness study's LAB_TRUTH_SEED), the same for every episode.
# An overlay of bench.yaml (ROS merges parameter files in order; so does --bench-config):
#   scripts/train.py --bench-config config/bench.yaml config/lab_gain10.yaml ...
/**:
  ros__parameters:
    bench:
      truth:
        gain_rms: 0.1
        seed: 424242
