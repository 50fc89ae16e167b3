# A SLURM cluster: `python -m motorsweep -m hydra/launcher=slurm mlflow.tracking_uri=http://HOST:5000 ...`
# Every job is a SLURM job; they share one MLflow tracking server (a SQLite file on a network disk does
# not take concurrent writers well). Adjust partition, time and resources to the cluster.
defaults:
  - submitit_slurm
  - _self_
timeout_min: 240
cpus_per_task: 8
gpus_per_node: 1
tasks_per_node: 1
mem_gb: 32
nodes: 1
array_parallelism: 16
partition: null
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
