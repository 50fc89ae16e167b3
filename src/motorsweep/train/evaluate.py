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


@torch.inference_mode()
def predict_experiment(
    model: torch.nn.Module,
    x: np.ndarray,
    window: int,
    steps: np.ndarray,
    device: torch.device,
    batch_size: int = 2048,
    fast: bool = True,
) -> np.ndarray:
    """Normalised predictions at `steps` for one experiment.

    x: (T, C_in) normalised inputs. Returns (len(steps), C_out).

    fast=False runs the whole model on every window it scores (the reference). fast=True (the default)
    gives the same predictions, within float32 rounding, with less work where the model's structure
    allows: a ConvNet's convolutions are computed once over the experiment (`_predict_convnet`) and a
    RecurrentNet's per-step head only where a step is scored (`_predict_recurrent`).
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
        if fast and (plan := convnet_plan(model)) is not None and np.all(np.diff(starts) == 1):
            return _predict_convnet(model, plan, xt, window, int(starts[0]), len(starts)).cpu().numpy()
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
    recurrent = fast and _is_recurrent_net(model)
    for i in range(0, len(starts), batch_size):
        s = torch.as_tensor(starts[i : i + batch_size], device=device)
        sel = (nearest >= i) & (nearest < i + batch_size)
        if not sel.any():
            continue
        if recurrent:
            out[sel] = _predict_recurrent(model, views[s], nearest[sel] - i, offset[sel]).cpu().numpy()
            continue
        pred = model(views[s]).float().cpu().numpy()  # (b, C_out, W)
        out[sel] = pred[nearest[sel] - i, :, offset[sel]]
    return out


# ---- fast paths: the same predictions with less work ------------------------------------------------------


@dataclass
class ConvNetPlan:
    """What `_predict_convnet` needs of a ConvNet: the product of its strides (= the number of phases),
    the length of its last feature map, the head's first Linear and the per-row layers after it."""

    phases: int
    length: int
    first: torch.nn.Linear
    rest: torch.nn.Module


def convnet_plan(model: torch.nn.Module) -> ConvNetPlan | None:
    """The plan for a ConvNet (unpadded, undilated Conv1d + ReLU layers, then Flatten -> Linear -> row-wise
    layers), else None (the model is scored window by window)."""
    from motorsweep.models.cnn import ConvNet, conv_lengths

    if not isinstance(model, ConvNet) or not isinstance(getattr(model, "convs", None), torch.nn.ModuleList):
        return None
    kernels, strides = [], []
    for layer in model.convs:
        conv = layer[0] if isinstance(layer, torch.nn.Sequential) and len(layer) else None
        if not (isinstance(conv, torch.nn.Conv1d) and conv.padding == (0,) and conv.dilation == (1,)
                and conv.groups == 1 and all(isinstance(m, torch.nn.ReLU) for m in layer[1:])):
            return None
        kernels.append(conv.kernel_size[0])
        strides.append(conv.stride[0])
    head = list(model.head) if isinstance(getattr(model, "head", None), torch.nn.Sequential) else []
    rowwise = (torch.nn.Linear, torch.nn.ReLU, torch.nn.Dropout)
    flat = head[0] if head and isinstance(head[0], torch.nn.Flatten) else None
    if not (len(head) >= 2 and flat is not None and (flat.start_dim, flat.end_dim) == (1, -1)
            and isinstance(head[1], torch.nn.Linear)
            and all(isinstance(m, rowwise) for m in head[2:])):
        return None
    return ConvNetPlan(int(np.prod(strides)), conv_lengths(model.window, kernels, strides)[-1], head[1],
                       torch.nn.Sequential(*head[2:]))


def _predict_convnet(model, plan: ConvNetPlan, xt: torch.Tensor, window: int, first_start: int, n: int,
                     chunk: int = 8192) -> torch.Tensor:
    """A ConvNet's outputs for the `n` consecutive windows starting at `first_start` of xt (C_in, T).

    Unpadded convolutions are shift-equivariant: the windows starting at s, s + D, s + 2D, ... (D the
    product of the strides) share their feature maps, shifted by one position per window. So the
    experiment is cut into D phases (phase p starts at s + p), the model's own conv layers run once over
    each phase, and the head's first Linear, whose input is a feature map of `plan.length` positions
    flattened channel-major, becomes a convolution of that length over the phase's feature map; the
    row-wise rest of the head follows. Per scored step that is each layer's work for one output
    position instead of a whole window's. Chunks of about `chunk` windows bound the memory.
    """
    D, L = plan.phases, plan.length
    weight = plan.first.weight.reshape(plan.first.out_features, -1, L)  # (H, C_last, L): flatten order
    per_phase = max(1, chunk // D)
    # zeros after the end: the last chunk's extra windows (dropped) may run past the experiment
    xt = torch.nn.functional.pad(xt, (0, D * per_phase + D))
    outs = []
    for a in range(0, n, D * per_phase):
        m = min(per_phase, -(-(n - a) // D))  # windows per phase in this chunk
        span = (m - 1) * D + window  # the input one phase's m windows cover
        seg = xt[:, first_start + a : first_start + a + span + D - 1]
        h = seg.unfold(1, span, 1).permute(1, 0, 2).contiguous()  # (D, C_in, span): phase p at offset p
        for layer in model.convs:
            h = layer(h)  # (D, C, ...): the model's own layers
        h = torch.nn.functional.conv1d(h, weight, plan.first.bias)  # (D, H, m)
        rows = h.permute(2, 0, 1).reshape(m * D, -1)  # row u * D + p: the window at first_start + a + uD + p
        outs.append(plan.rest(rows)[: n - a].float())
    return torch.cat(outs)


def _is_recurrent_net(model: torch.nn.Module) -> bool:
    from motorsweep.models.recurrent import RecurrentNet

    return isinstance(model, RecurrentNet) and getattr(model.rnn, "batch_first", False)


def _predict_recurrent(model, windows: torch.Tensor, rows: np.ndarray, offsets: np.ndarray) -> torch.Tensor:
    """A RecurrentNet's outputs at (window rows[i], position offsets[i]) of `windows` (b, C_in, W).

    The recurrence is causal, so it runs only as far into the windows as the last position asked for;
    the per-step head (most of the model's work) runs only on the positions asked for, about half of
    them, instead of on every one."""
    upto = int(offsets.max()) + 1
    h = model.recurrence(windows[:, :, :upto].transpose(1, 2))  # (b, upto, hidden)
    picked = h[torch.as_tensor(rows, device=h.device), torch.as_tensor(offsets, device=h.device)]
    return model.head(picked).float()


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
