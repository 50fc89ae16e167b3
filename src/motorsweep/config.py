"""Typed view of the runner's configuration (`conf/config.yaml`).

Hydra merges the YAML onto these dataclasses, so a misspelt top-level key or a wrong type fails at
start-up. `validate(cfg)` then checks every value against what is allowed (ranges, choices, keys
added with Hydra's `+`, a window too short for the model, the dataset's own checks, the store) and
raises `ConfigError` naming key, value and what is allowed. It imports neither torch nor mlflow, so
a wrong command answers in about a second. The `model`, `loss` and `dataset` groups are typed by their
own modules (each model family, loss and dataset kind has its own dataclass): the dataset by `validate`,
the model and loss by `validate_groups()` (imports torch).
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import hashlib
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from motorsweep import paths, record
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
    # An epoch improves only if its validation loss is this fraction below the last improving one, for
    # early stopping and for the plateau schedule alike (0: any new best counts).
    min_improvement: float = 0.0
    # plateau schedule: epochs without improvement tolerated, the rate cut 10x on the next one, as PyTorch's
    # ReduceLROnPlateau counts (null: patience/2)
    lr_patience: Optional[int] = None
    # A run that reaches `epochs` has converged (stopped=plateau) when its last plateau_epochs epochs each
    # improved by less than min_improvement; otherwise its loss was still falling (stopped=epochs: the cap).
    plateau_epochs: int = 2
    grad_clip: Optional[float] = 1.0  # max gradient norm; null turns clipping off
    train_stride: int = 1  # hop between training windows
    windows_per_epoch: Optional[int] = None  # random subset of training windows per epoch; null = all
    val_windows: Optional[int] = 20000  # fixed subset of validation windows for the epoch loss
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    amp: bool = True  # mixed precision (bf16 autocast) when on CUDA
    # bf16 autocast on CPU too, where the CPU has bf16 in hardware (AVX512-BF16 or AMX; elsewhere float32
    # stays): steps 1.5-3.5x faster there for the FFNNs, CNNs and encoder-decoders, slower for the ReLU
    # RNNs (docs/benchmarks.md). Off by default: float32 runs on every CPU, bf16 is another computation.
    # The run's precision (a tag, and part of its hash) says what ran.
    cpu_amp: bool = False
    num_workers: int = 0  # DataLoader workers; 0 avoids joblib/loky crashes with forked workers
    threads: Optional[int] = None  # torch intra-op threads; null keeps torch's default
    progress: bool = True


@dataclass
class EvalConfig:
    splits: list[str] = field(default_factory=lambda: ["val", "test"])
    # Leave out this many steps at both ends of every experiment: half the largest window of the
    # paper's sweep (200), so every model is scored on the same time steps (docs/reference.md, Data pipeline).
    margin: int = 100
    step: int = 1  # score every `step`-th time step (same for all models => rows stay comparable)
    max_experiments: Optional[int] = None  # score only the first N experiments of a split
    batch_size: int = 2048
    sc_window: int = 100  # signal-complexity window (docs/reference.md, Metrics)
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
    # Mappings: each option has its own dataclass (a model family's, a loss's, a dataset kind's) and
    # OmegaConf types no union of dataclasses. Typed where used: models.model_config (build_model,
    # min_window), losses.loss_config (make_loss), data.dataset_config (ensure_dataset, validate).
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
    paths: Any = None  # conf/paths: the output root (motorsweep.paths.home()); shapes no result
    sweep: Any = None  # name of the sweep file that set this run up (conf/sweep/NAME.yaml), if any
    # The simulated dataset a scale trains on, for sweeps that fine-tune from it (init_from:
    # dataset:${finetune_source}); it shapes a run only through the init_from run it resolves to.
    finetune_source: Optional[str] = None
    # A sweep over windows x models: jobs whose window the model does not accept end as
    # "not applicable" (no run logged) instead of failing the sweep.
    skip_unsupported_window: bool = False


class ConfigError(ValueError):
    """A configuration value that cannot run: the message names the key, the value and what is allowed."""


REFERENCE = "docs/reference.md"  # the technical reference that messages point to


def _fail(key: str, value: Any, allowed: str) -> None:
    raise ConfigError(f"{key}={value!r}: {allowed}")


def _fields(schema) -> list[str]:
    return [f.name for f in dataclasses.fields(schema)]


def unknown_option_message(group: str, name: str, options: list[str]) -> str:
    """One line for a config group's option that has no file: the closest spelling, then all of them."""
    close = difflib.get_close_matches(name, options, n=1)
    hint = f"did you mean {group}={close[0]}? " if close else ""
    return f"{group}={name}: no such {group}; {hint}available: {', '.join(options)}"


