# The adaptive model with a fresh gain fit each episode (no calibration, no memory: the
# policy that needs no calibration, issue 21 item 2) needs a stronger prior than a lab's
# fit carried over many episodes (wfsc.yaml's 0.1): measured on 20 seeds, step 5 / step 2,
#   regularisation 0.1: 10 % gains 4.8e-9, unperturbed step 2 1.3e-9 (nominal 6.7e-8, 7.2e-11)
#   regularisation 1:   1.8e-9, 1.9e-10;  10: 1.7e-8, 7.4e-11;  100: 6.3e-8, 7.2e-11
# An overlay of wfsc.yaml:
#   scripts/train.py --wfsc-config config/wfsc.yaml config/wfsc_adaptive_fresh.yaml --proposal adaptive ...
/**:
  ros__parameters:
    wfsc:
      adaptive:
        regularisation: 1.0
