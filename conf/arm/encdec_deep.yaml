# @package _global_
# Claims study arm: encdec_deep trained on the scale's simulated dataset with the TV-weighted MSE.
defaults:
  - override /model: encdec_deep
  - override /loss: tv_mse
