# BiRNN-Skip (docs/reference.md §5): Shallow EncDec + a bidirectional RNN on each skip connection.
defaults:
  - encdec_shallow
  - _self_

name: encdec_birnn_skip
skip: recurrent
bidirectional: true
