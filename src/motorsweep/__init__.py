"""motorsweep: a plain-PyTorch sweep harness for neural models of induction-motor dynamics.

Layout (one folder per stage of the study):
  sim/      physics simulator of the 4 kW induction motor under field-oriented control
  data/     datasets on disk, normaliser, training windows
  models/   the 14 networks of the paper and their registry
  losses    mse and the total-variation-weighted mse
  metrics   MAE, RMSE, SMAPE, R2 and signal complexity
"""

import os as _os
import time as _time

__version__ = "0.1.0"

# When motorsweep was first imported (about process start for `python -m motorsweep`), or $MOTORSWEEP_T0
# when a benchmark sets it at spawn: the origin of a run's `cost/process_first_batch_s`.
STARTED_AT = float(_os.environ.get("MOTORSWEEP_T0") or _time.time())
