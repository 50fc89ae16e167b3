# Shallow CNN (docs/reference.md §5, family cnn).
# Mirrors CNNConfig in src/motorsweep/models/registry.py (same keys and defaults).
name: cnn_shallow
channels: [64, 128, 256]
kernels: [10, 7, 5]
strides: [3, 2, 1]
head: [128]
dropout: 0.0
