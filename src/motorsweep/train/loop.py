"""One training loop for all 14 models: a module, a loss, batches of windows.

Nothing here knows which model it trains; the differences live in the models (their output mode) and
the loss (which handles seq2seq and middle-value predictions alike).
"""

from __future__ import annotations

import copy
import ctypes
import functools
import math
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass, field

import torch
from torch.utils.data import DataLoader, Dataset

from motorsweep.config import TrainerConfig
from motorsweep.losses import loss_sums, whole_set_value
from motorsweep.models.isa import cpu_bf16_native
from motorsweep.mt19937 import randperm_head
from motorsweep.progress import Progress


class NonFiniteLoss(RuntimeError):
    """The training or validation loss became NaN or infinite: the run stops and is marked failed."""


@dataclass
class TrainResult:
    best_state: dict
    best_epoch: int
    best_val_loss: float
    epochs_run: int
    stopped: str  # "early_stopping" | "plateau" (converged at the cap) | "epochs" (the cap, still improving)
    history: list[dict] = field(default_factory=list)
    first_batch_at: float | None = None  # time.time() when the first training batch was in hand


def pick_device(spec: str = "auto") -> torch.device:
    """'auto' -> CUDA when present, else CPU; otherwise the named device (a clear error if absent)."""
    if spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(spec)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"trainer.device={spec!r} but CUDA is not available here; use auto or cpu")
    return dev


_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc mallopt parameters (malloc.h)


@functools.cache
def reuse_freed_memory() -> bool:
    """Keep freed large buffers in this process's heap (glibc) instead of handing them back to the OS.

    A training step allocates and frees the same activation buffers (tens of MB) every batch. By default
    glibc serves each from a fresh mmap and unmaps it on free, so every batch pays page faults again:
    measured at batch 256, W = 100, 21,000 faults per step for the Shallow RNN and 121,000 for
    DiagBiRNN-Skip, whose steps took 30 % and 16 % less CPU time without them. The cost: the process keeps
    its peak heap (a few hundred MB for these models). Returns False where there is no glibc.
    Process-wide and idempotent; `fit` calls it.
    """
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    return bool(libc.mallopt(_M_MMAP_THRESHOLD, 1 << 30) and libc.mallopt(_M_TRIM_THRESHOLD, (1 << 31) - 1))


def autocast_dtype(device: torch.device, enabled: bool, cpu: bool = False) -> torch.dtype | None:
    """The dtype training autocasts to on `device` (None: float32 throughout).

    CUDA: bf16 (no gradient scaler needed), fp16 where bf16 is missing. CPU runs stay in float32 (what
    every CPU runs) unless `cpu` asks for bf16 and the CPU has it in hardware (`trainer.cpu_amp`)."""
    if enabled and device.type == "cuda":
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    if enabled and cpu and device.type == "cpu" and cpu_bf16_native():
        return torch.bfloat16
    return None


def precision_name(device: torch.device, enabled: bool, cpu: bool = False) -> str:
    """ "fp32", "bf16" or "fp16": what `autocast_dtype` resolves to, as a tag and a hash field."""
    dtype = autocast_dtype(device, enabled, cpu)
    return {None: "fp32", torch.bfloat16: "bf16", torch.float16: "fp16"}[dtype]


def _autocast(device: torch.device, dtype: torch.dtype | None):
    return nullcontext() if dtype is None else torch.autocast(device.type, dtype=dtype)


def batches(ds: Dataset, indices: torch.Tensor, batch_size: int, num_workers: int = 0):
    """(x, y) batches of the windows `indices`, in that order.

    A WindowDataset gathers a whole batch in one indexing op (`ds.batch`); any other Dataset of (x, y)
    items goes through a DataLoader.
    """
    if hasattr(ds, "batch"):
        for k in range(0, len(indices), batch_size):
            yield ds.batch(indices[k : k + batch_size])
    else:
        yield from DataLoader(
            torch.utils.data.Subset(ds, indices.tolist()), batch_size=batch_size, num_workers=num_workers
        )


