# The submitit path without a cluster (what the tests run): jobs as local subprocesses via submitit.
defaults:
  - submitit_local
  - _self_
_target_: hydra_plugins.motorsweep_launcher.launcher.MotorsweepLocalLauncher
timeout_min: 60
cpus_per_task: 1
gpus_per_node: 0
tasks_per_node: 1
nodes: 1
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
