"""Recordings a user brings (``kind: recordings``, docs/reference.md §3): a folder of files -> a dataset.

One file is one experiment. Formats: ``.mat`` (MATLAB up to v7; variables as columns, or the fields of
one struct), ``.csv`` (a header row of column names, then numbers), ``.parquet`` (needs pyarrow:
``pip install motorsweep[parquet]``). The config (conf/dataset/recordings.yaml) maps each stored
channel to a source column with a unit conversion, ``stored = raw * scale + offset`` (speed in Hz:
scale 2 pi; torque in % of Tn: scale Tn/100), and optionally to its own time column.

Time bases. ``time_column`` is the files' main time column (null: samples at ``sample_rate_hz``);
``time_scale`` turns every time column into seconds (ms: 0.001). A channel with its own ``time`` column
lives on that time base; rows where that time is empty are padding (a shorter channel in a CSV) and are
ignored for that channel. Every channel is interpolated linearly onto one 250 Hz grid over the overlap
of all time bases (no anti-alias filter: from a faster source this picks instantaneous values, like a
sampling logger). ``speed_ref`` and ``load_ref`` are optional: without a column they are filled with
``refs_fill``: ``copy`` (speed_ref = omega_r, load_ref = torque, so a plot or an analysis that wants a
reference gets the measured signal) or ``zero``.

Checks, each an error naming the file and the column; a bad file stops the import (nothing is skipped):
no file matching the glob, unknown extension, empty file, missing column (the file's columns are
listed), NaN / infinite / non-numeric values (count and first row), a time column that does not
increase or has a gap (a step over ``max_gap`` median steps), a main time base whose rate is off the
declared one by more than ``rate_tolerance``, channels of unequal length on one time base, time bases
that do not overlap.

Splits by experiment, seeded: ``split.finetune`` of the files (the paper's 20 %) are stored as split
``train``, the rest as ``test``; the last ``split.val_tail`` (in time) of each fine-tune file is cut off
into its own experiment of split ``val``, so early stopping never looks at the test files.

The dataset is keyed by a hash of the config and of every source file's sha256: a changed file makes a
new dataset. The manifest's ``source`` holds the folder, the glob and per file its name, size and
sha256; each experiment's entry names its ``source_file`` and its start ``t0_s`` in that file.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from motorsweep import paths
from motorsweep.data.store import DatasetConfigError, DatasetError, file_sha256
from motorsweep.signals import CHANNELS, SAMPLE_RATE_HZ

# Bump whenever the import's numbers change for the same files and config (datasets hash it).
RECORDINGS_VERSION = "1.0.0"

REQUIRED = tuple(c for c in CHANNELS if c not in ("speed_ref", "load_ref"))
FORMATS = (".mat", ".csv", ".parquet")


# ---------------------------------------------------------------------------------------------------
# Config


# The dataclasses type the keys; the values are in conf/dataset/recordings.yaml (dataset_config fills
# what a mapping leaves out from it).


@dataclass
class ChannelSource:
    """Where one stored channel comes from: stored = raw * scale + offset (stored units: signals.UNITS)."""

    column: str | None  # source column; None only for speed_ref / load_ref (then refs_fill)
    scale: float
    offset: float
    time: str | None  # this channel's own time column (None: the main time base)


@dataclass
class FinetuneSplit:
    """The paper's split of real data, by experiment: finetune (stored as `train`) and test; `val` is
    the last `val_tail` of each fine-tune experiment (in time)."""

    finetune: float
    test: float
    val_tail: float


@dataclass
class RecordingsDatasetConfig:
    name: str
    kind: str  # recordings
    path: str  # folder of the files; relative: to the motorsweep root ($MOTORSWEEP_HOME)
    glob: str  # which files of the folder (every match must be a readable recording)
    sample_rate_hz: float  # declared rate of the main time base, Hz
    rate_tolerance: float  # relative difference of measured and declared rate that is an error
    max_gap: float  # a time step longer than this many median steps is a gap: an error
    time_column: str | None  # main time column (None: samples at sample_rate_hz from t = 0)
    time_scale: float  # every time column x this = seconds
    mat_struct: str | None  # .mat: read the fields of this struct variable instead of variables
    csv_delimiter: str
    refs_fill: str  # speed_ref / load_ref without a column: "copy" (omega_r, torque) or "zero"
    columns: dict[str, ChannelSource]  # every channel of signals.CHANNELS
    seed: int  # the split's shuffle
    split: FinetuneSplit


def validate_split(split: FinetuneSplit) -> None:
    fr = (split.finetune, split.test)
    if min(fr) < 0 or abs(sum(fr) - 1.0) > 1e-6 or split.finetune <= 0:
        raise DatasetConfigError(
            f"dataset.split finetune/test = {list(fr)}: fractions must be >= 0, sum to 1, finetune > 0"
        )
    if not 0 <= split.val_tail < 1:
        raise DatasetConfigError(f"dataset.split.val_tail={split.val_tail}: must be in [0, 1)")


def check_channels(mapping) -> None:
    """Channel names in `columns` of the mapping, before it is typed (an unknown one has no defaults)."""
    unknown = sorted(set(mapping.get("columns") or {}) - set(CHANNELS))
    if unknown:
        raise DatasetConfigError(f"dataset.columns has {unknown}; channels are {', '.join(CHANNELS)}")


def validate(cfg: RecordingsDatasetConfig) -> None:
    """Checks of the config alone (the files are checked when the dataset is made)."""
    if not cfg.name or any(c in cfg.name for c in "/\\ ") or cfg.name.startswith("."):
        raise DatasetConfigError(f"dataset.name={cfg.name!r}: use a plain name (letters, digits, - or _)")
    if not (math.isfinite(cfg.sample_rate_hz) and cfg.sample_rate_hz > 0):
        raise DatasetConfigError(f"dataset.sample_rate_hz={cfg.sample_rate_hz}: must be > 0")
    if not (math.isfinite(cfg.time_scale) and cfg.time_scale > 0):
        raise DatasetConfigError(f"dataset.time_scale={cfg.time_scale}: must be > 0 (ms: 0.001)")
    if not (math.isfinite(cfg.max_gap) and cfg.max_gap > 1):
        raise DatasetConfigError(f"dataset.max_gap={cfg.max_gap}: must be > 1 (median time steps)")
    if not 0 < cfg.rate_tolerance < 1:
        raise DatasetConfigError(f"dataset.rate_tolerance={cfg.rate_tolerance}: must be in (0, 1)")
    if cfg.refs_fill not in ("copy", "zero"):
        raise DatasetConfigError(f"dataset.refs_fill={cfg.refs_fill!r}: must be 'copy' or 'zero'")
    for ch in REQUIRED:
        src = cfg.columns.get(ch)
        if src is None or not src.column:
            raise DatasetConfigError(
                f"dataset.columns.{ch}.column: every one of {', '.join(REQUIRED)} needs a source column"
            )
    for ch, src in cfg.columns.items():
        if not (math.isfinite(src.scale) and math.isfinite(src.offset)) or src.scale == 0:
            raise DatasetConfigError(
                f"dataset.columns.{ch}: scale must be finite and non-zero, offset finite"
            )
    validate_split(cfg.split)


# ---------------------------------------------------------------------------------------------------
# Reading one file: {column name: 1-D float64 array}


def _parquet_module():
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise DatasetError("reading .parquet needs pyarrow: pip install motorsweep[parquet]") from None
    return pq


def _read_csv(file: Path, delimiter: str) -> dict[str, np.ndarray]:
    try:
        return _parse_csv(file, delimiter)
    except UnicodeDecodeError as e:
        raise DatasetError(
            f"{file}: not UTF-8 text (byte {e.start}: {e.reason}); save it as a UTF-8 CSV, or leave it out "
            f"with dataset.glob"
        ) from None


def _parse_csv(file: Path, delimiter: str) -> dict[str, np.ndarray]:
    with open(file, newline="", encoding="utf-8-sig") as f:
        header = next(csv.reader(f, delimiter=delimiter), None)
    if not header or not any(h.strip() for h in header):
        raise DatasetError(f"{file}: empty file (no header row)")
    names = [h.strip() for h in header]
    with open(file, encoding="utf-8-sig") as f:
        has_rows = any(line.strip() for k, line in enumerate(f) if k > 0)
    if not has_rows:
        raise DatasetError(f"{file}: empty file (a header, no data rows)")
    try:  # the fast reader, for clean numeric tables
        data = np.loadtxt(file, delimiter=delimiter, skiprows=1, dtype=np.float64, ndmin=2, encoding="utf-8")
    except UnicodeDecodeError:
        raise
    except ValueError:
        # empty cells or text: genfromtxt makes them NaN, which the checks report with their row; a row
        # with another number of cells is an error (never skipped)
        try:
            data = np.genfromtxt(
                file,
                delimiter=delimiter,
                skip_header=1,
                dtype=np.float64,
                ndmin=2,
                encoding="utf-8",
                invalid_raise=True,
            )
        except UnicodeDecodeError:
            raise
        except ValueError as e:
            msg = " ".join(str(e).split())
            raise DatasetError(f"{file}: rows do not match the header ({msg[:200]})") from None
    if data.size == 0:
        raise DatasetError(f"{file}: empty file (a header, no data rows)")
    if data.shape[1] != len(names):
        raise DatasetError(f"{file}: the header names {len(names)} columns, the rows have {data.shape[1]}")
    return {n: data[:, k] for k, n in enumerate(names)}


def _read_mat(file: Path, struct: str | None) -> dict[str, np.ndarray]:
    import scipy.io

    try:
        m = scipy.io.loadmat(file, simplify_cells=True)
    except NotImplementedError:
        raise DatasetError(f"{file}: MATLAB v7.3 (HDF5) files are not read; save with -v7") from None
    except (ValueError, OSError, TypeError) as e:
        raise DatasetError(f"{file}: not a readable .mat file ({e})") from None
    top = {k: v for k, v in m.items() if not k.startswith("__")}
    if struct is not None:
        if not isinstance(top.get(struct), dict):
            raise DatasetError(
                f"{file}: no struct variable {struct!r} (dataset.mat_struct); its variables "
                f"are {', '.join(top) or 'none'}"
            )
        top = top[struct]
    out = {}
    for k, v in top.items():
        if isinstance(v, dict):
            continue  # a struct among variables: name it with dataset.mat_struct to read its fields
        a = np.asarray(v)
        if a.dtype.kind in "biuf" and a.size > 0 and (a.ndim < 2 or min(a.shape) == 1):
            out[k] = a.astype(np.float64).ravel()  # a row or column vector; matrices are not columns
    if not out:
        raise DatasetError(
            f"{file}: empty file (no numeric variables"
            + ("; set dataset.mat_struct to read a struct's fields)" if struct is None else ")")
        )
    return out


def _read_parquet(file: Path) -> dict[str, np.ndarray]:
    pq = _parquet_module()
    try:
        table = pq.read_table(file)
    except Exception as e:  # pyarrow raises its own ArrowInvalid etc.
        raise DatasetError(f"{file}: not a readable .parquet file ({e})") from None
    if table.num_rows == 0:
        raise DatasetError(f"{file}: empty file (no rows)")
    out = {}
    for name in table.column_names:
        col = table.column(name)
        try:  # nulls become NaN, which the checks report
            out[name] = col.to_numpy(zero_copy_only=False).astype(np.float64)
        except (TypeError, ValueError):
            out[name] = np.full(table.num_rows, np.nan)  # a text column: reported if it is used
    return out


def read_columns(file: Path, cfg: RecordingsDatasetConfig) -> dict[str, np.ndarray]:
    """All numeric columns of one file as float64 1-D arrays (they may differ in length for .mat)."""
    file = Path(file)
    ext = file.suffix.lower()
    if ext not in FORMATS:
        raise DatasetError(
            f"{file}: unknown extension {file.suffix!r}; motorsweep reads {', '.join(FORMATS)} "
            f"(narrow dataset.glob={cfg.glob!r} to leave other files out)"
        )
    if file.stat().st_size == 0:
        raise DatasetError(f"{file}: empty file (0 bytes)")
    if ext == ".csv":
        return _read_csv(file, cfg.csv_delimiter)
    if ext == ".mat":
        return _read_mat(file, cfg.mat_struct)
    return _read_parquet(file)


# ---------------------------------------------------------------------------------------------------
# Checks and resampling


def _column(cols: dict[str, np.ndarray], file: Path, name: str, what: str, key: str) -> np.ndarray:
    if name not in cols:
        raise DatasetError(
            f"{file}: no column {name!r} for {what} ({key}); "
            f"the file's columns are: {', '.join(map(repr, cols))}"
        )
    return cols[name]


def _row(file: Path, k: int) -> str:
    """Data row k (0-based, the header not counted) as a message names it: with its line in a CSV."""
    return f"data row {k}" + (f" (line {k + 2} of the file)" if file.suffix.lower() == ".csv" else "")


def _check_finite(x: np.ndarray, file: Path, name: str, channel: str) -> None:
    bad = ~np.isfinite(x)
    if bad.any():
        raise DatasetError(
            f"{file}: column {name!r} ({channel}) has {int(bad.sum())} NaN, infinite or "
            f"non-numeric values, the first at {_row(file, int(np.argmax(bad)))}"
        )


def _time_base(cols, file: Path, name: str, scale: float, what: str, key: str, max_gap: float) -> np.ndarray:
    t = _column(cols, file, name, what, key)
    _check_finite(t, file, name, what)
    if len(t) < 2:
        raise DatasetError(f"{file}: time column {name!r} has {len(t)} sample(s); at least 2 are needed")
    d = np.diff(t)
    if (d <= 0).any():
        k = int(np.argmax(d <= 0)) + 1
        label = f" ({what})" if what != "time" else ""
        raise DatasetError(
            f"{file}: time column {name!r}{label} does not increase at {_row(file, k)} "
            f"({float(t[k]):.9g} after {float(t[k - 1]):.9g})"
        )
    step = float(np.median(d))
    if d.max() > max_gap * step:  # interpolating across a hole in the log would invent data
        k = int(np.argmax(d)) + 1
        raise DatasetError(
            f"{file}: time column {name!r} has a gap of {d[k - 1]:.6g} before {_row(file, k)} (the median "
            f"step is {step:.6g}; dataset.max_gap={max_gap:g} steps)"
        )
    return t * scale


def channel_series(file: Path, cols: dict[str, np.ndarray], cfg: RecordingsDatasetConfig):
    """{channel: (t seconds, values in stored units)} for every mapped channel, checked."""
    n_main = None
    if cfg.time_column is not None:
        t_main = _time_base(
            cols, file, cfg.time_column, cfg.time_scale, "time", "dataset.time_column", cfg.max_gap
        )
        rate = 1.0 / float(np.median(np.diff(t_main)))
        if abs(rate - cfg.sample_rate_hz) > cfg.rate_tolerance * cfg.sample_rate_hz:
            raise DatasetError(
                f"{file}: time column {cfg.time_column!r} gives a sample rate of {rate:.6g} Hz, the config "
                f"declares {cfg.sample_rate_hz:g} Hz (dataset.sample_rate_hz; check dataset.time_scale="
                f"{cfg.time_scale:g}, tolerance {cfg.rate_tolerance:.0%})"
            )
    else:
        t_main = None
    series = {}
    for ch, src in cfg.columns.items():
        if not src.column:
            continue
        x = _column(cols, file, src.column, f"channel {ch}", f"dataset.columns.{ch}.column")
        if src.time:
            t_raw = _column(cols, file, src.time, f"{ch}'s time", f"dataset.columns.{ch}.time")
            pad = np.isnan(t_raw)  # a shorter channel in a table: empty time cells are padding
            keep = ~pad
            if pad.any() and not pad[int(np.argmax(pad)) :].all():
                raise DatasetError(
                    f"{file}: time column {src.time!r} ({ch}'s time) has empty cells "
                    f"before its last value ({_row(file, int(np.argmax(pad)))})"
                )
            t = _time_base(
                {src.time: t_raw[keep]}, file, src.time, cfg.time_scale, f"{ch}'s time", "", cfg.max_gap
            )
            x = x[keep] if len(x) == len(t_raw) else x
        else:  # the main time base; without a time column all its channels must be equally long
            if n_main is None:
                n_main = len(x) if t_main is None else len(t_main)
            t = t_main if t_main is not None else np.arange(n_main) / cfg.sample_rate_hz
        if len(x) != len(t):
            raise DatasetError(
                f"{file}: column {src.column!r} ({ch}) has {len(x)} values for {len(t)} "
                f"times of its time base"
            )
        _check_finite(x, file, src.column, ch)
        series[ch] = (t, x * src.scale + src.offset)
    return series


def resample(series: dict, file: Path, rate_hz: float = SAMPLE_RATE_HZ) -> np.ndarray:
    """Interpolate every channel linearly onto a `rate_hz` grid over the overlap of the time bases.

    Returns float64 (T, len(CHANNELS)); channels not in `series` are NaN (filled by the caller).
    """
    t0 = max(t[0] for t, _ in series.values())
    t1 = min(t[-1] for t, _ in series.values())
    n = int(math.floor((t1 - t0) * rate_hz + 1e-9)) + 1 if t1 >= t0 else 0
    if n < 2:
        spans = ", ".join(f"{ch} {t[0]:.6g}..{t[-1]:.6g} s" for ch, (t, _) in series.items())
        raise DatasetError(
            f"{file}: the channels' time bases overlap for less than two samples at {rate_hz:g} Hz ({spans})"
        )
    grid = t0 + np.arange(n) / rate_hz
    out = np.full((n, len(CHANNELS)), np.nan)
    for ch, (t, x) in series.items():
        out[:, CHANNELS.index(ch)] = np.interp(grid, t, x)
    return out, float(t0)


def load_recording(file: Path, cfg: RecordingsDatasetConfig) -> tuple[np.ndarray, float]:
    """One file as a stored experiment: float32 (T, len(CHANNELS)) at 250 Hz, and its start time (s)."""
    series = channel_series(file, read_columns(file, cfg), cfg)
    arr, t0 = resample(series, file)
    for ch, fill in (("speed_ref", "omega_r"), ("load_ref", "torque")):
        k = CHANNELS.index(ch)
        if ch not in series:
            arr[:, k] = arr[:, CHANNELS.index(fill)] if cfg.refs_fill == "copy" else 0.0
    return arr.astype(np.float32), t0


# ---------------------------------------------------------------------------------------------------
# Splits (shared with the sensor surrogate)


def finetune_labels(n: int, split: FinetuneSplit, seed: int) -> list[str]:
    """ "train" (fine-tune) or "test" per experiment: round(finetune x n), at least 1, by a seeded shuffle."""
    n_ft = min(n, max(1, int(round(split.finetune * n))))
    order = np.random.default_rng([int(seed), 0xF7]).permutation(n)
    labels = ["test"] * n
    for i in order[:n_ft]:
        labels[int(i)] = "train"
    return labels


def split_pieces(arr: np.ndarray, label: str, val_tail: float) -> list[tuple[str, int, np.ndarray]]:
    """(split, first row, rows) pieces of one experiment: a fine-tune one loses its last val_tail to val."""
    if label != "train" or val_tail <= 0:
        return [(label, 0, arr)]
    cut = len(arr) - int(round(val_tail * len(arr)))
    if cut < 1 or cut >= len(arr):
        return [(label, 0, arr)]
    return [("train", 0, arr[:cut]), ("val", cut, arr[cut:])]


# ---------------------------------------------------------------------------------------------------
# The kind's hooks (generate.KINDS)


def folder(cfg: RecordingsDatasetConfig) -> Path:
    p = Path(cfg.path).expanduser()
    return p if p.is_absolute() else paths.home() / p


def source_files(cfg: RecordingsDatasetConfig) -> list[Path]:
    d = folder(cfg)
    if not d.is_dir():
        raise DatasetError(
            f"no recordings folder {d} (dataset.path={cfg.path!r}); put the files there or "
            f"point dataset.path at them"
        )
    files = sorted(p for p in d.glob(cfg.glob) if p.is_file() and not p.name.startswith("."))
    if not files:
        raise DatasetError(f"no file in {d} matches dataset.glob={cfg.glob!r}")
    return files


_SHA_CACHE: dict[tuple, str] = {}


def _sha(p: Path) -> str:
    st = p.stat()
    key = (str(p.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _SHA_CACHE:
        _SHA_CACHE[key] = file_sha256(p)
    return _SHA_CACHE[key]


def describe(cfg: RecordingsDatasetConfig) -> dict[str, Any]:
    files = source_files(cfg)
    conf = dataclasses.asdict(cfg)
    conf.pop("name")
    return {
        "kind": "recordings",
        "sample_rate_hz": SAMPLE_RATE_HZ,
        "recordings_version": RECORDINGS_VERSION,
        "folder": str(folder(cfg)),
        "glob": cfg.glob,
        "files": [{"name": p.name, "bytes": p.stat().st_size, "sha256": _sha(p)} for p in files],
        "config": conf,
    }


def size(cfg: RecordingsDatasetConfig) -> tuple[int, float]:
    return len(source_files(cfg)), 0.0


def produce(cfg: RecordingsDatasetConfig, on_experiments: Callable[[int], None]) -> Iterator[tuple]:
    """Yield (index, None, array, split, meta) per stored experiment, file by file in name order."""
    files = source_files(cfg)
    labels = finetune_labels(len(files), cfg.split, cfg.seed)
    i = 0
    for k, (file, label) in enumerate(zip(files, labels, strict=True)):
        arr, t0 = load_recording(file, cfg)
        for split, row, piece in split_pieces(arr, label, cfg.split.val_tail):
            yield i, None, piece, split, {"source_file": file.name, "t0_s": t0 + row / SAMPLE_RATE_HZ}
            i += 1
        on_experiments(k + 1)
