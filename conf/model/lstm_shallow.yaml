# Shallow LSTM (docs/reference.md §5, family lstm).
# Mirrors LSTMConfig in src/motorsweep/models/registry.py (same keys and defaults).
name: lstm_shallow
hidden_size: 32
num_layers: 1
head: [256]
dropout: 0.0
