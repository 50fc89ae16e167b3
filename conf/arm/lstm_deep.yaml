# @package _global_
# Claims study arm: lstm_deep trained on the scale's simulated dataset with the TV-weighted MSE.
defaults:
  - override /model: lstm_deep
  - override /loss: tv_mse
