# Demo and tests: 8 experiments x 60 s = 8 min of data, made in seconds (plus the numba compile).
name: tiny
kind: sim
n_experiments: 8
duration_s: 60.0
seed: 0
split: {train: 0.70, val: 0.15, test: 0.15}   # by experiment: 6 / 1 / 1
chunk_experiments: 8
sim: {}          # overrides of motorsweep.sim's SimConfig, e.g. {motor: {J: 0.09}}
