# Shallow EncDec (docs/reference.md §5) and the encdec family's defaults: the other five encdec_*
# models start from this file and change what they list. EncDecConfig (models/registry.py) types the keys.
name: encdec_shallow
channels: [32, 64, 128, 256]
kernels: [10, 7, 5, 3]
strides: [1, 1, 1, 1]
skip: none
recurrence: rnn
bidirectional: false
diag_shared: true
diag_u_std: 0.01
diag_impl: fast
