# A lab's bench with two dead actuators (issue 21): active actuators 20 and 41 do not move
# (the README's 20-seed truth table uses the same pair), the same for every episode.
# An overlay of bench.yaml (see config/lab_gain10.yaml).
/**:
  ros__parameters:
    bench:
      truth:
        dead_actuators: [20, 41]
        seed: 424242
