# @package _global_
# Seconds per run, for tests of whole sweeps (the claims pipeline end to end): the tiny dataset, smoke
# training, one experiment scored per split.
defaults:
  - override /dataset: tiny
  - override /trainer: smoke
  - override /hydra/launcher: basic

finetune_source: tiny
eval:
  max_experiments: 1
