"""Fixtures of the data tests (imported by tests/test_data_*.py; conftest.py is shared, so not there).

Test modules load it with `pytest_plugins = ["data_fixtures"]`. `data_home`: an output root holding
the real `tiny` dataset, made once per session by the real simulator; `tiny`: that dataset. `small`: a
config factory for quick private datasets (a few experiments of a few seconds); `data_cli`: runs
`python -m motorsweep.data` in a subprocess.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from motorsweep.data import ensure_dataset, load_dataset_config

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def data_home(tmp_path_factory) -> Path:
    """An output root with conf/dataset/tiny.yaml generated under data/."""
    root = tmp_path_factory.mktemp("data_home")
    ensure_dataset(load_dataset_config("tiny"), root=root, progress=False)
    return root


@pytest.fixture(scope="session")
def tiny(data_home):
    """The tiny dataset (a StoredDataset) in data_home."""
    return ensure_dataset(load_dataset_config("tiny"), root=data_home, progress=False)


def small_config(**changes) -> dict:
    """A quick dataset config: 3 experiments x 4 s unless `changes` say otherwise."""
    cfg = {"name": "small", "kind": "sim", "n_experiments": 3, "duration_s": 4.0, "seed": 7,
           "split": {"train": 0.34, "val": 0.33, "test": 0.33}, "chunk_experiments": 3, "sim": {}}
    for k, v in changes.items():
        cfg[k] = v
    return cfg


@pytest.fixture
def small():
    """small_config, as a fixture (test modules import nothing from here: pytest_plugins does)."""
    return small_config


@pytest.fixture
def data_cli():
    """run_data_cli, as a fixture."""
    return run_data_cli


def run_data_cli(args: list[str], home: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    """`python -m motorsweep.data ARGS` in a real subprocess with MOTORSWEEP_HOME=home, cwd=home."""
    env = dict(os.environ, MOTORSWEEP_HOME=str(home), PYTHONUNBUFFERED="1")
    return subprocess.run([sys.executable, "-m", "motorsweep.data", *args], cwd=home, env=env,
                          capture_output=True, text=True, timeout=timeout)
