# @package _global_
# Claims study arm (C3): DiagBiRNN-Skip trained with plain MSE, against its tv_mse arm.
defaults:
  - override /model: encdec_diag_birnn_skip
  - override /loss: mse
