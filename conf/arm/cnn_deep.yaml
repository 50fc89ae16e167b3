# @package _global_
# Claims study arm: cnn_deep trained on the scale's simulated dataset with the TV-weighted MSE.
defaults:
  - override /model: cnn_deep
  - override /loss: tv_mse
