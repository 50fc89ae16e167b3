# Shallow RNN (docs/reference.md §5) and the rnn family's defaults: rnn_deep starts from this file
# and changes what it lists. RNNConfig (models/registry.py) types the keys.
name: rnn_shallow
hidden_size: 32
num_layers: 1
nonlinearity: relu
head: [256]
dropout: 0.0
