"""Typed view of the runner's configuration (`conf/config.yaml`).

Hydra merges the YAML onto these dataclasses, so a misspelt top-level key or a wrong type fails at
start-up with Hydra's own message. The `model`, `loss` and `dataset` groups are typed by their own
modules (each model, loss and dataset kind has its own dataclass) and checked by `validate()` before
anything heavy runs.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from motorsweep.signals import TARGETS


@dataclass
class TrainerConfig:
    optimizer: str = "adam"  # adam | sgd
    lr: float = 1e-3
    momentum: float = 0.9  # sgd only
    weight_decay: float = 0.0
    lr_schedule: str = "none"  # none | cosine | plateau
    batch_size: int = 256
    epochs: int = 20
    patience: int = 5  # early stopping on validation loss, in epochs
    grad_clip: Optional[float] = 1.0  # max gradient norm; null turns clipping off
    train_stride: int = 1  # hop between training windows
    windows_per_epoch: Optional[int] = None  # random subset of training windows per epoch; null = all
    val_windows: Optional[int] = 20000  # fixed subset of validation windows for the epoch loss
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    amp: bool = True  # mixed precision (bf16 autocast) when on CUDA
    num_workers: int = 0  # DataLoader workers; 0 avoids joblib/loky crashes with forked workers
    threads: Optional[int] = None  # torch intra-op threads; null keeps torch's default
    progress: bool = True


@dataclass
class EvalConfig:
    splits: list[str] = field(default_factory=lambda: ["val", "test"])
    # Leave out this many steps at both ends of every experiment: half the largest window of the
    # paper's sweep (200), so every model is scored on the same time steps (SPEC section 4).
    margin: int = 100
    step: int = 1  # score every `step`-th time step (same for all models => rows stay comparable)
    max_experiments: Optional[int] = None  # score only the first N experiments of a split
    batch_size: int = 2048
    sc_window: int = 100  # signal-complexity window (SPEC section 7)
    sc_stride: int = 10
    figure_seconds: float = 20.0  # span of the prediction figure


@dataclass
class MlflowConfig:
    tracking_uri: Optional[str] = None  # null: sqlite:///<root>/mlflow.db
    experiment: str = "motorsweep"


@dataclass
class DebugConfig:
    # Fault injection for tests: make the training loss NaN at this optimiser step.
    nan_at_step: Optional[int] = None


@dataclass
class RunConfig:
    model: Any = None
    loss: Any = None
    dataset: Any = None
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    mlflow: MlflowConfig = field(default_factory=MlflowConfig)
    debug: DebugConfig = field(default_factory=DebugConfig)
    window: int = 100
    target: str = "i_d"  # i_d | i_q | torque | all
    seed: int = 0
    mode: str = "train"  # train | evaluate
    init_from: Optional[str] = None  # MLflow run id: start from (or, in evaluate mode, score) its weights
    force: bool = False  # rerun even when a finished run with the same configuration hash exists
    sweep: Any = None  # name of the sweep file that set this run up (sweeps/NAME.yaml), if any
    # The simulated dataset a scale trains on, for sweeps that fine-tune from it (init_from:
    # dataset:${finetune_source}); it shapes a run only through the init_from run it resolves to.
    finetune_source: Optional[str] = None
    # A sweep over windows x models: jobs whose window the model does not accept end as
    # "not applicable" (no run logged) instead of failing the sweep.
    skip_unsupported_window: bool = False


def register() -> None:
    ConfigStore.instance().store(name="motorsweep_schema", node=RunConfig)


# Keys that do not change a run's numbers: they stay out of its configuration hash, so moving a sweep to
# another machine, store or launcher still finds its finished runs.
_UNSHAPING = (
    "skip_unsupported_window",
    "mlflow",
    "force",
    "sweep",
    "finetune_source",
    "trainer.device",
    "trainer.num_workers",
    "trainer.threads",
    "trainer.progress",
    "eval.batch_size",
)


def targets_of(target: str) -> list[str]:
    """'all' -> the three targets; a single name -> [name]; anything else is a clear error."""
    if target == "all":
        return list(TARGETS)
    if target not in TARGETS:
        raise ValueError(f"target={target!r} is not one of {', '.join(TARGETS)} or 'all'")
    return [target]


def resolved(cfg: DictConfig) -> dict:
    """The run's configuration as a plain dict, interpolations resolved, without Hydra's node."""
    out = OmegaConf.to_container(cfg, resolve=True)
    out.pop("hydra", None)
    return out


def _shaped(cfg: dict, drop: tuple[str, ...]) -> dict:
    """A JSON-clean deep copy of `cfg` without the dotted keys in `drop`."""
    shaped = json.loads(json.dumps(cfg, sort_keys=True, default=str))
    for dotted in drop:
        node = shaped
        *parents, leaf = dotted.split(".")
        for p in parents:
            node = node.get(p, {}) if isinstance(node, dict) else {}
        if isinstance(node, dict):
            node.pop(leaf, None)
    return shaped


def _digest(obj: Any) -> str:
    blob = json.dumps(obj, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def config_hash(cfg: dict, resolved: dict[str, Any] | None = None) -> str:
    """sha256 (16 hex) of everything that shapes a run's result: the run's identity.

    cfg: the run configuration (`resolved(...)`). resolved: what is only known at run time and changes
    the numbers, e.g. {"init_from": <the source run id>, "device": "cuda", "precision": "bf16",
    "dataset_digest": ...}. An "init_from" entry replaces the configured reference (`dataset:cpu`), so
    retraining the source model makes a new identity; every other entry is one more field of the hash
    (None entries are left out, so adding a field later keeps the identities that do not set it).
    """
    shaped = _shaped(cfg, _UNSHAPING)
    extra = {k: v for k, v in (resolved or {}).items() if v is not None}
    if "init_from" in extra:
        shaped["init_from"] = extra.pop("init_from")
    if extra:
        shaped["resolved"] = extra
    return _digest(shaped)


# What a table holds constant across its cells (the report's comparability rule): everything that
# shapes a run except what a table varies or keys its cells by.
_TABLE_AXES = ("model", "window", "target", "seed", "init_from", "loss", "mode", "dataset")
# Settings that change how a split is scored but not the weights; eval.splits only says which are.
SCORING_KEYS = ("margin", "step", "max_experiments")


def run_settings(cfg: dict, precision: str) -> dict[str, Any]:
    """The settings a table holds equal between the runs it compares, as a flat {dotted key: value}.

    "eval.margin", "eval.step", "eval.max_experiments": how the splits were scored; "trainer.*" (less
    the keys that do not shape numbers): how the weights were trained; "precision": e.g. "cpu/fp32",
    "cuda/bf16". Every other shaping key that is not a table axis (model, window, target, seed,
    init_from, loss, mode, dataset) is kept too under its dotted name (e.g. "debug.nan_at_step"). An
    evaluation run (mode=evaluate) trains nothing: no trainer keys. The report names the differing
    keys in its notes, so they stay readable rather than hashed.
    """
    shaped = _shaped(cfg, _UNSHAPING + _TABLE_AXES)
    flat: dict[str, Any] = {}

    def walk(node: Any, key: str) -> None:
        if isinstance(node, dict) and node:
            for k in sorted(node):
                walk(node[k], f"{key}.{k}" if key else k)
        else:
            flat[key] = node

    walk(shaped, "")
    for k in [k for k in flat if k.startswith("eval.") and k.split(".", 1)[1] not in SCORING_KEYS]:
        del flat[k]  # the SC window, figure span, splits list: not the table's numbers
    if cfg.get("mode") == "evaluate":  # scores given weights: the trainer preset shapes nothing
        flat = {k: v for k, v in flat.items() if not k.startswith("trainer.")}
    flat["precision"] = precision
    return flat


def settings_key(settings: dict[str, Any]) -> str:
    """A short digest of `run_settings(...)`: equal digests, comparable runs (a tag, for MLflow search)."""
    return _digest(settings)
