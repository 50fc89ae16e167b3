# @package _global_
# Claims study arm: ffnn_deep trained on the scale's simulated dataset with the TV-weighted MSE.
defaults:
  - override /model: ffnn_deep
  - override /loss: tv_mse
