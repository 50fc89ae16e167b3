# A SLURM partition without GPUs (the CPU scale of the study, or CPU-only clusters): as `slurm`, with
# no GPU, 4 CPUs and 8 GB per job and 1 h by default (the same MOTORSWEEP_SLURM_* variables override).
# The site file conf/local/slurm.yaml comes with `slurm`, so these four sizes are set after it; a CPU
# partition of its own goes on the command line: hydra.launcher.partition=cpu.
defaults:
  - slurm
  - _self_
timeout_min: ${oc.decode:${oc.env:MOTORSWEEP_SLURM_TIME_MIN,60}}
gpus_per_node: null
cpus_per_task: ${oc.decode:${oc.env:MOTORSWEEP_SLURM_CPUS,4}}
mem_gb: ${oc.decode:${oc.env:MOTORSWEEP_SLURM_MEM_GB,8}}
