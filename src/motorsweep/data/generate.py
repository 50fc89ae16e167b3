"""Making datasets: typed dataset configs, the hash that names a dataset, streaming generation.

A dataset config (``conf/dataset/NAME.yaml``) says what to make; :func:`ensure_dataset` returns the
dataset for it, generating it under ``<root>/data/<name>-<hash12>/`` the first time. The hash covers
everything that shapes the bytes (see :func:`dataset_hash`), so asking again is instant and any change
makes a new folder. Sources are dispatched on ``kind`` in one table, ``KINDS``: ``sim`` (this module),
``recordings`` (files a user brings, recordings.py) and ``sensor`` (the sensor-domain surrogate,
sensor.py).
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import functools
import hashlib
import json
import shutil
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ConfigKeyError, OmegaConfBaseException

from motorsweep import paths
from motorsweep.config import unknown_option_message
from motorsweep.data import recordings, sensor
from motorsweep.data.seeds import experiment_seed
from motorsweep.data.store import (
    FORMAT,
    FORMAT_VERSION,
    SPLITS,
    DatasetConfigError,
    DatasetError,
    DatasetWriter,
    StoredDataset,
    channel_entries,
    open_dataset,
    remove_leftovers,
)
from motorsweep.progress import Progress
from motorsweep.signals import CHANNELS, DESCRIPTIONS, SAMPLE_RATE_HZ, UNITS

# ---------------------------------------------------------------------------------------------------
# Typed configs


# The dataclasses type the keys; the values are in conf/dataset/*.yaml (the kind's own file fills what a
# mapping leaves out: `dataset_config`), as the models' are in conf/model/.


@dataclass
class SplitFractions:
    """Fractions of the experiments in each split (by experiment, never by time)."""

    train: float
    val: float
    test: float


@dataclass
class SimDatasetConfig:
    """A simulated dataset: `n_experiments` runs of `duration_s` seconds each (docs/reference.md §2)."""

    name: str
    kind: str  # sim
    n_experiments: int
    duration_s: float  # per experiment, seconds
    seed: int  # experiment seeds and the split derive from it
    split: SplitFractions
    chunk_experiments: int  # experiments simulated per call (memory ~ chunk x T x C x 4 bytes)
    sim: dict[str, Any]  # overrides of motorsweep.sim's SimConfig (its dataclass defaults)


def dataset_config(cfg: Mapping | DictConfig | SimDatasetConfig) -> SimDatasetConfig:
    """A typed, checked dataset config from a mapping (a Hydra node, a dict or a config object); the keys
    it leaves out come from its kind's file (`Kind.defaults`: conf/dataset/sim.yaml for kind sim).

    Raises DatasetConfigError (one line, naming the key) on an unknown key, a wrong type or an
    impossible value.
    """
    if dataclasses.is_dataclass(cfg):
        cfg = dataclasses.asdict(cfg)
    kind = cfg.get("kind", "sim") if isinstance(cfg, Mapping | DictConfig) else None
    if kind not in KINDS:
        raise DatasetConfigError(f"dataset.kind={kind!r} is not available; kinds are {', '.join(KINDS)}")
    schema = KINDS[kind].schema
    if KINDS[kind].check_mapping is not None:
        KINDS[kind].check_mapping(cfg)
    try:
        merged = OmegaConf.merge(OmegaConf.structured(schema), _defaults(KINDS[kind].defaults), cfg)
        out = OmegaConf.to_object(merged)
    except OmegaConfBaseException as e:
        key = f"dataset.{e.full_key}" if getattr(e, "full_key", None) else "dataset"
        msg = str(e).splitlines()[0]
        if isinstance(e, ConfigKeyError) and "." not in str(getattr(e, "full_key", "") or ""):
            msg += f"; the keys are {', '.join(_fields(schema))}"
        raise DatasetConfigError(f"{key}: {msg}") from None
    KINDS[kind].validate(out)
    return out


def _fields(schema) -> list[str]:
    return [f.name for f in dataclasses.fields(schema)]


@functools.cache
def _defaults_file(name: str) -> str:
    return (Path(paths.CONF_DIR) / "dataset" / f"{name}.yaml").read_text()


def _defaults(name: str) -> DictConfig:
    """conf/dataset/NAME.yaml (read once): the values a kind's config takes where a mapping is silent."""
    return OmegaConf.create(_defaults_file(name))