def unknown_key_message(key: str, value: Any, known: list[str], plus: bool | None = False) -> str:
    """One line for a key the schema does not have: the close spellings and why `+key` does not help
    (`plus`: the command line added it with '+'; None: it may come from a config file too)."""
    parent, _, leaf = key.rpartition(".")
    close = difflib.get_close_matches(leaf, known, n=3)
    if not parent and isinstance(value, str):
        # `modle=cnn_deep`: the config group that has the value as an option comes first (not `mode`)
        close.sort(key=lambda k: not (paths.CONF_DIR / k / f"{value}.yaml").is_file())
    hint = f"did you mean {parent + '.' if parent else ''}{close[0]}? " if close else ""
    where = f"{parent}'s" if parent else "the top-level"
    return (
        f"unknown key {key} (value {value!r}): {hint}{where} keys are {', '.join(known)}. "
        + ("Nothing reads it, so motorsweep rejects it" if plus is None else
           f"'+{key}' adds a key that nothing reads, so motorsweep rejects it" if plus else
           f"Adding it as '+{key}=...' would not help: nothing reads that key")
    )


def _check_keys(node: Any, schema, prefix: str) -> None:
    if not isinstance(node, dict):
        return
    known = _fields(schema)
    for key, value in node.items():
        if key not in known:
            raise ConfigError(unknown_key_message(f"{prefix}{key}", value, known, plus=None))


def _positive(cfg: dict, key: str, optional: bool = False, zero_ok: bool = False, integer: bool = True):
    node = cfg
    *parents, leaf = key.split(".")
    for p in parents:
        node = node.get(p) or {}
    value = node.get(leaf)
    if value is None and optional:
        return
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (value >= 0 if zero_ok else value > 0) and (not integer or float(value).is_integer())
    if not ok:
        what = ("an integer" if integer else "a number") + (" >= 0" if zero_ok else " > 0")
        _fail(key, value, f"must be {what}" + (" or null" if optional else ""))


