# DiagBiRNN-Skip (docs/reference.md §5, family encdec).
# Mirrors EncDecDiagBiRNNSkipConfig in src/motorsweep/models/registry.py (same keys and defaults).
name: encdec_diag_birnn_skip
channels: [32, 64, 128, 256]
kernels: [10, 7, 5, 3]
strides: [1, 1, 1, 1]
skip: recurrent
recurrence: diag
bidirectional: true
diag_shared: true
diag_u_std: 0.01
diag_impl: fast
