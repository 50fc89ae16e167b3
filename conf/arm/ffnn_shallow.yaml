# @package _global_
# Claims study arm: ffnn_shallow trained on the scale's simulated dataset with the TV-weighted MSE.
defaults:
  - override /model: ffnn_shallow
  - override /loss: tv_mse
