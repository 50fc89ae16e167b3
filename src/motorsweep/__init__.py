"""motorsweep: a plain-PyTorch sweep harness for neural models of induction-motor dynamics.

Layout (one folder per stage of the study):
  sim/      physics simulator of the 4 kW induction motor under field-oriented control
  data/     datasets on disk, normaliser, training windows
  models/   the 14 networks of the paper and their registry
  losses    mse and the total-variation-weighted mse
  metrics   MAE, RMSE, SMAPE, R2 and signal complexity
"""

__version__ = "0.1.0"
