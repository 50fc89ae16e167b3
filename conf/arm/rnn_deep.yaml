# @package _global_
# Claims study arm: rnn_deep trained on the scale's simulated dataset with the TV-weighted MSE.
defaults:
  - override /model: rnn_deep
  - override /loss: tv_mse
