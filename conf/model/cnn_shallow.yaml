# Shallow CNN (docs/reference.md §5) and the cnn family's defaults: cnn_deep starts from this file
# and changes what it lists. CNNConfig (models/registry.py) types the keys.
name: cnn_shallow
channels: [64, 128, 256]
kernels: [10, 7, 5]
strides: [3, 2, 1]
head: [128]
dropout: 0.0
