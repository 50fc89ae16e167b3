# Shallow RNN (docs/reference.md §5, family rnn).
# Mirrors RNNConfig in src/motorsweep/models/registry.py (same keys and defaults).
name: rnn_shallow
hidden_size: 32
num_layers: 1
nonlinearity: relu
head: [256]
dropout: 0.0