def _choice(key: str, value: Any, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        _fail(key, value, f"must be one of {', '.join(allowed)}")


def min_conv_window(kernels, strides) -> int:
    """Smallest window for which every unpadded Conv1d of a stack has an output of length >= 1: each
    layer needs (L-1)*s + k samples, counted back from one output sample. The one copy of this count
    (the models use it too); torch-free, so the start-up checks can call it."""
    length = 1
    for k, s in zip(reversed(list(kernels)), reversed(list(strides)), strict=True):
        length = (length - 1) * int(s) + int(k)
    return length


def conv_min_window(model_cfg: dict) -> int:
    """The smallest window a model accepts, from its config alone (no torch); models without
    convolutions take any window. Equals `motorsweep.models.min_window` once defaults are filled (tested)."""
    kernels, strides = model_cfg.get("kernels"), model_cfg.get("strides")
    if not kernels or not strides or len(kernels) != len(strides):
        return 1
    return min_conv_window(kernels, strides)


def window_shortfall(model_cfg: dict, window: int, min_window=conv_min_window) -> str | None:
    """The window rule: None when the model accepts `window`, else why not ("cnn_deep needs window >= 64").

    min_window counts the model's smallest window: `conv_min_window` from the config alone (the start-up
    checks, before torch loads) or `motorsweep.models.min_window` (the model's defaults filled in: the job
    and the launcher). A run stops on it; a sweep with `skip_unsupported_window` leaves the job out."""
    smallest = min_window(model_cfg)
    return f"{model_cfg['name']} needs window >= {smallest}" if window < smallest else None


def _writable(path: str | os.PathLike) -> bool:
    """Whether `path`, or the nearest folder above it that exists (where it would be created), can be
    written (a read-only mount, or a folder of another user's, cannot)."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return os.access(p, os.W_OK)


def check_store(uri: str | None, timeout_s: float = 2.0) -> None:
    """A tracking store that cannot work, found before a run opens: an output root or a SQLite file (or
    its folder) that cannot be written, a SQLite file that is not a database (named), an `http(s)://`
    server that does not answer (its URI named). ConfigError."""
    import sqlite3
    import urllib.error
    import urllib.request

    root = paths.home()
    if not _writable(root):
        raise ConfigError(
            f"the output root {root} is not writable (datasets, runs and Hydra's folders go there); run "
            f"from a writable folder or set MOTORSWEEP_HOME to one"
        )
    uri = str(uri) if uri else paths.default_tracking_uri()
    if uri.startswith("sqlite:///"):
        path = uri[len("sqlite:///"):].split("?", 1)[0]
        if path and path != ":memory:":
            for where in (path, os.path.dirname(os.path.abspath(path))):  # SQLite writes beside the file
                if not _writable(where):
                    raise ConfigError(
                        f"mlflow.tracking_uri={uri}: {where} is not writable; point mlflow.tracking_uri at "
                        f"a store in a writable folder"
                    )
        if path and path != ":memory:" and os.path.isfile(path) and os.path.getsize(path) > 0:
            try:
                with contextlib.closing(sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5)) as con:
                    con.execute("SELECT count(*) FROM sqlite_master").fetchone()
            except sqlite3.DatabaseError as exc:
                if "locked" in str(exc):
                    return  # busy, not damaged: the store's retries deal with it
                raise ConfigError(
                    f"mlflow.tracking_uri={uri}: the file {path} is not a usable SQLite database ({exc}); "
                    f"move it away (a new store is created) or point mlflow.tracking_uri elsewhere"
                ) from None
    elif uri.startswith(("http://", "https://")):
        try:
            urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=timeout_s).close()
        except urllib.error.HTTPError:
            return  # something answered; MLflow's client says if it is not an MLflow server
        except (urllib.error.URLError, OSError) as exc:
            reason = getattr(exc, "reason", exc)
            raise ConfigError(
                f"mlflow.tracking_uri={uri}: the tracking server does not answer ({reason}); start it "
                f"(mlflow server --host ... --port ...) or leave mlflow.tracking_uri unset (local store)"
            ) from None


def validate(cfg: dict, store: bool = True) -> None:
    """Every check of a resolved run configuration that needs no data, torch or mlflow.

    cfg: the plain dict of `resolved()`. Raises ConfigError (one line: key, value, what is allowed) for
    an unknown key (a misspelling, or one added with `+`), a value out of range or not among the choices,
    a window shorter than the model accepts (unless `skip_unsupported_window`), a dataset the dataset
    module rejects (a missing recordings folder included), and, with `store`, an unusable tracking store.
    """
    _check_keys(cfg, RunConfig, "")
    for group, schema in (("trainer", TrainerConfig), ("eval", EvalConfig), ("mlflow", MlflowConfig),
                          ("debug", DebugConfig)):
        _check_keys(cfg.get(group), schema, f"{group}.")
    for key in ("model", "loss", "dataset"):
        if not isinstance(cfg.get(key), dict) or not cfg[key].get("name"):
            _fail(key, cfg.get(key), f"needs a config group choice, e.g. {key}=NAME (conf/{key}/NAME.yaml)")
    t = cfg["trainer"]
    _choice("trainer.optimizer", t.get("optimizer"), ("adam", "sgd"))
    _choice("trainer.lr_schedule", t.get("lr_schedule"), ("none", "cosine", "plateau"))
    _positive(cfg, "trainer.lr", integer=False)
    _positive(cfg, "trainer.momentum", zero_ok=True, integer=False)
    _positive(cfg, "trainer.weight_decay", zero_ok=True, integer=False)
    _positive(cfg, "trainer.grad_clip", optional=True, integer=False)
    for key in ("batch_size", "epochs", "train_stride"):
        _positive(cfg, f"trainer.{key}")
    _positive(cfg, "trainer.patience", zero_ok=True)
    _positive(cfg, "trainer.lr_patience", optional=True, zero_ok=True)
    _positive(cfg, "trainer.plateau_epochs")
    gain = t.get("min_improvement", 0.0)
    if isinstance(gain, bool) or not isinstance(gain, (int, float)) or not 0.0 <= gain < 1.0:
        _fail("trainer.min_improvement", gain, "must be a fraction in [0, 1), e.g. 0.01 for 1 %")
    _positive(cfg, "trainer.num_workers", zero_ok=True)
    for key in ("windows_per_epoch", "val_windows", "threads"):
        _positive(cfg, f"trainer.{key}", optional=True)
    device = str(t.get("device"))
    if not re.fullmatch(r"auto|cpu|cuda(:\d+)?|mps", device):
        _fail("trainer.device", t.get("device"), "must be auto, cpu, cuda, cuda:N or mps")
    e = cfg["eval"]
    splits = e.get("splits") or []
    if not splits or any(s not in ("train", "val", "test") for s in splits):
        _fail("eval.splits", splits, "must be a non-empty list of train, val, test, e.g. eval.splits=[test]")
    for key in ("step", "batch_size", "sc_stride"):
        _positive(cfg, f"eval.{key}")
    _positive(cfg, "eval.margin", zero_ok=True)
    _positive(cfg, "eval.max_experiments", optional=True)
    _positive(cfg, "eval.figure_seconds", integer=False)
    if not (isinstance(e.get("sc_window"), int) and e["sc_window"] >= 2):
        _fail("eval.sc_window", e.get("sc_window"), "must be an integer >= 2 (samples)")
    _positive(cfg, "window")
    _positive(cfg, "seed", zero_ok=True)
    _choice("target", cfg.get("target"), (*TARGETS, "all"))
    _choice("mode", cfg.get("mode"), ("train", "evaluate"))
    if cfg["mode"] == "evaluate" and not cfg.get("init_from"):
        _fail("init_from", cfg.get("init_from"), "mode=evaluate needs init_from=<run id> of the run to score")
    if not str(cfg["mlflow"].get("experiment") or "").strip():
        _fail("mlflow.experiment", cfg["mlflow"].get("experiment"), "must be a non-empty name")
    short = window_shortfall(cfg["model"], cfg["window"])
    if short and not cfg.get("skip_unsupported_window"):
        _fail("window", cfg["window"], f"model {short} (its unpadded convolutions; a sweep over windows "
              f"leaves such jobs out with skip_unsupported_window=true); see {REFERENCE}, section 5")
    _check_dataset(cfg["dataset"])
    if store:
        check_store(cfg["mlflow"].get("tracking_uri"))


_DATASETS_CHECKED: set[str] = set()  # a sweep's jobs share a dataset: check each config once


def _check_dataset(dataset_cfg: dict) -> None:
    """The dataset module's own checks of the config (no data is read or made); for recordings, also
    that the folder exists and holds files."""
    key = json.dumps(dataset_cfg, sort_keys=True, default=str)
    if key in _DATASETS_CHECKED:
        return
    _check_dataset_once(dataset_cfg)
    _DATASETS_CHECKED.add(key)


def _check_dataset_once(dataset_cfg: dict) -> None:
    from motorsweep.data.generate import dataset_config
    from motorsweep.data.store import DatasetError

    try:
        typed = dataset_config(dataset_cfg)
        if getattr(typed, "kind", None) == "recordings":
            from motorsweep.data import recordings

            recordings.source_files(typed)
    except DatasetError as exc:  # DatasetConfigError included: already one line naming the key
        raise ConfigError(str(exc).splitlines()[0]) from None


def validate_groups(cfg: dict) -> None:
    """The model and loss groups against their dataclasses (unknown keys, types, values). Imports torch."""
    from motorsweep.losses import make_loss
    from motorsweep.models import min_window

    try:
        min_window(cfg["model"])
        make_loss(cfg["loss"])
    except ValueError as exc:
        raise ConfigError(str(exc).splitlines()[0]) from None


def register() -> None:
    ConfigStore.instance().store(name="motorsweep_schema", node=RunConfig)


# Keys that do not change a run's numbers: they stay out of its configuration hash, so moving a sweep to
# another machine, store or launcher still finds its finished runs.
_UNSHAPING = (
    "skip_unsupported_window",
    "mlflow",
    "force",
    "sweep",
    "paths",
    "finetune_source",
    "trainer.device",
    "trainer.num_workers",
    "trainer.threads",
    "trainer.progress",
    "trainer.cpu_amp",  # what it changes is the resolved precision, a field of the hash
    "eval.batch_size",
)


def typed(cfg: dict) -> RunConfig:
    """The typed view of a resolved run configuration (`resolved(...)`), made once where a job starts
    (`run_job`, the one function every job runs, whoever launched it): the schema's defaults filled in,
    every value of its field's type (else an OmegaConf error naming the key). model, loss and dataset stay
    the mappings Hydra composed (see RunConfig): a run's identity hashes them as composed."""
    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(RunConfig), cfg))


