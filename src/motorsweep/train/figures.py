"""The prediction figure of a run: true vs predicted targets over one experiment (the paper's Figure 5)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from motorsweep.signals import SAMPLE_RATE_HZ, UNITS  # noqa: E402


def prediction_figure(example: dict, title: str, seconds: float = 20.0):
    """example: {"steps": (N,), "true": (N, C), "pred": (N, C), "targets": [C names]} -> Figure."""
    steps = np.asarray(example["steps"])
    keep = steps < steps[0] + seconds * SAMPLE_RATE_HZ
    t = steps[keep] / SAMPLE_RATE_HZ
    targets = example["targets"]
    fig, axes = plt.subplots(len(targets), 1, figsize=(9, 2.4 * len(targets)), sharex=True, squeeze=False)
    for j, name in enumerate(targets):
        ax = axes[j, 0]
        ax.plot(t, example["true"][keep, j], lw=1.0, label="true")
        ax.plot(t, example["pred"][keep, j], lw=1.0, ls="--", label="predicted")
        ax.set_ylabel(f"{name} [{UNITS[name]}]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[0, 0].set_title(title, fontsize=10)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    return fig


def close_figure(fig) -> None:
    """Release a figure once it is logged: pyplot keeps every figure it made until closed, so a sweep's
    worker would hold one more per job."""
    plt.close(fig)
