# A SLURM cluster: `python -m motorsweep -m hydra/launcher=slurm mlflow.tracking_uri=http://HOST:5000 ...`
# One SLURM job per configuration (a job array), all logging to one MLflow tracking server (a SQLite
# file on a network disk does not take concurrent writers well). Jobs whose configuration already has a
# finished run are not submitted. Site values come from conf/local/slurm.yaml (git-ignored: copy
# conf/local/slurm.yaml.example; its values win) or from the environment, so no tracked file is edited:
#   MOTORSWEEP_SLURM_PARTITION, _ACCOUNT, _QOS   (unset: the cluster's defaults)
#   MOTORSWEEP_SLURM_TIME_MIN (240), _GPUS (1 per job), _CPUS (8 per task), _MEM_GB (32; null: no --mem)
#   MOTORSWEEP_SLURM_PARALLEL (16 jobs of the array at once)
#   MOTORSWEEP_SLURM_SETUP   shell line(s) run before the job, e.g. "module load cuda/12.4; source ~/ms/.venv/bin/activate"
# or as overrides: hydra.launcher.partition=gpu hydra.launcher.timeout_min=600 'hydra.launcher.setup=[...]'
defaults:
  - submitit_slurm
  - _self_
  - optional /local@_here_: slurm   # this cluster's values, git-ignored (conf/local/slurm.yaml.example)
_target_: hydra_plugins.motorsweep_launcher.launcher.MotorsweepSlurmLauncher
partition: ${oc.env:MOTORSWEEP_SLURM_PARTITION,null}
account: ${oc.env:MOTORSWEEP_SLURM_ACCOUNT,null}
qos: ${oc.env:MOTORSWEEP_SLURM_QOS,null}
timeout_min: ${oc.decode:${oc.env:MOTORSWEEP_SLURM_TIME_MIN,240}}
gpus_per_node: ${oc.decode:${oc.env:MOTORSWEEP_SLURM_GPUS,1}}
cpus_per_task: ${oc.decode:${oc.env:MOTORSWEEP_SLURM_CPUS,8}}
mem_gb: ${oc.decode:${oc.env:MOTORSWEEP_SLURM_MEM_GB,32}}
array_parallelism: ${oc.decode:${oc.env:MOTORSWEEP_SLURM_PARALLEL,16}}
setup:
  - ${oc.env:MOTORSWEEP_SLURM_SETUP,"# no site setup (MOTORSWEEP_SLURM_SETUP)"}
tasks_per_node: 1
nodes: 1
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
