# Deep EncDec (docs/reference.md §5): Shallow EncDec + a fifth encoder and decoder layer.
defaults:
  - encdec_shallow
  - _self_

name: encdec_deep
channels: [32, 64, 128, 256, 512]
kernels: [10, 7, 5, 3, 3]
strides: [1, 1, 1, 1, 1]
