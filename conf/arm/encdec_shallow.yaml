# @package _global_
# Claims study arm: encdec_shallow trained on the scale's simulated dataset with the TV-weighted MSE.
defaults:
  - override /model: encdec_shallow
  - override /loss: tv_mse
