# @package _global_
# Claims study arm: cnn_shallow trained on the scale's simulated dataset with the TV-weighted MSE.
defaults:
  - override /model: cnn_shallow
  - override /loss: tv_mse
