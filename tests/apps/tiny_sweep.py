"""A tiny Hydra app that uses only motorsweep.tracking: proves SweepCallback and child runs in a real
`-m` multirun (tests/test_tracking.py runs it in a subprocess).

    python tests/apps/tiny_sweep.py -m x=1,2,3 tracking_uri=sqlite:////tmp/s/m.db hydra.sweep.dir=/tmp/s/sw
"""

from __future__ import annotations

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from motorsweep.tracking import RunLogger, configure, ensure_experiment, flatten_config, parent_run_id


@hydra.main(version_base="1.3", config_path=".", config_name="tiny_sweep")
def main(cfg: DictConfig) -> None:
    configure(cfg.tracking_uri)
    experiment_id = ensure_experiment(cfg.experiment)
    parent = parent_run_id(HydraConfig.get().sweep.dir)
    with RunLogger(experiment_id, f"x={cfg.x}", {"motorsweep.config_hash": f"x{cfg.x}"}, parent) as run:
        run.log_params(flatten_config(cfg))
        run.log_metrics({"y": float(cfg.x) ** 2}, step=0)
        if cfg.fail_on == cfg.x:
            raise RuntimeError(f"job x={cfg.x} failed on purpose")


if __name__ == "__main__":
    main()
