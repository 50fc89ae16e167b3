"""`python -m motorsweep [model=... window=... | -m sweeps]`: the thin Hydra entry point.

Hydra composes the configuration; everything below takes the resolved plain dict (train/job.py).
"""

from __future__ import annotations

import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from motorsweep import config, paths
from motorsweep.launch import fail_on_sigterm

config.register()


@hydra.main(version_base="1.3", config_path=str(paths.CONF_DIR), config_name="config")
def main(cfg: DictConfig) -> dict:
    from motorsweep.train.job import run_job

    hc = HydraConfig.get()
    sweep_dir = hc.sweep.dir if hc.mode.name == "MULTIRUN" else None
    with fail_on_sigterm():  # a cancelled job's run ends KILLED, not RUNNING
        return run_job(config.resolved(cfg), sweep_dir=sweep_dir)


if __name__ == "__main__":
    sys.exit(main())
