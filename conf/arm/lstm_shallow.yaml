# @package _global_
# Claims study arm: lstm_shallow trained on the scale's simulated dataset with the TV-weighted MSE.
defaults:
  - override /model: lstm_shallow
  - override /loss: tv_mse
