# @package _global_
# Claims study arm: rnn_shallow trained on the scale's simulated dataset with the TV-weighted MSE.
defaults:
  - override /model: rnn_shallow
  - override /loss: tv_mse