def available_datasets(conf_dir: Path | None = None) -> list[str]:
    """Names of the dataset configs in conf/dataset/."""
    d = Path(conf_dir or paths.CONF_DIR) / "dataset"
    return sorted(p.stem for p in d.glob("*.yaml"))


def load_dataset_config(name: str, overrides: Mapping | None = None, conf_dir: Path | None = None):
    """The config conf/dataset/NAME.yaml with `overrides` (a nested mapping) merged on top."""
    file = Path(conf_dir or paths.CONF_DIR) / "dataset" / f"{name}.yaml"
    if not file.is_file():
        raise DatasetConfigError(
            f"{unknown_option_message('dataset', name, available_datasets(conf_dir))} "
            f"(or add {file})"
        )
    cfg = OmegaConf.load(file)
    if overrides:
        cfg = OmegaConf.merge(cfg, OmegaConf.create(dict(overrides)))
    return dataset_config(cfg)


# ---------------------------------------------------------------------------------------------------
# Splits, hash (experiment seeds: seeds.py)


def assign_splits(n: int, fractions: SplitFractions, seed: int) -> list[str]:
    """Split label of each of `n` experiments: a seeded shuffle cut by the fractions.

    val and test counts are rounded (at least one each when their fraction is non-zero), train gets
    the rest; with very few experiments train keeps at least one, taken from test, then val.
    """
    frac = {s: float(getattr(fractions, s)) for s in SPLITS}
    counts = {s: max(int(round(frac[s] * n)), 1 if frac[s] > 0 else 0) for s in ("val", "test")}
    counts["train"] = n - counts["val"] - counts["test"]
    # too few left for train: take from test first, then val (validation picks the models)
    while counts["train"] < (1 if frac["train"] > 0 else 0):
        take = max(("test", "val"), key=counts.get)
        if counts[take] == 0:
            raise DatasetConfigError(f"dataset.split {frac} leaves no training experiment out of {n}")
        counts[take] -= 1
        counts["train"] += 1
    order = np.random.default_rng([int(seed), 0x5B1]).permutation(n)
    labels = [""] * n
    cut = 0
    for s in SPLITS:
        for i in order[cut : cut + counts[s]]:
            labels[int(i)] = s
        cut += counts[s]
    return labels


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def dataset_hash(cfg: SimDatasetConfig) -> str:
    """sha256 (hex) of everything that shapes a dataset's bytes.

    In: the kind's description (for sim: n_experiments, duration_s, seed, split fractions, the
    *resolved* simulator config, SIM_VERSION, sample rate), the file-format version and channels.
    Out: `name` (it is in the folder name anyway) and `chunk_experiments` (batching does not change
    the numbers; a test checks it).
    """
    payload = {
        "format_version": FORMAT_VERSION,
        "channels": list(CHANNELS),
        "source": KINDS[cfg.kind].describe(cfg),
    }
    return hashlib.sha256(_canonical(payload).encode()).hexdigest()


def dataset_path(cfg: SimDatasetConfig, root: Path | None = None) -> Path:
    """Where the dataset of `cfg` lives: <root>/data/<name>-<hash12>."""
    root = Path(root) if root is not None else paths.home()
    return root / "data" / f"{cfg.name}-{dataset_hash(cfg)[:12]}"


# ---------------------------------------------------------------------------------------------------
# The sim kind


def _sim():
    from motorsweep import sim  # numba import is slow-ish: only when a sim dataset is touched

    return sim


def _resolved_sim_config(cfg: SimDatasetConfig):
    sim = _sim()
    try:
        return sim.sim_config(cfg.sim or None)
    except DatasetError:
        raise
    except Exception as e:  # the simulator's own validation: a misspelt key, a negative inertia, ...
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise DatasetConfigError(f"dataset.sim: {msg}") from None


