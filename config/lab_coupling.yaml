# A lab's bench whose DM couples more than its model (issue 21): true influence 0.20 at one
# pitch against the model's 0.15 (bench.dm.coupling), the same for every episode.
# An overlay of bench.yaml (see config/lab_gain10.yaml).
/**:
  ros__parameters:
    bench:
      truth:
        dm_coupling: 0.2
        seed: 424242
