# Shallow Feed-Forward (docs/reference.md §5, family ffnn).
# Mirrors FFNNConfig in src/motorsweep/models/registry.py (same keys and defaults).
name: ffnn_shallow
hidden: [1024, 512, 256]
dropout: 0.5
dropout_after: [1]