def plain(cfg: RunConfig) -> dict:
    """The plain dict of a typed configuration: what is hashed and logged. For a configuration Hydra
    composed it equals the `resolved(...)` dict it was typed from, so identities stay the same."""
    return dataclasses.asdict(cfg)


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


def _parent(node: Any, dotted: str) -> tuple[dict | None, str]:
    """The mapping that holds `dotted`'s last key inside `node` (None where the path breaks), and that key."""
    *parents, leaf = dotted.split(".")
    for p in parents:
        node = node.get(p, {}) if isinstance(node, dict) else {}
    return (node if isinstance(node, dict) else None), leaf


def _shaped(cfg: dict, drop: tuple[str, ...]) -> dict:
    """A JSON-clean deep copy of `cfg` without the dotted keys in `drop`."""
    shaped = json.loads(json.dumps(cfg, sort_keys=True, default=str))
    for dotted in drop:
        node, leaf = _parent(shaped, dotted)
        if node is not None:
            node.pop(leaf, None)
    return shaped


# Options added after runs were made: at these values (what every earlier run ran with) they are left out
# of a run's identity, so the runs made before the option keep theirs and are skipped as done.
_LATER_OPTIONS = {"loss.per_target": False}


def _without_later_defaults(shaped: dict) -> dict:
    for dotted, value in _LATER_OPTIONS.items():
        node, leaf = _parent(shaped, dotted)
        if node is not None and leaf in node and node[leaf] == value:
            del node[leaf]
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
    shaped = _without_later_defaults(_shaped(cfg, _UNSHAPING))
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
# The signal-complexity windows shape the top-quartile-SC SMAPE (a claim's metric) and the SC figures:
# kept where they differ from the schema's defaults, so runs of the defaults keep the settings they had.
SC_KEYS = ("sc_window", "sc_stride")


