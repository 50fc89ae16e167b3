# Parallel jobs on this machine: `python -m motorsweep -m hydra/launcher=local ...`.
# joblib's loky backend runs each job in a worker process; keep trainer.num_workers=0 there (DataLoader
# workers forked inside loky workers are a known crash).
defaults:
  - joblib
  - _self_
n_jobs: 2
backend: loky
