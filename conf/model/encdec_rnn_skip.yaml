# RNN-Skip (docs/reference.md §5): Shallow EncDec + an RNN on each skip connection.
defaults:
  - encdec_shallow
  - _self_

name: encdec_rnn_skip
skip: recurrent
