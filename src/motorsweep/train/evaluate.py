"""Score a trained model on whole experiments, in physical units (docs/reference.md §4 and §7).

Every model is scored on the same time steps: each experiment loses `margin` steps at both ends (half
the largest window of the sweep) and keeps every `step`-th step in between. Middle-value models
(FFNN, CNN) predict each scored step from the window centred on it; seq2seq models predict tiles of W
steps that cover the experiment. A split's scores become the run's final metrics (`split_metrics`,
named as `motorsweep.record` names them) and its npz artifacts (`write_split_arrays`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from motorsweep import metrics as M
from motorsweep import record
from motorsweep.config import EvalConfig
from motorsweep.signals import INPUTS, SAMPLE_RATE_HZ, channel_index


@dataclass
class SplitScores:
    """Metrics per target of one split, plus what the report and figures need."""

    metrics: dict[str, dict[str, float]]  # target -> {mae, rmse, smape, r2[, smape_top_sc]}
    n_steps: int
    n_experiments: int
    sc_pairs: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # target -> (sc, smape)
    example: dict | None = None  # one experiment's true/predicted signals for the prediction figure


def scored_steps(n_samples: int, margin: int, step: int) -> np.ndarray:
    """Indices of the scored time steps of an experiment of `n_samples` samples."""
    if n_samples <= 2 * margin:
        raise ValueError(
            f"an experiment of {n_samples} samples is too short to score with eval.margin={margin} "
            f"(needs more than {2 * margin}); use longer experiments or a smaller margin"
        )
    return np.arange(margin, n_samples - margin, step)


@torch.no_grad()
def predict_experiment(
    model: torch.nn.Module,
    x: np.ndarray,
    window: int,
    steps: np.ndarray,
    device: torch.device,
    batch_size: int = 2048,
) -> np.ndarray:
    """Normalised predictions at `steps` for one experiment.

    x: (T, C_in) normalised inputs. Returns (len(steps), C_out).
    """
    model.eval()
    xt = torch.as_tensor(np.ascontiguousarray(x.T), dtype=torch.float32, device=device)  # (C_in, T)
    T = xt.shape[1]
    if window > T:
        raise ValueError(f"window={window} is longer than the experiment ({T} samples)")
    views = xt.unfold(1, window, 1).permute(1, 0, 2)  # (T-W+1, C_in, W): windows as views, no copies
    half = window // 2
    if model.output_mode == "middle":
        starts = steps - half
        if starts.min() < 0 or starts.max() > T - window:
            raise ValueError(
                f"window={window} does not fit around the scored steps (eval.margin must be at "
                f"least {window - half})"
            )
        outs = [
            model(views[torch.as_tensor(starts[i : i + batch_size], device=device)]).float()
            for i in range(0, len(starts), batch_size)
        ]
        return torch.cat(outs).cpu().numpy()
    # seq2seq: windows every W//2 steps (the last one aligned with the end); each step takes the
    # prediction of the window whose centre is nearest, so no step is scored at a window's edge, where
    # a recurrence has no history yet and a convolution sees zero context.
    hop = max(window // 2, 1)
    starts = np.unique(np.r_[np.arange(0, T - window + 1, hop), T - window])
    centres = starts + window / 2
    right = np.clip(np.searchsorted(centres, steps), 0, len(starts) - 1)  # centres are sorted
    left = np.maximum(right - 1, 0)
    nearest = np.where(np.abs(centres[left] - steps) <= np.abs(centres[right] - steps), left, right)
    offset = steps - starts[nearest]
    out = np.empty((len(steps), model_out_channels(model, views[:1])), dtype=np.float32)
    for i in range(0, len(starts), batch_size):
        s = torch.as_tensor(starts[i : i + batch_size], device=device)
        pred = model(views[s]).float().cpu().numpy()  # (b, C_out, W)
        sel = (nearest >= i) & (nearest < i + batch_size)
        out[sel] = pred[nearest[sel] - i, :, offset[sel]]
    return out


def model_out_channels(model: torch.nn.Module, probe: torch.Tensor) -> int:
    out_channels = getattr(model, "out_channels", None)
    return int(out_channels) if out_channels is not None else int(model(probe).shape[1])


def evaluate_split(
    model: torch.nn.Module,
    experiments: list[np.ndarray],
    normaliser,
    cfg: EvalConfig,
    *,
    window: int,
    targets: Sequence[str],
    device: torch.device | str = "cpu",
    inputs: Sequence[str] = INPUTS,
) -> SplitScores:
    """Metrics per target over all scored steps of `experiments` (raw (T, C) arrays in CHANNELS order).

    normaliser maps channels to (-1, 1); predictions are de-normalised before scoring. cfg: which steps
    are scored (margin, step), the batch size, the SC-SMAPE windows (sc_window, sc_stride; scored only
    with step 1) and how much of the first experiment the example keeps (figure_seconds).
    """
    inputs, targets = list(inputs), list(targets)
    in_idx, tgt_idx = channel_index(inputs), channel_index(targets)
    example_steps = int(cfg.figure_seconds * SAMPLE_RATE_HZ)
    acc = {t: M.MetricAccumulator() for t in targets}
    sc_parts: dict[str, list] = {t: [] for t in targets}
    n_steps, example = 0, None
    for k, exp in enumerate(experiments):
        steps = scored_steps(len(exp), cfg.margin, cfg.step)
        x = normaliser.transform(np.asarray(exp[:, in_idx], dtype=np.float32), inputs)
        pred = predict_experiment(model, x, window, steps, device, cfg.batch_size)
        pred = normaliser.inverse(pred, targets)
        true = np.asarray(exp[steps][:, tgt_idx], dtype=np.float64)
        n_steps += len(steps)
        for j, t in enumerate(targets):
            acc[t].update(true[:, j], pred[:, j])
            if cfg.step == 1 and len(steps) >= cfg.sc_window:
                pairs = M.signal_complexity_pairs(true[:, j], pred[:, j], cfg.sc_window, cfg.sc_stride)
                sc_parts[t].append(pairs)
        if k == 0:
            keep = min(len(steps), example_steps)
            example = {
                "steps": steps[:keep],
                "true": true[:keep].astype(np.float32),
                "pred": pred[:keep].astype(np.float32),
                "targets": list(targets),
            }
    scores = {t: acc[t].compute() for t in targets}
    sc_pairs = {
        t: (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]))
        for t, parts in sc_parts.items()
        if parts
    }
    for t, (sc, smape) in sc_pairs.items():
        scores[t]["smape_top_sc"] = top_complexity_smape(sc, smape)
    return SplitScores(scores, n_steps, len(experiments), sc_pairs, example)


def split_metrics(split: str, scores: SplitScores) -> dict[str, float]:
    """A split's final metrics under their record names: `{split}/{target}/{metric}` for each target,
    `{split}/mean/{metric}` (the mean over the targets, for a metric every target has) and
    `{split}/n_steps`."""
    out = {}
    for target, values in scores.metrics.items():
        for name, v in values.items():
            out[record.score_name(split, target, name)] = float(v)
    for name in record.SCORES:
        vals = [values[name] for values in scores.metrics.values() if name in values]
        if len(vals) == len(scores.metrics):
            out[record.score_name(split, record.MEAN, name)] = float(np.mean(vals))
    out[record.steps_name(split)] = float(scores.n_steps)
    return out


def write_split_arrays(split: str, scores: SplitScores, folder: Path) -> list[Path]:
    """The split's SC-SMAPE pairs and its prediction example as npz files under `folder`, at their
    artifact paths (`record.sc_smape_artifact`, `record.prediction_artifact`); returns the files written
    (none for what the split does not have)."""
    written = []
    pairs = {}
    for t, (sc, smape) in scores.sc_pairs.items():
        pairs[f"{t}/sc"], pairs[f"{t}/smape"] = sc, smape
    if pairs:
        written.append(_savez(folder / record.sc_smape_artifact(split), pairs))
    if scores.example is not None:
        ex = scores.example
        arrays = dict(steps=ex["steps"], true=ex["true"], pred=ex["pred"], targets=np.array(ex["targets"]))
        written.append(_savez(folder / record.prediction_artifact(split), arrays))
    return written


def _savez(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    return path


def top_complexity_smape(sc: np.ndarray, smape: np.ndarray, quantile: float = 0.75) -> float:
    """Mean window SMAPE (%) over the windows whose signal complexity is in the top quartile: the error
    where the signal changes most, which the TV-weighted loss is meant to improve. Both sides of a
    comparison see the same ground truth on the same steps, so they share the windows this selects."""
    return float(np.mean(smape[sc >= np.quantile(sc, quantile)]))