def run_settings(cfg: dict, precision: str, dataset_folder: str | None = None) -> dict[str, Any]:
    """The settings a table holds equal between the runs it compares, as a flat {dotted key: value}.

    "eval.margin", "eval.step", "eval.max_experiments": how the splits were scored, and "eval.sc_window",
    "eval.sc_stride" where they differ from their defaults (the top-quartile-SC SMAPE and the SC figures read
    them); "trainer.*" (less the keys that do not shape numbers): how the weights were trained; "precision":
    e.g. "cpu/fp32", "cuda/bf16". Every other shaping key that is not a table axis (model, window, target,
    seed, init_from, loss, mode, dataset) is kept too under its dotted name (e.g. "debug.nan_at_step"), and
    so are the model and loss options that differ from their name's defaults ("loss.floor",
    "model.diag_shared"; `group_variant`): a table keys its cells by the name, so a variant must not pass for
    the default. "dataset.folder": the dataset's folder name, `<name>-<hash12>` (its hash covers everything
    that shapes the bytes), when given: two `dataset=cpu` of other sizes or seeds share a name, not a folder.
    An evaluation run (mode=evaluate) trains nothing: no trainer keys. The report names the differing keys in
    its notes, so they stay readable rather than hashed.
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
    # a variant is not its name's default: `loss.floor=0`, `model.dropout=0.2`
    for group in ("model", "loss"):
        variant = group_variant(group, cfg.get(group) or {})
        if variant:
            walk(variant, group)
    for k in [k for k in flat if k.startswith("eval.") and k.split(".", 1)[1] not in SCORING_KEYS]:
        del flat[k]  # the figure span, the splits list, the SC windows at their defaults: no table's numbers
    sc_defaults = EvalConfig()
    for k in SC_KEYS:
        value = (cfg.get("eval") or {}).get(k)
        if value is not None and value != getattr(sc_defaults, k):
            flat[f"eval.{k}"] = value
    if cfg.get("mode") == "evaluate":  # scores given weights: the trainer preset shapes nothing
        flat = {k: v for k, v in flat.items() if not k.startswith("trainer.")}
    flat["precision"] = precision
    if dataset_folder:
        flat[record.DATASET_FOLDER_SETTING] = dataset_folder
    return flat


def group_defaults(group: str, name: str) -> dict[str, Any]:
    """What Hydra composes for `<group>=<name>` (model or loss), as a plain dict; {} for a name with no
    file in conf/<group>/."""
    if group == "model":
        from motorsweep.models.registry import MODELS, default_config

        return OmegaConf.to_container(default_config(name)) if name in MODELS else {}
    path = paths.CONF_DIR / group / f"{name}.yaml"
    return OmegaConf.to_container(OmegaConf.load(path)) if path.is_file() else {}


def group_variant(group: str, node: dict) -> dict[str, Any]:
    """The keys of a composed model or loss mapping whose values differ from its name's defaults
    (`group_defaults`): {} for the configuration a bare `model=<name>` / `loss=<name>` gives, so runs of
    the defaults keep the settings they had before any variant ran."""
    node = json.loads(json.dumps(node, default=str))
    defaults = json.loads(json.dumps(group_defaults(group, str(node.get("name"))), default=str))
    return {k: v for k, v in node.items() if k != "name" and (k not in defaults or defaults[k] != v)}


def settings_key(settings: dict[str, Any]) -> str:
    """A short digest of `run_settings(...)`: equal digests, comparable runs (a tag, for MLflow search)."""
    return _digest(settings)
