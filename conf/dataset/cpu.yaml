# CPU scale for sweeps on a laptop: 24 experiments x 600 s = 4 h of data (~130 MB).
name: cpu
kind: sim
n_experiments: 24
duration_s: 600.0
seed: 0
split: {train: 0.70, val: 0.15, test: 0.15}   # by experiment: 16 / 4 / 4
chunk_experiments: 8
sim: {}
