"""Shared fixtures and helpers: one tiny dataset per test session, a fresh MLflow store per test
(`sqlite_store`), a run configuration composed as Hydra composes it (`compose_run`), the CLI in a
subprocess (`run_cli`)."""

from __future__ import annotations

import atexit
import contextlib
import functools
import os
import shutil
import sqlite3
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def home(tmp_path_factory) -> Path:
    """An output root with the tiny dataset already generated (shared by the runner tests)."""
    root = tmp_path_factory.mktemp("motorsweep_home")
    old = os.environ.get("MOTORSWEEP_HOME")
    os.environ["MOTORSWEEP_HOME"] = str(root)
    from hydra import compose, initialize_config_dir

    from motorsweep import config, paths
    from motorsweep.data import ensure_dataset

    config.register()
    with initialize_config_dir(config_dir=str(paths.CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=["dataset=tiny"])
    ensure_dataset(config.resolved(cfg)["dataset"], progress=False)
    yield root
    if old is None:
        os.environ.pop("MOTORSWEEP_HOME", None)
    else:
        os.environ["MOTORSWEEP_HOME"] = old


def compose_run(overrides: list[str]) -> dict:
    """The resolved run configuration (`config.resolved`) Hydra composes from conf/ with `overrides`."""
    from hydra import compose, initialize_config_dir

    from motorsweep import config, paths

    config.register()
    with initialize_config_dir(config_dir=str(paths.CONF_DIR), version_base="1.3"):
        return config.resolved(compose("config", overrides=overrides))


@functools.cache
def _migrated_template() -> Path:
    """One SQLite file with MLflow's tables, made once per test process by motorsweep's own
    `tracking.configure` (MLflow's schema migrations take about 5 s per new file on 2 cores)."""
    from motorsweep import tracking

    folder = tempfile.mkdtemp(prefix="motorsweep_store_template_")
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    db = Path(folder) / "mlflow.db"
    tracking.configure(f"sqlite:///{db}")
    return db


def sqlite_store(path: Path) -> str:
    """The URI of a new SQLite MLflow store at `path`: a copy of the migrated template, so each test
    gets its own empty store without paying for the migrations. Tests of the first touch of a file (its
    table-creation race) use a path that does not exist instead."""
    path.parent.mkdir(parents=True, exist_ok=True)
    # sqlite's backup API: a consistent copy even with the template's WAL still open in this process
    with contextlib.closing(sqlite3.connect(_migrated_template())) as src, \
            contextlib.closing(sqlite3.connect(path)) as dst:
        src.backup(dst)
    return f"sqlite:///{path}"


@pytest.fixture
def store(tmp_path) -> str:
    """A fresh SQLite MLflow tracking URI for one test (tables already created: `sqlite_store`)."""
    return sqlite_store(tmp_path / "mlflow.db")


def run_cli(
    args: list[str], home: Path, timeout: float = 300, check: bool = True
) -> subprocess.CompletedProcess:
    """Run `python -m motorsweep ARGS` in a real subprocess with MOTORSWEEP_HOME=home."""
    env = dict(os.environ, MOTORSWEEP_HOME=str(home), PYTHONUNBUFFERED="1")
    proc = subprocess.run(
        [sys.executable, "-m", "motorsweep", *args],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if check and proc.returncode != 0:
        raise AssertionError(
            f"motorsweep {' '.join(args)} exited {proc.returncode}\n--- stdout\n{proc.stdout}"
            f"\n--- stderr\n{proc.stderr[-6000:]}"
        )
    return proc
