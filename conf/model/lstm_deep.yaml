# Deep LSTM (docs/reference.md §5): Shallow LSTM + a second recurrent layer.
defaults:
  - lstm_shallow
  - _self_

name: lstm_deep
num_layers: 2
