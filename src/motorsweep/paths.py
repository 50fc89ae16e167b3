"""Where outputs live: one root, the current directory or $MOTORSWEEP_HOME.

Everything motorsweep writes (datasets, the MLflow store, reports, Hydra run folders) goes under it.
"""

from __future__ import annotations

import os
from pathlib import Path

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
