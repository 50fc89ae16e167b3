# @package _global_
# CPU scale of the study's sweeps: the 4-h dataset, short training (128 optimiser steps per run), two
# single-threaded jobs at a time, scoring on the first validation and test experiment (10 min each).
# A laptop finishes every sweep; the numbers show the pipeline and the ranking, not the models' best.
defaults:
  - override /dataset: cpu
  - override /trainer: cpu
  - override /hydra/launcher: local

eval:
  max_experiments: 1
trainer:
  threads: 1
  progress: false
# two jobs at a time: the `local` preset's n_jobs (set there, so hydra/launcher=slurm_cpu composes too)

finetune_source: cpu   # init_from=dataset:${finetune_source} fine-tunes from this dataset's runs
