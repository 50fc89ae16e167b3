"""Where outputs live: one root, the current directory or $MOTORSWEEP_HOME.

Everything motorsweep writes (datasets, the MLflow store, reports, Hydra run folders) goes under it.
`home()` is the one place that decides; the configs read it as `${paths.root}` (conf/paths/default.yaml,
through the `${motorsweep.home:}` resolver registered here) and the Makefile asks this module.
"""

from __future__ import annotations

import os
from pathlib import Path

from omegaconf import OmegaConf

# conf/ sits at the top of the checkout (src layout, editable install); MOTORSWEEP_CONF overrides.
CONF_DIR = Path(os.environ.get("MOTORSWEEP_CONF", Path(__file__).resolve().parents[2] / "conf"))


def home() -> Path:
    """The output root: $MOTORSWEEP_HOME if set, else the current directory (absolute)."""
    return Path(os.environ.get("MOTORSWEEP_HOME") or os.getcwd()).resolve()


def data_dir() -> Path:
    return home() / "data"


def reports_dir() -> Path:
    return home() / "reports"


def default_tracking_uri() -> str:
    """SQLite MLflow store under the root (MLflow 3 refuses the old ./mlruns file store)."""
    return f"sqlite:///{home() / 'mlflow.db'}"


def artifacts_dir() -> Path:
    return home() / "mlartifacts"


# Registered on import: every entry point that composes conf/ (the runner, the data CLI, the tests, a
# Hydra job process) imports this module first. Not cached, so a changed $MOTORSWEEP_HOME is seen.
if not OmegaConf.has_resolver("motorsweep.home"):
    OmegaConf.register_new_resolver("motorsweep.home", lambda: str(home()))