def _validate_sim(cfg: SimDatasetConfig) -> None:
    if not cfg.name or any(c in cfg.name for c in "/\\ ") or cfg.name.startswith("."):
        raise DatasetConfigError(f"dataset.name={cfg.name!r}: use a plain name (letters, digits, - or _)")
    if cfg.n_experiments < 1:
        raise DatasetConfigError(f"dataset.n_experiments={cfg.n_experiments}: must be at least 1")
    if not cfg.duration_s > 0:
        raise DatasetConfigError(
            f"dataset.duration_s={cfg.duration_s}: must be a positive number of seconds per experiment"
        )
    if cfg.duration_s * SAMPLE_RATE_HZ < 1:  # (the simulator logs at 250 Hz unless sim.logging says else)
        raise DatasetConfigError(f"dataset.duration_s={cfg.duration_s}: shorter than one sample at 250 Hz")
    if cfg.chunk_experiments < 1:
        raise DatasetConfigError(f"dataset.chunk_experiments={cfg.chunk_experiments}: must be at least 1")
    fr = [cfg.split.train, cfg.split.val, cfg.split.test]
    if min(fr) < 0 or abs(sum(fr) - 1.0) > 1e-6:
        raise DatasetConfigError(
            f"dataset.split train/val/test = {fr}: fractions must be >= 0 and sum to 1 "
            f"(the paper's 70/30: dataset.split.train=0.7 dataset.split.val=0.3 dataset.split.test=0)"
        )
    assign_splits(cfg.n_experiments, cfg.split, cfg.seed)  # raises if train would be empty
    _resolved_sim_config(cfg)


def _describe_sim(cfg: SimDatasetConfig) -> dict[str, Any]:
    sim = _sim()
    sim_cfg = _resolved_sim_config(cfg)
    return {
        "kind": "sim",
        "sample_rate_hz": float(sim_cfg.logging.rate_hz),
        "n_experiments": cfg.n_experiments,
        "duration_s": float(cfg.duration_s),
        "seed": cfg.seed,
        "split": dataclasses.asdict(cfg.split),
        "sim_version": sim.SIM_VERSION,
        "sim_config": dataclasses.asdict(sim_cfg),
    }


def _produce_sim(cfg: SimDatasetConfig, on_experiments: Callable[[int], None]) -> Iterator[tuple]:
    """Yield (index, seed, array (T, C)) experiment by experiment, simulating a chunk at a time."""
    sim = _sim()
    sim_cfg = _resolved_sim_config(cfg)
    seeds = [experiment_seed(cfg.seed, i) for i in range(cfg.n_experiments)]
    for start in range(0, cfg.n_experiments, cfg.chunk_experiments):
        chunk = seeds[start : start + cfg.chunk_experiments]
        out = sim.simulate(
            sim_cfg, chunk, float(cfg.duration_s), progress=lambda d, _t, s0=start: on_experiments(s0 + d)
        )
        for j, s in enumerate(chunk):
            yield start + j, s, out[j]
        on_experiments(start + len(chunk))
        del out


@dataclass(frozen=True)
class Kind:
    """How one kind of dataset is checked, hashed and produced.

    produce yields (index, seed, array (T, C)) and generate() labels it with assign_splits(); or
    (index, seed, array, split, meta) when the kind labels its own experiments (meta: extra manifest
    keys of that experiment, e.g. its source file). size gives (experiments, seconds each) for the
    progress line when the config has no n_experiments / duration_s. defaults: the conf/dataset/ file
    whose values fill the keys a mapping of this kind leaves out (the schema has no defaults);
    check_mapping: checks of the mapping that typing would answer less clearly (a key with no defaults).
    """

    schema: type
    defaults: str
    validate: Callable[[Any], None]
    describe: Callable[[Any], dict]  # everything that shapes the bytes (hashed, stored in the manifest)
    produce: Callable[[Any, Callable[[int], None]], Iterator[tuple]]
    size: Callable[[Any], tuple[int, float]] | None = None
    check_mapping: Callable[[Any], None] | None = None


KINDS: dict[str, Kind] = {
    "sim": Kind(SimDatasetConfig, "sim", _validate_sim, _describe_sim, _produce_sim),
    # docs/reference.md §3
    "recordings": Kind(recordings.RecordingsDatasetConfig, "recordings", recordings.validate,
                       recordings.describe, recordings.produce, recordings.size, recordings.check_channels),
    "sensor": Kind(sensor.SensorDatasetConfig, "sensor", sensor.validate, sensor.describe, sensor.produce,
                   sensor.size),
}


# ---------------------------------------------------------------------------------------------------
# Generation


class _GenerationProgress:
    """Progress line: experiments done/total, motor-seconds, motor-seconds per wall-second, ETA."""

    def __init__(self, cfg: SimDatasetConfig, enabled: bool):
        size = KINDS[cfg.kind].size
        n, duration_s = size(cfg) if size is not None else (cfg.n_experiments, cfg.duration_s)
        self.duration_s = float(duration_s)
        self.total = n
        self.p = Progress(self.total, f"generating {cfg.name}", unit=" experiments", enabled=enabled)
        self.done = 0

    def __call__(self, done: int) -> None:
        done = min(done, self.total)
        if done <= self.done:
            return
        elapsed = max(time.perf_counter() - self.p.t0, 1e-9)
        motor_s = done * self.duration_s
        self.p.update(done - self.done, extra=f"{motor_s:,.0f} motor-s, {motor_s / elapsed:,.0f} motor-s/s")
        self.done = done

    def close(self) -> None:
        self.p.close()


