# Skip (docs/reference.md §5): Shallow EncDec + plain skip connections from encoder to decoder.
defaults:
  - encdec_shallow
  - _self_

name: encdec_skip
skip: plain
