# Primary config of the data CLI: python -m motorsweep.data {generate,plot,info} dataset=NAME [overrides]
defaults:
  - dataset: tiny
  - paths: default
  - override hydra/job_logging: stdout   # console only: no log file
  - _self_

verify: false        # generate/info: re-read every file's sha256 (false: only files changed since last verified)
force: false         # generate: delete an existing (e.g. damaged) copy and make it again
experiment: null     # plot: experiment id (e.g. exp0003); null = the first test experiment
path: null           # plot/info: an existing dataset folder instead of dataset=NAME
seconds: 40.0        # plot: how much of the experiment to draw (the paper's Figure 1: 40 s)

hydra:
  job:
    name: data
    chdir: false
  run:
    dir: ${paths.root}/outputs/data   # Hydra insists on a run folder; nothing is written in it
  output_subdir: null          # no .hydra/ folder per call
