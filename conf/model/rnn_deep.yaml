# Deep RNN (docs/reference.md §5, family rnn).
# Mirrors RNNDeepConfig in src/motorsweep/models/registry.py (same keys and defaults).
name: rnn_deep
hidden_size: 32
num_layers: 2
nonlinearity: relu
head: [256]
dropout: 0.0
