# @package _global_
# Claims study arm: encdec_rnn_skip trained on the scale's simulated dataset with the TV-weighted MSE.
defaults:
  - override /model: encdec_rnn_skip
  - override /loss: tv_mse
