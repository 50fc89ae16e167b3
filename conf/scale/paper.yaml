# @package _global_
# The paper's scale: the 100-h dataset, full training, every validation and test experiment scored;
# one job at a time on the machine's accelerator (or hydra/launcher=slurm for a cluster).
defaults:
  - override /dataset: sim
  - override /trainer: paper

finetune_source: sim   # init_from=dataset:${finetune_source} fine-tunes from this dataset's runs
