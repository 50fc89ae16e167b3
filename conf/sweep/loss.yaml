# @package _global_
# Table 3 and the SC-SMAPE figure: DiagBiRNN-Skip at W = 100 trained with mse and with tv_mse, per target.
#   python -m motorsweep sweep=loss               CPU scale
#   python -m motorsweep sweep=loss scale=paper   paper scale
# The tv_mse runs are the same configurations as the encdec sweep's DiagBiRNN-Skip runs: when that sweep
# ran first they are found finished and skipped.
defaults:
  - override /scale: cpu
  - override /model: encdec_diag_birnn_skip

sweep: loss

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      loss: mse,tv_mse
      window: "100"
      target: i_d,i_q,torque
      seed: "0"
