# Deep EncDec (docs/reference.md §5, family encdec).
# Mirrors EncDecDeepConfig in src/motorsweep/models/registry.py (same keys and defaults).
name: encdec_deep
channels: [32, 64, 128, 256, 512]
kernels: [10, 7, 5, 3, 3]
strides: [1, 1, 1, 1, 1]
skip: none
recurrence: rnn
bidirectional: false
diag_shared: true
diag_u_std: 0.01
diag_impl: fast
