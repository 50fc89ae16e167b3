"""Score a trained model on whole experiments, in physical units (docs/reference.md §4 and §7).

Every model is scored on the same time steps: each experiment loses `margin` steps at both ends (half
the largest window of the sweep) and keeps every `step`-th step in between. Middle-value models
(FFNN, CNN) predict each scored step from the window centred on it; seq2seq models predict tiles of W
steps that cover the experiment.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from motorsweep import metrics as M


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
    model,
    experiments: list[np.ndarray],
    normaliser,
    inputs: list[str],
    targets: list[str],
    window: int,
    device,
    margin: int = 100,
    step: int = 1,
    batch_size: int = 2048,
    sc_window: int = 100,
    sc_stride: int = 10,
    example_steps: int | None = None,
) -> SplitScores:
    """Metrics per target over all scored steps of `experiments` (raw (T, C) arrays in CHANNELS order).

    normaliser maps channels to (-1, 1); predictions are de-normalised before scoring.
    """
    from motorsweep.signals import channel_index

    in_idx, tgt_idx = channel_index(inputs), channel_index(targets)
    acc = {t: M.MetricAccumulator() for t in targets}
    sc_parts: dict[str, list] = {t: [] for t in targets}
    n_steps, example = 0, None
    for k, exp in enumerate(experiments):
        steps = scored_steps(len(exp), margin, step)
        x = normaliser.transform(np.asarray(exp[:, in_idx], dtype=np.float32), inputs)
        pred = normaliser.inverse(predict_experiment(model, x, window, steps, device, batch_size), targets)
        true = np.asarray(exp[steps][:, tgt_idx], dtype=np.float64)
        n_steps += len(steps)
        for j, t in enumerate(targets):
            acc[t].update(true[:, j], pred[:, j])
            if step == 1 and len(steps) >= sc_window:
                sc_parts[t].append(
                    M.signal_complexity_pairs(true[:, j], pred[:, j], window=sc_window, stride=sc_stride)
                )
        if k == 0:
            keep = len(steps) if example_steps is None else min(len(steps), example_steps)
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


def top_complexity_smape(sc: np.ndarray, smape: np.ndarray, quantile: float = 0.75) -> float:
    """Mean window SMAPE (%) over the windows whose signal complexity is in the top quartile: the error
    where the signal changes most, which the TV-weighted loss is meant to improve. Both sides of a
    comparison see the same ground truth on the same steps, so they share the windows this selects."""
    return float(np.mean(smape[sc >= np.quantile(sc, quantile)]))
