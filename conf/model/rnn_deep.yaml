# Deep RNN (docs/reference.md §5): Shallow RNN + a second recurrent layer.
defaults:
  - rnn_shallow
  - _self_

name: rnn_deep
num_layers: 2
