# Deep Feed-Forward (docs/reference.md §5, family ffnn).
# Mirrors FFNNDeepConfig in src/motorsweep/models/registry.py (same keys and defaults).
name: ffnn_deep
hidden: [1024, 512, 256, 128]
dropout: 0.5
dropout_after: [1]
