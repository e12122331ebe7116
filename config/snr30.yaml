# Photon noise at the paper's SNR 30 (mean dark-hole Poisson SNR of one exposure), as an
# overlay of bench.yaml for the in-process studies, e.g. the lab bench's baselines at SNR 30:
#   scripts/robustness.py --perturbation gain --levels 0.1 --seeds 20 \
#       --bench-config config/bench.yaml config/snr30.yaml --json docs/lab_gain10_snr30_baselines.json
# (training states it with --snr 30, which sets rl.snr.)
/**:
  ros__parameters:
    bench:
      noise:
        snr: 30.0
