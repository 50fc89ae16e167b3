# Config of tests/apps/tiny_sweep.py: one int to sweep, the store, and the sweep callback under test.
x: 1
fail_on: null  # the job with this x raises, to test a sweep that ends with an error
tracking_uri: ???
experiment: tiny
hydra:
  job:
    chdir: false
  callbacks:
    mlflow_sweep:
      _target_: motorsweep.tracking.SweepCallback
      tracking_uri: ${tracking_uri}
      experiment: ${experiment}
      sweep_name: tiny
