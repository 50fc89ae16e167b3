# @package _global_
# The claims study on two CPU cores: the 4-h cpu dataset, training until the validation loss plateaus
# (trainer=study: early stopping with a step cap chosen from the learning curves), every validation and
# test experiment scored, two single-threaded jobs at a time.
defaults:
  - override /dataset: cpu
  - override /trainer: study
  - override /hydra/launcher: local

finetune_source: cpu
trainer:
  threads: 1
  progress: false
# two jobs at a time: the `local` preset's n_jobs (set there, so hydra/launcher=slurm_cpu composes too)
