# DiagBiRNN-Skip (docs/reference.md §5): Shallow EncDec + the diagonal bidirectional RNN (a weight
# per channel, not a matrix) on each skip connection.
defaults:
  - encdec_shallow
  - _self_

name: encdec_diag_birnn_skip
skip: recurrent
recurrence: diag
bidirectional: true
