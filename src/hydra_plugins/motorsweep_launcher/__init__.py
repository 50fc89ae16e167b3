"""motorsweep's submitit launchers for Hydra (`hydra/launcher=slurm`, `local_submitit`).

Hydra only instantiates launchers that live under the `hydra_plugins` namespace package, hence this
folder beside `motorsweep/`."""
