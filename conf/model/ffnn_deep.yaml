# Deep Feed-Forward (docs/reference.md §5): Shallow Feed-Forward + a fourth hidden layer.
defaults:
  - ffnn_shallow
  - _self_

name: ffnn_deep
hidden: [1024, 512, 256, 128]
