# RNN-Skip (docs/reference.md §5, family encdec).
# Mirrors EncDecRNNSkipConfig in src/motorsweep/models/registry.py (same keys and defaults).
name: encdec_rnn_skip
channels: [32, 64, 128, 256]
kernels: [10, 7, 5, 3]
strides: [1, 1, 1, 1]
skip: recurrent
recurrence: rnn
bidirectional: false
diag_shared: true
diag_u_std: 0.01
diag_impl: fast
