"""Training losses (docs/reference.md §6): `mse` and the total-variation-weighted `tv_mse`.

Every loss has the signature ``loss(pred, y_window) -> scalar tensor`` and works with every model:

* ``y_window``: ``(B, C, W)``, the whole normalised target window, always (what `WindowDataset` yields).
* ``pred``: ``(B, C, W)`` from a seq2seq model, or ``(B, C)`` from a middle-value model (FFNN, CNN), which
  is compared with ``y_window[..., W // 2]``.

Build one from its config with `make_loss(loss_cfg)`; ``loss_cfg`` is a mapping (or DictConfig) with
``name:`` and that loss's options, as in ``conf/loss/<name>.yaml``.  Results follow the dtype and device
of ``pred``.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from motorsweep import paths

LossFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


# ---------------------------------------------------------------------------------------------------------
# Shared pieces
# ---------------------------------------------------------------------------------------------------------


def _aligned_target(pred: torch.Tensor, y_window: torch.Tensor) -> torch.Tensor:
    """The part of ``y_window`` that ``pred`` predicts, checked for shape and cast to ``pred``'s dtype.

    Returns ``y_window`` itself ``(B, C, W)`` for a seq2seq ``pred`` and the middle value
    ``y_window[..., W // 2]`` ``(B, C)`` for a middle-value ``pred``.
    """
    if y_window.dim() != 3:
        raise ValueError(
            f"y_window must be the whole target window (B, C, W); got shape {tuple(y_window.shape)}"
        )
    b, c, w = y_window.shape
    if pred.dim() == 3:
        if tuple(pred.shape) != (b, c, w):
            raise ValueError(
                f"seq2seq pred shape {tuple(pred.shape)} does not match y_window shape "
                f"{tuple(y_window.shape)} (expected pred (B, C, W) = {(b, c, w)})"
            )
        target = y_window
    elif pred.dim() == 2:
        if tuple(pred.shape) != (b, c):
            raise ValueError(
                f"middle-value pred shape {tuple(pred.shape)} does not match y_window shape "
                f"{tuple(y_window.shape)} (expected pred (B, C) = {(b, c)})"
            )
        target = y_window[..., w // 2]
    else:
        raise ValueError(
            f"pred must be (B, C, W) (seq2seq) or (B, C) (middle value); got shape {tuple(pred.shape)} "
            f"for y_window {tuple(y_window.shape)}"
        )
    # The target is data, never a thing to differentiate through; match pred's dtype so a float64 or
    # half-precision model does not get silent promotion.
    return target.to(dtype=pred.dtype)


def _per_sample_se(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Squared error per (sample, channel): mean over the window, or the single middle point. ``(B, C)``."""
    se = (pred - target) ** 2
    return se.mean(dim=-1) if se.dim() == 3 else se


def total_variation(y_window: torch.Tensor) -> torch.Tensor:
    """Total variation of each target window, ``sum_t |y_t - y_{t+1}|`` over its W-1 steps.

    ``y_window``: ``(B, C, W)`` -> ``(B, C)``, same dtype and device, in the (normalised) target's units.
    A window of length 1 has total variation 0.
    """
    if y_window.dim() != 3:
        raise ValueError(f"total_variation expects (B, C, W); got shape {tuple(y_window.shape)}")
    return (y_window[..., 1:] - y_window[..., :-1]).abs().sum(dim=-1)


# ---------------------------------------------------------------------------------------------------------
# The losses
# ---------------------------------------------------------------------------------------------------------


def mse(pred: torch.Tensor, y_window: torch.Tensor) -> torch.Tensor:
    """Mean squared error on normalised targets; scalar tensor.

    Seq2seq ``pred`` ``(B, C, W)``: the mean over every sample, channel and time step (the same number as
    ``torch.nn.functional.mse_loss(pred, y_window)``).  Middle-value ``pred`` ``(B, C)``: the mean over
    samples and channels of ``(pred - y_window[..., W // 2])**2``.
    """
    target = _aligned_target(pred, y_window)
    return _per_sample_se(pred, target).mean()


def tv_mse(
    pred: torch.Tensor,
    y_window: torch.Tensor,
    floor: float = 0.01,
    normalise: bool = True,
    per_target: bool = False,
) -> torch.Tensor:
    """Total-variation-weighted MSE (the paper's TV-WeightMSE, with a floor and a weight normalisation).

    Per sample i and output channel c:

        tv_ic  = sum_{t=1}^{W-1} |y_ic,t - y_ic,t+1|          total variation of the whole target window
        se_ic  = mean_t (pred_ic,t - y_ic,t)**2               seq2seq: averaged over the window
               = (pred_ic - y_ic,W//2)**2                     middle value: the single predicted point
        w_ic   = max(tv_ic, floor)
        w_ic  /= mean_{i,c}(w_ic)                             only if ``normalise`` (a detached constant)
               or mean_i(w_ic)                               with ``per_target``: each channel apart
        loss   = mean_{i,c}(w_ic * se_ic)

    The paper's formula is ``(1/N) sum_i TV_i * (1/T) sum_t (y_i,t - yhat_i,t)**2``: that is
    ``floor=0, normalise=False`` here (averaged over channels too, for multi-output models).

    Defaults and why:

    * ``floor = 0.01`` (in normalised target units, where the training split spans (-1, 1)): in the raw
      formula a flat window - the steady state that fills most of every experiment - has weight 0, so the
      model is never taught to hold a steady value.  A floor of 1 % of the half-range keeps those windows in
      the loss while still weighting a window with a real transient (TV of order 0.1 to 1) 10 to 100 times
      more.  ``floor=0`` gives the raw behaviour.
    * ``normalise = True``: the raw weights scale the loss by the batch's mean TV, which depends on the
      window length, the target and the data set, so a learning rate tuned for ``mse`` would be off by that
      factor and would change from batch to batch.  Dividing by the batch-mean weight keeps the *relative*
      weighting of the paper while the loss keeps the scale of ``mse`` (for equal weights it *is* mse).
      The mean is over all samples and channels of the batch, as in the formula.  If every weight is 0
      (``floor=0`` and a batch of flat windows) the loss is 0, as in the raw formula.
    * ``per_target = False``: a multi-output model (``target=all``) then also weights its targets against
      each other by their mean TV (on the ``cpu`` set's training windows i_d 0.55, i_q 1.28, torque 1.18
      of the mean), which the paper's protocol, one model per target, never does.  ``per_target=True``
      normalises each output channel's weights by their own batch mean: the targets weigh as in ``mse``
      and the TV weighting acts within each target only.  A single-output model is the same either way.

    The weights depend only on the target and are detached: gradients flow to ``pred`` only.

    ``pred``: ``(B, C, W)`` or ``(B, C)``; ``y_window``: ``(B, C, W)``; returns a scalar tensor in
    ``pred``'s dtype and device.
    """
    if floor < 0:
        raise ValueError(f"tv_mse floor must be >= 0; got {floor}")
    target = _aligned_target(pred, y_window)
    se = _per_sample_se(pred, target)  # (B, C)
    with torch.no_grad():
        weight = total_variation(y_window.detach().to(dtype=pred.dtype)).clamp_min(floor)
        if normalise:
            # clamp: an all-zero batch (floor 0) keeps weights 0 instead of 0/0 = NaN.
            mean = weight.mean(0, keepdim=True) if per_target else weight.mean()
            weight = weight / mean.clamp_min(torch.finfo(weight.dtype).tiny)
    return (weight * se).mean()


# ---------------------------------------------------------------------------------------------------------
# Whole-set values: sums that add up over batches
# ---------------------------------------------------------------------------------------------------------

LossSums = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


def mse_sums(pred: torch.Tensor, y_window: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(sum of per-(sample, channel) squared errors, their count)``: summed over batches and divided
    once, the `mse` of the whole set."""
    se = _per_sample_se(pred, _aligned_target(pred, y_window))
    return se.sum(), torch.tensor(float(se.numel()), dtype=se.dtype, device=se.device)


def tv_mse_sums(
    pred: torch.Tensor,
    y_window: torch.Tensor,
    floor: float = 0.01,
    normalise: bool = True,
    per_target: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(sum of w * se, sum of w)`` with ``normalise``, else ``(sum of w * se, count)``: summed over
    batches and divided once, the `tv_mse` of the whole set, ``sum w*se / sum w``; with ``per_target``
    both per output channel, (C,), and the whole set's value the mean over channels of their ratios.

    A batch's `tv_mse` divides by that batch's mean weight, so the mean of batch values weights a calm
    stretch of validation windows like a transient-rich one; these sums do not."""
    se = _per_sample_se(pred, _aligned_target(pred, y_window))
    with torch.no_grad():
        weight = total_variation(y_window.detach().to(dtype=pred.dtype)).clamp_min(floor)
    if normalise and per_target:
        return (weight * se).sum(0), weight.sum(0)
    den = weight.sum() if normalise else torch.tensor(float(se.numel()), dtype=se.dtype, device=se.device)
    return (weight * se).sum(), den


def loss_sums(loss_fn: LossFn) -> LossSums | None:
    """The sums form of a loss `make_loss` built (``fn(pred, y_window) -> (numerator, denominator)``);
    None for any other callable (its whole-set value is then a sample-weighted mean of batch values)."""
    func = getattr(loss_fn, "func", None)
    for entry in LOSSES.values():
        if func is entry.fn:
            return functools.partial(entry.sums, **loss_fn.keywords)
    return None


def whole_set_value(numerator, denominator) -> float:
    """numerator / denominator of `loss_sums` totals; 0 when every weight is 0 (as the batch formula).
    Per-channel totals ((C,) arrays): the mean over channels of their ratios."""
    num, den = np.atleast_1d(np.asarray(numerator, float)), np.atleast_1d(np.asarray(denominator, float))
    return float(np.mean([n / d if d > 0 else 0.0 for n, d in zip(num, den, strict=True)]))


# ---------------------------------------------------------------------------------------------------------
# Configs and the registry
# ---------------------------------------------------------------------------------------------------------


# The dataclasses type the keys; the values are in conf/loss/<name>.yaml (loss_config fills from there
# what a mapping leaves out), as the models' are in conf/model/.


@dataclass
class MSEConfig:
    """``conf/loss/mse.yaml``: plain mean squared error, no options."""

    name: str


@dataclass
class TVMSEConfig:
    """``conf/loss/tv_mse.yaml``: see `tv_mse` for the formula and why its values."""

    name: str
    floor: float  # lower bound of a window's TV weight, normalised target units
    normalise: bool  # divide the weights by their batch mean (loss keeps mse's scale)
    per_target: bool  # normalise each output channel apart (multi-output models)


@dataclass(frozen=True)
class _LossEntry:
    config: type
    fn: Callable[..., torch.Tensor]
    sums: Callable[..., tuple[torch.Tensor, torch.Tensor]]  # (numerator, denominator) of the whole set


LOSSES: dict[str, _LossEntry] = {
    "mse": _LossEntry(MSEConfig, mse, mse_sums),
    "tv_mse": _LossEntry(TVMSEConfig, tv_mse, tv_mse_sums),
}


@functools.cache
def _defaults(name: str) -> dict:
    """conf/loss/<name>.yaml as a plain dict, read once."""
    return OmegaConf.to_container(OmegaConf.load(paths.CONF_DIR / "loss" / f"{name}.yaml"))


def loss_config(loss_cfg: Mapping[str, Any] | Any) -> MSEConfig | TVMSEConfig:
    """Validate ``loss_cfg`` (mapping, DictConfig or one of the config dataclasses) into its typed config.

    Missing options take the values of ``conf/loss/<name>.yaml``; an unknown loss name, an unknown key or
    a wrong type raises ``ValueError`` naming it and what is allowed.
    """
    if dataclasses.is_dataclass(loss_cfg) and not isinstance(loss_cfg, type):
        loss_cfg = dataclasses.asdict(loss_cfg)
    raw = OmegaConf.to_container(OmegaConf.create(loss_cfg), resolve=True) if loss_cfg is not None else {}
    if not isinstance(raw, dict) or "name" not in raw:
        raise ValueError(f"loss config needs a 'name' (one of {', '.join(LOSSES)}); got {loss_cfg!r}")
    name = raw["name"]
    if name not in LOSSES:
        raise ValueError(f"unknown loss {name!r}; available losses: {', '.join(LOSSES)}")
    cls = LOSSES[name].config
    allowed = [f.name for f in dataclasses.fields(cls)]
    unknown = [k for k in raw if k not in allowed]
    if unknown:
        raise ValueError(
            f"unknown key(s) {', '.join(map(repr, unknown))} in loss config {name!r}; "
            f"allowed keys: {', '.join(allowed)}"
        )
    try:
        merged = OmegaConf.merge(OmegaConf.structured(cls), _defaults(name), raw)
    except OmegaConfBaseException as e:  # wrong type, e.g. floor: "a lot"
        raise ValueError(f"invalid loss config {name!r}: {e}") from e
    cfg = OmegaConf.to_object(merged)
    if isinstance(cfg, TVMSEConfig) and cfg.floor < 0:
        raise ValueError(f"tv_mse floor must be >= 0; got {cfg.floor}")
    return cfg


def make_loss(loss_cfg: Mapping[str, Any] | Any) -> LossFn:
    """The loss function a config names: ``fn(pred, y_window) -> scalar tensor``.

    ``loss_cfg``: ``{"name": "mse"}`` or ``{"name": "tv_mse", "floor": ..., "normalise": ...}`` (a mapping,
    a DictConfig from ``conf/loss/`` or a config dataclass).  The returned callable is a
    ``functools.partial`` of `mse` / `tv_mse` with the options bound (``.func`` and ``.keywords`` say which).
    """
    cfg = loss_config(loss_cfg)
    options = {k: v for k, v in dataclasses.asdict(cfg).items() if k != "name"}
    return functools.partial(LOSSES[cfg.name].fn, **options)
