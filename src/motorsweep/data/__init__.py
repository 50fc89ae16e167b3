"""Datasets on disk, the normaliser and training windows (docs/CONTRACTS.md, "Data").

    ds = ensure_dataset(load_dataset_config("tiny"))        # generated once under <root>/data/
    norm = Normaliser.fit(ds.arrays("train"), ds.channels)   # or Normaliser.from_dataset(ds)
    train = WindowDataset(normalised_arrays(ds, "train", norm),
                          channel_index(INPUTS), channel_index(TARGETS), window=100)

The file format is documented in motorsweep.data.store; `python -m motorsweep.data --help` for the CLI.
"""

from motorsweep.data.generate import (
    KINDS,
    SimDatasetConfig,
    SplitFractions,
    assign_splits,
    available_datasets,
    dataset_config,
    dataset_hash,
    dataset_path,
    ensure_dataset,
    experiment_seed,
    load_dataset_config,
)
from motorsweep.data.normalise import Normaliser, normalised_arrays
from motorsweep.data.store import DatasetConfigError, DatasetError, StoredDataset, open_dataset

# windows.py needs torch; imported on first use so generating data never pays for it.
_LAZY = {"WindowDataset", "batched_loader", "iter_experiments"}


def __getattr__(name):
    if name in _LAZY:
        from motorsweep.data import windows

        return getattr(windows, name)
    raise AttributeError(f"module 'motorsweep.data' has no attribute {name!r}")


__all__ = [
    "KINDS",
    "DatasetConfigError",
    "DatasetError",
    "Normaliser",
    "SimDatasetConfig",
    "SplitFractions",
    "StoredDataset",
    "WindowDataset",
    "assign_splits",
    "available_datasets",
    "batched_loader",
    "dataset_config",
    "dataset_hash",
    "dataset_path",
    "ensure_dataset",
    "experiment_seed",
    "iter_experiments",
    "load_dataset_config",
    "normalised_arrays",
    "open_dataset",
]
