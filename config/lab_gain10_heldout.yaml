# A second lab's bench for the fine-tuning recipe (issue 21): 10 % rms per-actuator gain
# errors like config/lab_gain10.yaml, drawn from another truth seed, never used to tune it.
# An overlay of bench.yaml:
#   scripts/train.py --sac-config config/sac_lab.yaml --bench-config config/bench.yaml \
#       config/lab_gain10_heldout.yaml --run-dir runs/lab_gain10_heldout
/**:
  ros__parameters:
    bench:
      truth:
        gain_rms: 0.1
        seed: 7
