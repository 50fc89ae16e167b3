# Shallow LSTM (docs/reference.md §5) and the lstm family's defaults: lstm_deep starts from this
# file and changes what it lists. LSTMConfig (models/registry.py) types the keys.
name: lstm_shallow
hidden_size: 32
num_layers: 1
head: [256]
dropout: 0.0
