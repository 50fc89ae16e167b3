"""Evaluation metrics and signal complexity (docs/reference.md §7), numpy, in physical units.

Everything here takes ground truth and prediction *after* de-normalisation (A for currents, N*m for
torque) as 1-D arrays of the scored time steps of one target.

* `regression_metrics(y_true, y_pred)` -> ``{"mae", "rmse", "smape", "r2"}`` over the whole set given;
  `MetricAccumulator` gives the same numbers exactly when the set arrives in chunks (one per experiment).
* `signal_complexity` and `signal_complexity_pairs`: SC of sliding windows of the ground truth and the
  (SC, window SMAPE) pairs, kept in step (the authors' notebook sorted the two columns independently).
* `draw_sc_smape` / `plot_sc_smape`: the 2-D histogram of those pairs, log count, one column per target.

Conventions:

* SMAPE = (100/T) * sum_t |yhat_t - y_t| / (|yhat_t| + |y_t|) in %, a term 0 where yhat_t = y_t = 0, so it
  lies in [0, 100] (the paper's formula, not the 200 % variant).
* R² = 1 - sum (y - yhat)² / sum (y - mean(y))², the standard coefficient of determination (the paper
  prints a different formula that its code did not compute).  **For a constant target** (every y equal)
  the denominator is 0 and R² is undefined: it is reported as ``nan`` with a `MetricWarning`, never as a
  made-up 0 or 1, so a table shows the cell as missing instead of a number that means nothing.
* A NaN or inf in a prediction (or in the ground truth) raises ``ValueError`` with how many and where.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from motorsweep.signals import UNITS

METRIC_NAMES: tuple[str, ...] = ("mae", "rmse", "smape", "r2")


class MetricWarning(RuntimeWarning):
    """A metric could not be computed meaningfully (e.g. R² of a constant target) and is reported as NaN."""


# ---------------------------------------------------------------------------------------------------------
# Input checks
# ---------------------------------------------------------------------------------------------------------


def _as_1d(name: str, a: Any) -> np.ndarray:
    """``a`` as a float64 1-D numpy array; accepts numpy, lists and torch tensors (any device)."""
    if hasattr(a, "detach") and hasattr(a, "cpu"):  # a torch tensor, without importing torch here
        a = a.detach().cpu().numpy()
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 1:
        # (T,) against (T, 1) would broadcast to (T, T) and give a silently wrong number.
        raise ValueError(f"{name} must be a 1-D array of scored time steps; got shape {arr.shape}")
    return arr


def _check_finite(
    name: str, a: np.ndarray, offset: int = 0, where: str = "", index_word: str = "index"
) -> None:
    """Raise ``ValueError`` saying how many NaN/inf values ``a`` has and at which indices (+ offset)."""
    bad = ~np.isfinite(a)
    if not bad.any():
        return
    idx = np.flatnonzero(bad)
    n_nan = int(np.isnan(a[idx]).sum())
    shown = ", ".join(str(int(i) + offset) for i in idx[:10]) + (", ..." if idx.size > 10 else "")
    raise ValueError(
        f"{name} has {idx.size} non-finite value(s) ({n_nan} NaN, {idx.size - n_nan} inf) of {a.size}"
        f"{where}, at {index_word} {shown}"
    )


def _pair(
    y_true: Any, y_pred: Any, offset: int = 0, where: str = "", index_word: str = "index"
) -> tuple[np.ndarray, np.ndarray]:
    yt, yp = _as_1d("y_true", y_true), _as_1d("y_pred", y_pred)
    if yt.shape != yp.shape:
        raise ValueError(f"y_true and y_pred differ in length: {yt.size} vs {yp.size}{where}")
    _check_finite("y_pred", yp, offset, where, index_word)
    _check_finite("y_true", yt, offset, where, index_word)
    return yt, yp


def _smape_terms(yt: np.ndarray, yp: np.ndarray) -> np.ndarray:
    """|yhat - y| / (|yhat| + |y|) per step, 0 where both are 0 (the only case the denominator is 0)."""
    den = np.abs(yp) + np.abs(yt)
    num = np.abs(yp - yt)
    return np.divide(num, den, out=np.zeros_like(num), where=den > 0)


# ---------------------------------------------------------------------------------------------------------
# Global metrics
# ---------------------------------------------------------------------------------------------------------


@dataclass
class MetricAccumulator:
    """Exact MAE, RMSE, SMAPE and R² over data that arrives in chunks (e.g. one experiment at a time).

    Keeps sums, not per-chunk metrics, so ``compute()`` equals `regression_metrics` on the concatenation
    of every chunk (up to float64 rounding).  The target's variance is merged chunk by chunk
    (Chan et al.'s pairwise update of mean and sum of squared deviations) instead of from sum(y) and
    sum(y²): a current with a large offset and a small ripple would lose its digits in sum(y²) - n·mean².

    ``update(y_true, y_pred)``: 1-D arrays of equal length, physical units; an empty chunk is allowed.
    """

    count: int = 0
    sum_abs_err: float = 0.0  # sum |yhat - y|
    sum_sq_err: float = 0.0  # sum (yhat - y)²
    sum_smape: float = 0.0  # sum of SMAPE terms (fractions, not %)
    mean_true: float = 0.0  # running mean of y
    m2_true: float = 0.0  # sum (y - mean(y))² over everything seen
    min_true: float = math.inf
    max_true: float = -math.inf
    chunks: int = 0

    def update(self, y_true: Any, y_pred: Any) -> MetricAccumulator:
        """Add one chunk of scored steps; returns self.  NaN/inf raises, naming the global index."""
        yt, yp = _pair(
            y_true,
            y_pred,
            offset=self.count,
            where=f" in chunk {self.chunks}",
            index_word="index (counting every step seen so far)",
        )
        self.chunks += 1
        n = yt.size
        if n == 0:
            return self
        err = yp - yt
        self.sum_abs_err += float(np.abs(err).sum())
        self.sum_sq_err += float(np.square(err).sum())
        self.sum_smape += float(_smape_terms(yt, yp).sum())
        mean_b = float(yt.mean())
        m2_b = float(np.square(yt - mean_b).sum())
        n_a, n_tot = self.count, self.count + n
        delta = mean_b - self.mean_true
        self.mean_true += delta * n / n_tot
        self.m2_true += m2_b + delta * delta * n_a * n / n_tot
        self.count = n_tot
        self.min_true = min(self.min_true, float(yt.min()))
        self.max_true = max(self.max_true, float(yt.max()))
        return self

    def merge(self, other: MetricAccumulator) -> MetricAccumulator:
        """Fold another accumulator in (e.g. from a parallel worker); returns self."""
        if other.count:
            n_a, n_b = self.count, other.count
            n_tot = n_a + n_b
            delta = other.mean_true - self.mean_true
            self.mean_true += delta * n_b / n_tot
            self.m2_true += other.m2_true + delta * delta * n_a * n_b / n_tot
            self.count = n_tot
            self.sum_abs_err += other.sum_abs_err
            self.sum_sq_err += other.sum_sq_err
            self.sum_smape += other.sum_smape
            self.min_true = min(self.min_true, other.min_true)
            self.max_true = max(self.max_true, other.max_true)
        self.chunks += other.chunks
        return self

    def compute(self) -> dict[str, float]:
        """``{"mae", "rmse", "smape", "r2"}``: MAE and RMSE in the target's unit, SMAPE in %, R² unitless.

        R² is ``nan`` (with a `MetricWarning`) when every ground-truth value seen is the same; with no
        steps at all, ``ValueError``.
        """
        if self.count == 0:
            raise ValueError("no scored time steps: cannot compute metrics of an empty set")
        n = self.count
        if self.min_true == self.max_true:
            warnings.warn(
                f"R² is undefined for a constant target (all {n} values = {self.min_true:g}); "
                "reported as NaN",
                MetricWarning,
                stacklevel=2,
            )
            r2 = math.nan
        else:
            r2 = 1.0 - self.sum_sq_err / self.m2_true
        return {
            "mae": self.sum_abs_err / n,
            "rmse": math.sqrt(self.sum_sq_err / n),
            "smape": 100.0 * self.sum_smape / n,
            "r2": r2,
        }


def regression_metrics(y_true: Any, y_pred: Any) -> dict[str, float]:
    """MAE, RMSE, SMAPE (%) and R² of one target over every scored time step given.

    ``y_true``, ``y_pred``: 1-D arrays ``(T,)`` in physical units, T > 0; the caller concatenates all scored
    steps of the evaluation split so the metrics are over the whole set, not means of per-batch values.
    Raises ``ValueError`` on NaN/inf (count and indices), different lengths, empty input or non-1-D input.
    R² of a constant target: ``nan`` with a `MetricWarning` (see the module docstring).
    """
    yt, yp = _pair(y_true, y_pred)
    if yt.size == 0:
        raise ValueError("y_true and y_pred are empty: cannot compute metrics of an empty set")
    return MetricAccumulator().update(yt, yp).compute()


# ---------------------------------------------------------------------------------------------------------
# Signal complexity
# ---------------------------------------------------------------------------------------------------------


def _series(name: str, y: Any) -> list[np.ndarray]:
    """A 1-D array -> [it]; a list/tuple of 1-D arrays (one per experiment) -> those."""
    if isinstance(y, (list, tuple)):
        return [_as_1d(f"{name}[{i}]", s) for i, s in enumerate(y)]
    return [_as_1d(name, y)]


def _check_window(window: int, stride: int) -> None:
    if int(window) != window or window < 2:
        raise ValueError(f"window must be an integer >= 2 (SC needs one step); got {window}")
    if int(stride) != stride or stride < 1:
        raise ValueError(f"stride must be an integer >= 1; got {stride}")


def _starts(n: int, window: int, stride: int) -> np.ndarray:
    """Start indices of the windows [s, s + window) that fit in a series of length n."""
    if n < window:
        return np.zeros(0, dtype=np.int64)
    return np.arange(0, n - window + 1, stride, dtype=np.int64)


def _window_sc(y: np.ndarray, starts: np.ndarray, window: int) -> np.ndarray:
    # c[k] = sum_{t=1}^{k} |y_t - y_{t-1}|, so a window's SC is one subtraction; clip the rounding of
    # the cumulative sum (flat windows give exactly 0 anyway: adding 0 changes nothing).
    c = np.concatenate(([0.0], np.cumsum(np.abs(np.diff(y)))))
    return np.maximum(c[starts + window - 1] - c[starts], 0.0)


def signal_complexity(y: Any, window: int = 100, stride: int = 1) -> np.ndarray:
    """Signal complexity of sliding windows of a ground-truth signal: SC = sum_{t=1}^{W-1} |y_t - y_{t-1}|.

    ``y``: a 1-D array ``(T,)`` in physical units, or a list of such arrays, one per experiment (windows
    never cross from one to the next).  Windows start at 0, stride, 2·stride, ... and must fit whole.
    Returns ``(n_windows,)`` float64 in y's unit (A, N*m), experiments in order.  Vectorised: one cumulative
    sum per series, no loop over windows.  Raises ``ValueError`` on NaN/inf or when no window fits.
    """
    _check_window(window, stride)
    out = []
    for i, s in enumerate(_series("y", y)):
        _check_finite("y", s, where=f" (series {i})")
        out.append(_window_sc(s, _starts(s.size, window, stride), window))
    sc = np.concatenate(out) if out else np.zeros(0)
    if sc.size == 0:
        raise ValueError(f"no window of length {window} fits: every series is shorter")
    return sc


def signal_complexity_pairs(
    y_true: Any, y_pred: Any, window: int = 100, stride: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """(SC, window SMAPE) of every sliding window of the ground truth, each pair kept together.

    ``y_true``, ``y_pred``: 1-D arrays ``(T,)`` of one target in physical units, or lists of them, one per
    experiment (paired by position, equal lengths).  Returns ``(sc, smape)``, both ``(n_windows,)``
    float64: ``sc[k]`` (y's unit) and ``smape[k]`` (%, the SMAPE of the same W steps) belong to window k,
    in time order.  Raises ``ValueError`` on NaN/inf, mismatched lengths or when no window fits.
    """
    _check_window(window, stride)
    trues, preds = _series("y_true", y_true), _series("y_pred", y_pred)
    if len(trues) != len(preds):
        raise ValueError(f"y_true has {len(trues)} series but y_pred has {len(preds)}")
    scs, smapes = [], []
    for i, (yt, yp) in enumerate(zip(trues, preds, strict=True)):
        yt, yp = _pair(yt, yp, where=f" (series {i})")
        starts = _starts(yt.size, window, stride)
        scs.append(_window_sc(yt, starts, window))
        q = np.concatenate(([0.0], np.cumsum(_smape_terms(yt, yp))))
        smapes.append(np.clip(100.0 / window * (q[starts + window] - q[starts]), 0.0, 100.0))
    sc, smape = np.concatenate(scs), np.concatenate(smapes)
    if sc.size == 0:
        raise ValueError(f"no window of length {window} fits: every series is shorter")
    return sc, smape


# ---------------------------------------------------------------------------------------------------------
# SC-SMAPE histogram
# ---------------------------------------------------------------------------------------------------------

PairsByTarget = Mapping[str, Sequence[tuple[str, Any, Any]]]


def _unit_label(target: str) -> str:
    unit = UNITS.get(target)
    return f" [{unit.replace('*', '·')}]" if unit else ""


def draw_sc_smape(
    pairs_by_target: PairsByTarget, bins: int | tuple[int, int] = 50, smape_max: float | None = None
):
    """The SC-SMAPE 2-D histogram as a matplotlib ``Figure`` (Agg canvas; pyplot's state is not touched).

    ``pairs_by_target``: target name -> list of ``(label, sc, smape)``, e.g.
    ``{"i_q": [("MSE", sc1, sm1), ("TV-MSE", sc2, sm2)]}``, arrays from `signal_complexity_pairs`.
    Layout: one column per target, one row per label (labels in order of first appearance), so two models
    are compared down a column.  Within a column every panel has the same bin edges and the same log colour
    scale (count of windows per bin; empty bins blank).  ``bins``: number of bins (SC, SMAPE) or one int
    for both; ``smape_max``: top of the SMAPE axis in % (default: the largest value of the column).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure

    if not pairs_by_target:
        raise ValueError("pairs_by_target is empty: nothing to draw")
    targets = list(pairs_by_target)
    labels: list[str] = []
    for t in targets:
        for label, _, _ in pairs_by_target[t]:
            if label not in labels:
                labels.append(label)
    bx, by = (bins, bins) if np.isscalar(bins) else bins

    fig = Figure(figsize=(4.2 * len(targets), 3.2 * max(len(labels), 1)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(max(len(labels), 1), len(targets), squeeze=False)
    for j, target in enumerate(targets):
        data = {}
        for label, sc, sm in pairs_by_target[target]:
            sc, sm = _as_1d(f"sc of {target}/{label}", sc), _as_1d(f"smape of {target}/{label}", sm)
            if sc.shape != sm.shape:
                raise ValueError(f"{target}/{label}: sc and smape differ in length ({sc.size} vs {sm.size})")
            data[label] = (sc, sm)
        all_sc = np.concatenate([d[0] for d in data.values()]) if data else np.zeros(0)
        all_sm = np.concatenate([d[1] for d in data.values()]) if data else np.zeros(0)
        # Shared edges per column: panels of one target are compared bin for bin.
        sc_hi = float(all_sc.max()) if all_sc.size else 1.0
        sm_hi = smape_max if smape_max is not None else (float(all_sm.max()) if all_sm.size else 100.0)
        x_edges = np.linspace(0.0, sc_hi if sc_hi > 0 else 1.0, bx + 1)
        y_edges = np.linspace(0.0, sm_hi if sm_hi > 0 else 1.0, by + 1)
        counts = {k: np.histogram2d(sc, sm, bins=(x_edges, y_edges))[0] for k, (sc, sm) in data.items()}
        c_max = max((float(c.max()) for c in counts.values()), default=1.0)
        norm = LogNorm(vmin=1.0, vmax=max(c_max, 2.0))
        mesh = None
        for i, label in enumerate(labels):
            ax = axes[i, j]
            ax.set_title(f"{target}: {label}")
            ax.set_xlabel(f"signal complexity SC{_unit_label(target)}")
            ax.set_ylabel("window SMAPE [%]")
            if label not in counts or counts[label].sum() == 0:
                ax.text(0.5, 0.5, "no windows", ha="center", va="center", transform=ax.transAxes)
                continue
            h = np.ma.masked_equal(counts[label].T, 0.0)  # histogram2d is (x, y); pcolormesh wants (y, x)
            mesh = ax.pcolormesh(x_edges, y_edges, h, norm=norm, cmap="viridis")
        if mesh is not None:
            fig.colorbar(mesh, ax=axes[:, j].tolist(), label="windows per bin (log)")
    return fig


def plot_sc_smape(
    pairs_by_target: PairsByTarget,
    path: str | Path,
    bins: int | tuple[int, int] = 50,
    smape_max: float | None = None,
    dpi: int = 150,
) -> list[Path]:
    """Draw `draw_sc_smape` and save it; returns the files written.

    ``path`` ending in ``.png`` writes that PNG; ending in ``.pdf`` writes the PDF and a PNG next to it
    (same stem).  Parent folders are created.  The figure is closed (freed) afterwards.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".png", ".pdf"):
        raise ValueError(f"plot path must end in .png or .pdf; got {str(path)!r}")
    fig = draw_sc_smape(pairs_by_target, bins=bins, smape_max=smape_max)
    path.parent.mkdir(parents=True, exist_ok=True)
    written = [path.with_suffix(".png")] + ([path] if suffix == ".pdf" else [])
    for p in written:
        fig.savefig(p, dpi=dpi)
    fig.clear()
    return written
