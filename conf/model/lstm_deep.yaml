# Deep LSTM (docs/reference.md §5, family lstm).
# Mirrors LSTMDeepConfig in src/motorsweep/models/registry.py (same keys and defaults).
name: lstm_deep
hidden_size: 32
num_layers: 2
head: [256]
dropout: 0.0
