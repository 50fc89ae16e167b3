"""Per-channel scaling to (-1, 1) with the training split's min/max (docs/reference.md §4).

x_norm = (x - centre) / half_range, centre = (max + min) / 2, half_range = (max - min) / 2, so the
training minimum maps to -1 and the maximum to +1; other splits may fall slightly outside.
A constant channel (max == min) gets half_range 1: it maps to 0 and back exactly, with no division
by zero. The normaliser is saved (JSON) with every trained model and reused for fine-tuning and
evaluation.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from motorsweep.data.store import DatasetError, StoredDataset


class Normaliser:
    """min/max per named channel; transform/inverse act on the last axis of an array."""

    def __init__(self, channels: Sequence[str], minimum: Sequence[float], maximum: Sequence[float]):
        self.channels = tuple(channels)
        self.minimum = np.asarray(minimum, dtype=np.float64)
        self.maximum = np.asarray(maximum, dtype=np.float64)
        if not (len(self.channels) == len(self.minimum) == len(self.maximum)):
            raise ValueError("Normaliser: channels, minimum and maximum must have the same length")
        if not (np.isfinite(self.minimum).all() and np.isfinite(self.maximum).all()):
            raise ValueError("Normaliser: min/max must be finite (is there a NaN in the training data?)")
        if (self.maximum < self.minimum).any():
            raise ValueError("Normaliser: a maximum is below its minimum")
        self.centre = (self.maximum + self.minimum) / 2
        half = (self.maximum - self.minimum) / 2
        self.half_range = np.where(half > 0, half, 1.0)  # constant channel: no division by zero

    def __repr__(self) -> str:
        ranges = zip(self.channels, self.minimum, self.maximum, strict=True)
        body = ", ".join(f"{c}: [{lo:.4g}, {hi:.4g}]" for c, lo, hi in ranges)
        return f"Normaliser({body})"

    @classmethod
    def fit(cls, arrays: Sequence[np.ndarray], channels: Sequence[str]) -> Normaliser:
        """Min/max over every row of `arrays` (each (T, len(channels)), e.g. the training memmaps)."""
        if not arrays:
            raise DatasetError("Normaliser.fit: no arrays (is the training split empty?)")
        lo = np.full(len(channels), np.inf)
        hi = np.full(len(channels), -np.inf)
        for a in arrays:
            if a.ndim != 2 or a.shape[1] != len(channels):
                raise ValueError(f"Normaliser.fit: array of shape {a.shape}, expected (T, {len(channels)})")
            lo = np.minimum(lo, a.min(axis=0))
            hi = np.maximum(hi, a.max(axis=0))
        return cls(channels, lo, hi)

    @classmethod
    def from_dataset(cls, ds: StoredDataset, split: str = "train") -> Normaliser:
        """The same as fit(ds.arrays(split), ds.channels), from the stats in the manifest (no reading)."""
        entries = [ds.experiment(i) for i in ds.experiment_ids(split)]
        if not entries:
            raise DatasetError(f"{ds.path}: split {split!r} has no experiments to fit a normaliser on")
        lo = np.min([e["min"] for e in entries], axis=0)
        hi = np.max([e["max"] for e in entries], axis=0)
        return cls(ds.channels, lo, hi)

    def _index(self, names: Sequence[str] | None, width: int) -> list[int]:
        names = self.channels if names is None else ([names] if isinstance(names, str) else list(names))
        missing = [n for n in names if n not in self.channels]
        if missing:
            raise ValueError(f"Normaliser has no channel {missing[0]!r}; it has {', '.join(self.channels)}")
        if len(names) != width:
            raise ValueError(f"array has {width} channels in its last axis but {len(names)} names were given")
        return [self.channels.index(n) for n in names]

    def transform(self, x: np.ndarray, names: Sequence[str] | None = None) -> np.ndarray:
        """Physical units -> (-1, 1). x: (..., len(names)); names default to all channels. float32."""
        x = np.asarray(x)
        k = self._index(names, x.shape[-1])
        return ((x - self.centre[k]) / self.half_range[k]).astype(np.float32)

    def inverse(self, x: np.ndarray, names: Sequence[str] | None = None) -> np.ndarray:
        """(-1, 1) -> physical units; the inverse of transform. float32 in, float64 out for float64."""
        x = np.asarray(x)
        k = self._index(names, x.shape[-1])
        out = x * self.half_range[k] + self.centre[k]
        return out.astype(np.float32) if x.dtype == np.float32 else out

    def to_dict(self) -> dict:
        return {
            "kind": "minmax(-1,1)",
            "channels": list(self.channels),
            "min": [float(v) for v in self.minimum],
            "max": [float(v) for v in self.maximum],
        }

    @classmethod
    def from_dict(cls, d: dict) -> Normaliser:
        return cls(d["channels"], d["min"], d["max"])

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=1), encoding="utf-8")
        return path

    @classmethod
    def load(cls, path: str | Path) -> Normaliser:
        return cls.from_dict(json.loads(Path(path).read_text(encoding="utf-8")))


def normalised_arrays(
    ds: StoredDataset, split: str | None, normaliser: Normaliser, channels: Sequence[str] | None = None
) -> list[np.ndarray]:
    """Every experiment of `split` normalised to float32 (T, len(channels)), computed once.

    channels default to all of ds.channels (so CHANNELS indices still apply). The arrays are row
    blocks of one contiguous buffer, which WindowDataset then serves windows from without a copy.
    Each value is checked on the way (StoredDataset.check_values): a NaN or a value outside the
    manifest's min/max raises DatasetError naming the file, channel and row, not a non-finite loss.
    """
    channels = list(ds.channels if channels is None else channels)
    cols = [ds.channels.index(c) for c in channels]
    ids = ds.experiment_ids(split)
    lengths = [ds.experiment(i)["n_samples"] for i in ids]
    buf = np.empty((sum(lengths), len(channels)), dtype=np.float32)
    out, row = [], 0
    for exp_id, n in zip(ids, lengths, strict=True):
        src = ds.load(exp_id)
        block = buf[row : row + n]
        for a in range(0, n, 1 << 16):  # bounded float64 temporaries
            part = src[a : a + (1 << 16)][:, cols]
            ds.check_values(exp_id, part, channels, first_row=a)
            block[a : a + len(part)] = normaliser.transform(part, channels)
        out.append(block)
        row += n
    return out


_KEPT: dict[str, tuple[tuple, list[np.ndarray]]] = {}  # split -> (key, arrays): the last job's, per split


def kept_normalised_arrays(
    ds: StoredDataset, split: str | None, normaliser: Normaliser, channels: Sequence[str] | None = None
) -> list[np.ndarray]:
    """`normalised_arrays`, kept for the next call with the same dataset (path and content digest),
    split, normaliser and channels: a sweep's worker process runs job after job on one dataset, and
    each job normalised (and checked) the same train and val arrays again. One set is kept per split
    (the last one asked for), so a process holds no more than one job needs. Read them, never write
    them: the next job gets the same buffers."""
    names = tuple(ds.channels if channels is None else channels)
    key = (str(ds.path), ds.content_digest, names, tuple(normaliser.channels),
           normaliser.minimum.tobytes(), normaliser.maximum.tobytes())
    kept = _KEPT.get(str(split))
    if kept is None or kept[0] != key:
        _KEPT.pop(str(split), None)  # free the old set before making the new one
        kept = _KEPT[str(split)] = (key, normalised_arrays(ds, split, normaliser, list(names)))
    return kept[1]
