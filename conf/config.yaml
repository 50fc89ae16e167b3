# motorsweep runner: `python -m motorsweep model=... window=...`, sweeps with -m or sweep=NAME.
# Config groups, conf/GROUP/OPTION.yaml (a test keeps this list equal to the folders):
#   model           the 14 networks of docs/reference.md section 5, e.g. encdec_diag_birnn_skip
#   loss            mse, tv_mse
#   dataset         cpu, recordings, sensor, sim, tiny
#   trainer         cpu, finetune, paper, smoke, study
#   paths           default: the output root, $MOTORSWEEP_HOME or the current directory
#   scale           cpu, paper, smoke, study: dataset, trainer and launcher together (none by default)
#   sweep           benchmarks, claims, demo, encdec, finetune, loss: a paper table or the claims study
#   arm             the claims study's sides (conf/arm/), swept by sweep=claims
#   local           this machine's settings: local/default.yaml, git-ignored (conf/local/*.example)
#   hydra/launcher  local, local_submitit, slurm, slurm_cpu (none: Hydra's basic launcher, one job at a time)
defaults:
  - motorsweep_schema
  - model: encdec_diag_birnn_skip
  - loss: tv_mse
  - dataset: cpu
  - trainer: cpu
  - paths: default
  - scale: null       # sweeps pick cpu; scale=paper for the paper's
  - _self_
  - sweep: null       # a paper table or the claims study as one file: sweep=claims
  - arm: null         # one side of a claims comparison (the claims sweep sweeps it)
  - optional local: default   # this machine's settings, git-ignored (conf/local/default.yaml.example)

window: 100        # input length W; sweep with window=5,10,20 or window='range(5,205,5)'
target: i_d        # i_d | i_q | torque | all (one multi-output model)
seed: 0
mode: train        # train | evaluate (score init_from's weights on `dataset` without training)
init_from: null    # MLflow run id to start from (fine-tuning) or to evaluate
force: false       # rerun even if this configuration already has a finished run

mlflow:
  tracking_uri: null   # null: sqlite:///<root>/mlflow.db; any URI works, e.g. http://127.0.0.1:5000
  experiment: motorsweep

hydra:
  job:
    name: motorsweep
    chdir: false
  help:  # `--help`: Hydra's template, with the two groups its list leaves out
    template: |-
      ${hydra.help.header}
      == Configuration groups ==
      Compose your configuration from those groups (group=option)

      $APP_CONFIG_GROUPS
      hydra/launcher: local, local_submitit, slurm, slurm_cpu (hydra/launcher=local: jobs in parallel)
      local: this machine's settings, conf/local/default.yaml (git-ignored; copy conf/local/*.example)

      == Config ==
      Override anything in the config (foo.bar=value)

      $CONFIG

      ${hydra.help.footer}
  run:
    dir: ${paths.root}/outputs/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
  sweep:
    dir: ${paths.root}/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
    subdir: ${hydra.job.num}
  callbacks:
    mlflow_sweep:
      _target_: motorsweep.tracking.SweepCallback
      tracking_uri: ${mlflow.tracking_uri}
      experiment: ${mlflow.experiment}
