"""The paper's Figure 1: the first 40 s of one experiment, every channel normalised to (-1, 1)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from motorsweep import paths
from motorsweep.data.normalise import Normaliser
from motorsweep.data.store import StoredDataset
from motorsweep.signals import DESCRIPTIONS


def default_experiment(ds: StoredDataset) -> str:
    """The first test experiment (else the first of any split)."""
    for split in ("test", "val", "train"):
        ids = ds.experiment_ids(split)
        if ids:
            return ids[0]
    return ds.experiment_ids()[0]


def plot_experiment(
    ds: StoredDataset,
    exp_id: str | None = None,
    seconds: float = 40.0,
    normaliser: Normaliser | None = None,
    out: str | Path | None = None,
) -> Path:
    """Draw `seconds` of experiment `exp_id`, each channel in its own row, normalised with
    `normaliser` (default: the training split's min/max); write a PNG and return its path
    (default <root>/reports/figures/<dataset folder>_<exp_id>.png)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not seconds > 0:
        raise ValueError(f"seconds={seconds}: the plot needs a positive duration")
    exp_id = exp_id or default_experiment(ds)
    norm = normaliser or Normaliser.from_dataset(ds, "train")
    n = min(int(round(seconds * ds.sample_rate_hz)), ds.experiment(exp_id)["n_samples"])
    x = norm.transform(np.asarray(ds.load(exp_id)[:n]), ds.channels)
    t = np.arange(n) / ds.sample_rate_hz

    fig, axes = plt.subplots(len(ds.channels), 1, figsize=(10, 1.1 * len(ds.channels) + 1), sharex=True)
    for ax, name, col in zip(axes, ds.channels, x.T, strict=True):
        ax.plot(t, col, lw=0.8)
        ax.set_ylim(-1.15, 1.15)
        ax.set_yticks([-1, 0, 1])
        ax.set_ylabel(name, rotation=0, ha="right", va="center")
        ax.grid(alpha=0.3)
        ax.set_title(f"{DESCRIPTIONS.get(name, '')} [{ds.units[name]}]", fontsize=7, loc="right", pad=2)
    axes[-1].set_xlabel("time [s]")
    split = ds.experiment(exp_id)["split"]
    fig.suptitle(
        f"{ds.path.name} / {exp_id} ({split}): first {t[-1] + 1 / ds.sample_rate_hz:g} s, "
        f"normalised to (-1, 1) by the training split's min/max",
        fontsize=9,
    )
    fig.tight_layout()

    out = Path(out) if out is not None else paths.reports_dir() / "figures" / f"{ds.path.name}_{exp_id}.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