def _header(cfg: SimDatasetConfig, digest: str, description: dict) -> dict[str, Any]:
    from motorsweep import __version__

    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "name": cfg.name,
        "hash": digest,
        "kind": cfg.kind,
        "dataset": dataclasses.asdict(cfg),
        "seed": cfg.seed,
        "source": {
            k: v
            for k, v in description.items()
            if k not in ("kind", "n_experiments", "duration_s", "seed", "split", "sample_rate_hz")
        },
        "sample_rate_hz": description["sample_rate_hz"],
        "channels": channel_entries(CHANNELS, UNITS, DESCRIPTIONS),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "generator": {"motorsweep_version": __version__},
    }


def generate(cfg: SimDatasetConfig, final_path: Path, progress: bool = True) -> StoredDataset:
    """Generate the dataset of `cfg` into `final_path` (through a temporary folder). Memory stays at
    one chunk of experiments: each is written (and checksummed) as soon as it is simulated."""
    kind = KINDS[cfg.kind]
    description = kind.describe(cfg)
    header = _header(cfg, dataset_hash(cfg), description)
    labels = None
    reporter = _GenerationProgress(cfg, enabled=progress)
    t0 = time.perf_counter()
    try:
        with DatasetWriter(final_path, header) as w:
            for item in kind.produce(cfg, reporter):
                i, seed, arr = item[:3]
                if len(item) > 3:  # the kind labels its own experiments
                    split, meta = item[3], item[4]
                else:
                    labels = labels or assign_splits(cfg.n_experiments, cfg.split, cfg.seed)
                    split, meta = labels[i], {}
                del item
                if not np.isfinite(arr).all():
                    raise DatasetError(
                        f"the simulator produced non-finite values in experiment {i} (seed {seed}) of "
                        f"dataset {cfg.name}; check dataset.sim overrides, else report it as a simulator bug"
                    )
                w.add(f"exp{i:04d}", arr, seed=seed, split=split, **meta)
                del arr  # else the last view keeps its chunk alive while the next one is simulated
            header["generator"]["wall_s"] = round(time.perf_counter() - t0, 3)
    finally:
        reporter.close()
    return open_dataset(final_path)


@contextlib.contextmanager
def _generation_lock(final_path: Path):
    """Exclusive lock per dataset, so parallel sweep jobs generate it once and the others wait.

    flock is released by the kernel when its holder dies, so a crash never leaves it stuck.
    """
    final_path.parent.mkdir(parents=True, exist_ok=True)
    lock = final_path.with_name(f".{final_path.name}.lock")
    try:
        import fcntl
    except ImportError:  # not POSIX: no cross-process lock
        yield
        return
    with open(lock, "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def ensure_dataset(
    dataset_cfg: Mapping | DictConfig | SimDatasetConfig | str,
    root: str | Path | None = None,
    progress: bool = True,
    *,
    verify: bool | None = None,
    force: bool = False,
) -> StoredDataset:
    """The dataset for `dataset_cfg`, generated under `<root>/data/` if it does not exist yet.

    dataset_cfg: a mapping (e.g. the Hydra `dataset` node), a SimDatasetConfig, or the name of a
    conf/dataset/ config. root: the output root (default motorsweep.paths.home()).
    verify: as open_dataset's (None: the sha256s of files changed since their last verification;
    True: of every file; False: sizes only). force: delete an existing (e.g. damaged) copy and
    generate it again. A damaged existing copy without force raises DatasetError naming it and
    saying what to do.
    """
    cfg = load_dataset_config(dataset_cfg) if isinstance(dataset_cfg, str) else dataset_config(dataset_cfg)
    final = dataset_path(cfg, root)
    if final.is_dir() and not force:
        return open_dataset(final, verify=verify)
    with _generation_lock(final):
        if final.is_dir() and force:
            shutil.rmtree(final)
        if final.is_dir():  # another process made it while we waited for the lock
            return open_dataset(final, verify=verify)
        for p in remove_leftovers(final):
            print(f"removed {p} (left by an interrupted generation)", file=sys.stderr)
        return generate(cfg, final, progress=progress)
