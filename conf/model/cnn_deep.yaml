# Deep CNN (docs/reference.md §5): Shallow CNN + a fourth convolution.
defaults:
  - cnn_shallow
  - _self_

name: cnn_deep
channels: [64, 128, 256, 256]
kernels: [10, 7, 5, 3]
strides: [3, 2, 1, 1]
