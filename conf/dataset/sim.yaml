# The paper's scale: 300 experiments x 1200 s = 100 h of data (~3.2 GB float32).
# The paper split 70/30 train/validation: dataset.split.train=0.7 dataset.split.val=0.3 dataset.split.test=0
name: sim
kind: sim
n_experiments: 300
duration_s: 1200.0
seed: 0
split: {train: 0.70, val: 0.15, test: 0.15}   # by experiment: 210 / 45 / 45
chunk_experiments: 10   # ~110 MB of float32 output per chunk
sim: {}