def n_batches(n: int, batch_size: int) -> int:
    return -(-n // batch_size)


def make_optimizer(model: torch.nn.Module, cfg: TrainerConfig) -> torch.optim.Optimizer:
    """Adam or SGD, as PyTorch's fused kernels where the parameters' device has them (CPU and CUDA).

    The default optimiser runs a parameter's update as separate elementwise ops (Adam: seven, each a
    pass through memory); the fused kernel makes one pass. On CPU the Shallow FFNN's Adam step took 2.1
    ms that way against 0.7 fused, beside 5.4 ms of forward and backward at batch 128: its training step
    1.14-1.21x faster, the CNNs' 1.05x (`bench/bench_trainer_step.py`). The update is the same formula,
    equal to float32 round-off."""
    params = list(model.parameters())
    fused = all(p.device.type in ("cpu", "cuda") and p.is_floating_point() for p in params) or None
    if cfg.optimizer == "adam":
        return torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay, fused=fused)
    if cfg.optimizer == "sgd":
        return torch.optim.SGD(
            params, lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay, fused=fused
        )
    raise ValueError(f"trainer.optimizer={cfg.optimizer!r}: use adam or sgd")


def make_schedule(opt: torch.optim.Optimizer, cfg: TrainerConfig):
    if cfg.lr_schedule == "none":
        return None
    if cfg.lr_schedule == "cosine":
        return torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(cfg.epochs, 1))
    if cfg.lr_schedule == "plateau":
        patience = cfg.lr_patience if cfg.lr_patience is not None else max(1, cfg.patience // 2)
        return torch.optim.lr_scheduler.ReduceLROnPlateau(
            opt, patience=patience, threshold=cfg.min_improvement, threshold_mode="rel"
        )
    raise ValueError(f"trainer.lr_schedule={cfg.lr_schedule!r}: use none, cosine or plateau")


@torch.no_grad()
def mean_loss(model, loss_fn, loader, device, dtype: torch.dtype | None = None) -> float:
    """The loss of the whole set of (x, y) batches in `loader`, under autocast to `dtype` (None: none).

    A loss from `make_loss` adds its numerator and denominator over the batches and divides once (for
    tv_mse: sum w*se / sum w), so the value does not depend on how the set is cut into batches. Any other
    loss function: the sample-weighted mean of its batch values."""
    model.eval()
    sums = loss_sums(loss_fn)
    num, den = 0.0, 0.0
    for x, y in loader:
        x, y = x.to(device, non_blocking=True), y.to(device, non_blocking=True)
        with _autocast(device, dtype):
            pred = model(x).float()
        if sums is None:
            num, den = num + float(loss_fn(pred, y)) * len(x), den + len(x)
        else:
            n, d = sums(pred, y)  # 0-d, or (C,) per output channel (tv_mse per_target)
            num, den = num + n.double().cpu().numpy(), den + d.double().cpu().numpy()
    return whole_set_value(num, den)


def fit(
    model: torch.nn.Module,
    loss_fn: Callable,
    train_ds: Dataset,
    val_ds: Dataset,
    cfg: TrainerConfig,
    device: torch.device,
    seed: int,
    on_epoch: Callable[[dict], None] | None = None,
    nan_at_step: int | None = None,
    log: Callable[[str], None] = print,
) -> TrainResult:
    """Train `model` with early stopping on the validation loss; return the best weights.

    train_ds / val_ds yield (x (C_in, W), y (C_out, W)). An epoch is `cfg.windows_per_epoch` windows drawn
    without replacement (all when null); validation uses a fixed, seeded subset of `cfg.val_windows`.
    `on_epoch` receives each epoch's record (for tracking). Raises NonFiniteLoss on NaN/inf.
    """
    gen = torch.Generator().manual_seed(seed)
    n_train = len(train_ds) if cfg.windows_per_epoch is None else min(cfg.windows_per_epoch, len(train_ds))
    val_idx = torch.arange(len(val_ds))
    if cfg.val_windows is not None and cfg.val_windows < len(val_ds):
        pick = randperm_head(len(val_ds), cfg.val_windows, torch.Generator().manual_seed(seed + 1))
        val_idx = pick.sort().values

    reuse_freed_memory()
    model.to(device)
    dtype = autocast_dtype(device, cfg.amp, cfg.cpu_amp)
    opt = make_optimizer(model, cfg)
    schedule = make_schedule(opt, cfg)
    best_state, best_epoch, best_val = copy.deepcopy(model.state_dict()), 0, math.inf
    last_improving = math.inf  # the loss of the last epoch that improved by min_improvement
    history: list[dict] = []
    step, bad_epochs, stopped = 0, 0, "epochs"
    first_batch_at = None

    for epoch in range(1, cfg.epochs + 1):
        model.train()
        t0 = time.perf_counter()
        total, seen = 0.0, 0
        order = randperm_head(len(train_ds), n_train, gen)  # a fresh subset every epoch: randperm's head
        with Progress(
            n_batches(n_train, cfg.batch_size), f"epoch {epoch}/{cfg.epochs}", enabled=cfg.progress
        ) as bar:
            for x, y in batches(train_ds, order, cfg.batch_size):
                x, y = x.to(device, non_blocking=True), y.to(device, non_blocking=True)
                if first_batch_at is None:
                    first_batch_at = time.time()
                with _autocast(device, dtype):
                    loss = loss_fn(model(x).float(), y)
                step += 1
                if nan_at_step is not None and step >= nan_at_step:
                    loss = loss * float("nan")  # fault injection (tests)
                if not torch.isfinite(loss):
                    value = float(loss.detach())
                    raise NonFiniteLoss(f"training loss is {value} at epoch {epoch}, step {step}")
                opt.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.grad_clip is not None:
                    torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
                opt.step()
                total += float(loss.detach()) * len(x)
                seen += len(x)
                bar.update(1, extra=f"loss {total / seen:.4g}")
        train_time = time.perf_counter() - t0
        val_loss = mean_loss(
            model, loss_fn, batches(val_ds, val_idx, max(cfg.batch_size, 1024)), device, dtype
        )
        if not math.isfinite(val_loss):
            raise NonFiniteLoss(f"validation loss is {val_loss} at epoch {epoch}")
        lr = opt.param_groups[0]["lr"]
        record = {
            "epoch": epoch,
            "train/loss": total / max(seen, 1),
            "val/loss": val_loss,
            "lr": lr,
            "throughput": seen / max(train_time, 1e-9),
            "epoch_time_s": time.perf_counter() - t0,
        }
        history.append(record)
        improved = val_loss < best_val  # the best weights are kept however small the gain
        if improved:
            best_val, best_epoch = val_loss, epoch
            best_state = copy.deepcopy(model.state_dict())
        if val_loss < last_improving * (1.0 - cfg.min_improvement):
            last_improving, bad_epochs = val_loss, 0
        else:
            bad_epochs += 1
        log(
            f"epoch {epoch}/{cfg.epochs}  train {record['train/loss']:.5g}  val {val_loss:.5g}"
            f"{' *' if improved else '  '}  lr {lr:.2e}  {record['throughput']:,.0f} win/s"
            f"  {record['epoch_time_s']:.1f}s"
        )
        if on_epoch is not None:
            on_epoch(record)
        if isinstance(schedule, torch.optim.lr_scheduler.ReduceLROnPlateau):
            schedule.step(val_loss)
        elif schedule is not None:
            schedule.step()
        if bad_epochs >= cfg.patience:
            stopped = "early_stopping"
            break

    if stopped == "epochs" and bad_epochs >= cfg.plateau_epochs:
        stopped = "plateau"
    model.load_state_dict(best_state)
    return TrainResult(best_state, best_epoch, best_val, len(history), stopped, history, first_batch_at)
