# Deep CNN (docs/reference.md §5, family cnn).
# Mirrors CNNDeepConfig in src/motorsweep/models/registry.py (same keys and defaults).
name: cnn_deep
channels: [64, 128, 256, 256]
kernels: [10, 7, 5, 3]
strides: [3, 2, 1, 1]
head: [128]
dropout: 0.0
