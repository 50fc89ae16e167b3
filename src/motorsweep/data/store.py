"""Datasets on disk: the one place that knows the file format.

A dataset is a folder ``<root>/data/<name>-<hash12>/`` that numpy alone can read::

    manifest.json        what the dataset is (below); written last
    exp0000.npy          one experiment: float32 array (n_samples, n_channels), C order,
    exp0001.npy          columns in manifest["channels"] order, one row per sample at
    ...                  manifest["sample_rate_hz"] (time is implicit: t = row / rate)

``manifest.json`` (UTF-8 JSON)::

    format            "motorsweep-dataset"
    format_version    1
    name, hash        the dataset's name and the sha256 of everything that shapes it
                      (the folder is <name>-<hash[:12]>)
    kind              "sim" (later: "recordings", "sensor")
    dataset           the dataset config as given (n_experiments, duration_s, seed, split, ...)
    seed              the dataset seed (experiment seeds derive from it)
    source            what made the data; for kind "sim": {"sim_version", "sim_config"} (the
                      resolved simulator config, every parameter)
    sample_rate_hz    250.0
    channels          [{"name", "unit", "description"}, ...] in column order
    splits            {"train": [ids], "val": [ids], "test": [ids]}
    experiments       [{"id", "file", "seed", "split", "n_samples", "bytes", "sha256",
                        "min", "max", "mean"}, ...]   (min/max/mean: per channel, column order)
    created           UTC time, ISO 8601
    generator         {"motorsweep_version", "wall_s"}

Reading one experiment with numpy only::

    m = json.load(open(folder / "manifest.json"))
    x = np.load(folder / m["experiments"][0]["file"], mmap_mode="r")   # (T, C) float32

``sha256`` is the checksum of the whole ``.npy`` file (``sha256sum exp0000.npy`` agrees) and ``bytes``
its size. Writing goes to ``<name>-<hash12>.tmp-<pid>/`` and the folder is renamed into place only
after every file and then the manifest are on disk, so an interrupted generation never leaves a
folder that looks complete.

Checks on open (:func:`open_dataset`): the manifest (keys, splits exactly train/val/test) and every
file's size, each time (cheap); and every file's sha256 and values (finite, inside the manifest's
per-channel min/max), for each file that changed since it was last verified. ``.verified.json`` in
the folder (written atomically, safe to delete) remembers, per file, the sha256 it was verified
against and its (size, mtime_ns, ctime_ns, inode) at that time; a file whose stat differs is read
again. A write to a file changes its ctime, and ctime cannot be set back from user space (``touch``
and ``os.utime`` restore mtime, never ctime), so a changed byte is caught even with the mtime
restored; a copy of the folder (new inodes) is verified once. Not caught without ``verify=True``
(which re-reads everything): a change that bypasses the file system (a raw disk write, bit rot).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "motorsweep-dataset"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
VERIFIED = ".verified.json"  # the checksum cache (module docstring)
VERIFIED_FORMAT = "motorsweep-verified-1"
SPLITS = ("train", "val", "test")
TMP_MARK = ".tmp-"


class DatasetError(Exception):
    """A dataset is missing, partial, damaged, or asked for wrongly. The message is one line that
    names the path or key and says what to do."""


class DatasetConfigError(DatasetError, ValueError):
    """A dataset config is wrong (unknown key, wrong type, impossible value)."""


def _generate_hint(path: Path) -> str:
    """The command that makes the dataset of folder `path` (`<name>-<hash12>`) again."""
    m = re.fullmatch(r"(.+)-[0-9a-f]{12}", path.name)
    name = m.group(1) if m else "NAME"
    return f"python -m motorsweep.data generate dataset={name}, with the overrides that made it"


def _damaged(path: Path, what: str) -> DatasetError:
    return DatasetError(
        f"dataset {path} is damaged or incomplete: {what}; delete the folder (rm -r {path}) and "
        f"generate it again ({_generate_hint(path)}, or force=true)"
    )


class StoredDataset:
    """A verified dataset folder. Arrays come back as read-only float32 memmaps (T, C)."""

    def __init__(self, path: Path, manifest: dict[str, Any]):
        self.path = Path(path)
        self.manifest = manifest
        self.name: str = manifest["name"]
        self.hash: str = manifest["hash"]
        self.channels: tuple[str, ...] = tuple(c["name"] for c in manifest["channels"])
        self.units: dict[str, str] = {c["name"]: c["unit"] for c in manifest["channels"]}
        self.sample_rate_hz: float = float(manifest["sample_rate_hz"])
        self._by_id = {e["id"]: e for e in manifest["experiments"]}

    @property
    def content_digest(self) -> str:
        """sha256 (hex) of what the data is: channels, rate, and each experiment's id, split and file
        sha256 from the manifest. Two datasets with equal digests hold the same bytes in the same
        splits; a regenerated dataset whose bytes differ gets another digest (runs hash it)."""
        payload = {
            "channels": list(self.channels),
            "sample_rate_hz": self.sample_rate_hz,
            "experiments": sorted([e["id"], e["split"], e["sha256"]] for e in self.manifest["experiments"]),
        }
        blob = json.dumps(payload, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()

    def __repr__(self) -> str:
        return f"StoredDataset({str(self.path)!r}, {len(self._by_id)} experiments)"

    def experiment_ids(self, split: str | None = None) -> list[str]:
        """Experiment ids of `split` ("train", "val", "test"), or of all experiments for None."""
        if split is None:
            return [e["id"] for e in self.manifest["experiments"]]
        if split not in SPLITS:
            raise DatasetError(f"unknown split {split!r}; splits are {', '.join(SPLITS)}")
        return list(self.manifest["splits"][split])

    def experiment(self, exp_id: str) -> dict[str, Any]:
        """The manifest entry of one experiment (seed, split, n_samples, checksum, stats)."""
        try:
            return self._by_id[exp_id]
        except KeyError:
            ids = list(self._by_id)
            raise DatasetError(
                f"no experiment {exp_id!r} in {self.path}; ids run {ids[0]} .. {ids[-1]}"
            ) from None

    def load(self, exp_id: str) -> np.ndarray:
        """One experiment as a read-only float32 memmap of shape (n_samples, len(channels))."""
        entry = self.experiment(exp_id)
        file = self.path / entry["file"]
        try:
            arr = np.load(file, mmap_mode="r")
        except (OSError, ValueError) as e:
            raise _damaged(self.path, f"{entry['file']} cannot be read ({e})") from None
        expected = (entry["n_samples"], len(self.channels))
        if arr.shape != expected or arr.dtype != np.float32:
            raise _damaged(
                self.path, f"{entry['file']} holds {arr.dtype}{arr.shape}, manifest says float32{expected}"
            )
        return arr

    def arrays(self, split: str | None = None, check: bool = True) -> list[np.ndarray]:
        """The memmaps of every experiment of `split` (None: all), in id order.

        check: read each once and raise DatasetError, naming the file and channel, on a value that is
        not finite or lies outside the manifest's min/max for it (see check_values).
        """
        out = [self.load(i) for i in self.experiment_ids(split)]
        if check:
            for i, a in zip(self.experiment_ids(split), out, strict=True):
                self.check_values(i, a)
        return out

    def check_values(
        self, exp_id: str, block: np.ndarray, channels: list[str] | None = None, first_row: int = 0
    ) -> None:
        """Raise DatasetError unless every value of `block` is finite and inside the manifest's
        [min, max] of experiment `exp_id` for its channel.

        block: (rows, len(channels)) physical values, e.g. rows first_row.. of ds.load(exp_id) (a memmap
        is read in slices of 65536 rows); channels: its columns' names (default: all, column order).
        """
        entry = self.experiment(exp_id)
        cols = [self.channels.index(c) for c in (channels or self.channels)]
        lo = np.asarray(entry["min"], dtype=np.float64)[cols]
        hi = np.asarray(entry["max"], dtype=np.float64)[cols]
        for a in range(0, len(block), 1 << 16):
            part = np.asarray(block[a : a + (1 << 16)])
            bad = ~(np.isfinite(part) & (part >= lo) & (part <= hi))  # NaN compares False: caught
            if bad.any():
                r, k = (int(v[0]) for v in np.nonzero(bad))
                row, name, v = first_row + a + r, self.channels[cols[k]], float(part[r, k])
                where = f"{entry['file']} channel {name} row {row} (t = {row / self.sample_rate_hz:.3f} s)"
                if not np.isfinite(v):
                    raise _damaged(self.path, f"{where} is {v} (the values must be finite)")
                raise _damaged(
                    self.path,
                    f"{where} is {v:.7g}, outside the manifest's range [{lo[k]:.7g}, {hi[k]:.7g}] for it",
                )

    def n_samples(self, split: str | None = None) -> int:
        return sum(self._by_id[i]["n_samples"] for i in self.experiment_ids(split))

    def hours(self, split: str | None = None) -> float:
        return self.n_samples(split) / self.sample_rate_hz / 3600.0

    def channel_stats(self, split: str | None = None) -> dict[str, dict[str, float]]:
        """Per channel min, max and mean over `split` (None: all), from the manifest (no reading)."""
        entries = [self._by_id[i] for i in self.experiment_ids(split)]
        if not entries:
            return {}
        w = np.array([e["n_samples"] for e in entries], dtype=np.float64)
        lo = np.min([e["min"] for e in entries], axis=0)
        hi = np.max([e["max"] for e in entries], axis=0)
        mean = (w[:, None] * np.array([e["mean"] for e in entries])).sum(axis=0) / w.sum()
        return {
            c: {"min": float(lo[k]), "max": float(hi[k]), "mean": float(mean[k])}
            for k, c in enumerate(self.channels)
        }

    def summary(self) -> str:
        """A few lines for people: where, what, how much per split, per-channel ranges with units."""
        m = self.manifest
        src = m.get("source", {})
        lines = [
            f"dataset {self.name} ({m['kind']}) at {self.path}",
            f"  hash {self.hash[:12]}, seed {m['seed']}, {self.sample_rate_hz:g} Hz, created {m['created']}"
            + (f", simulator {src['sim_version']}" if "sim_version" in src else ""),
        ]
        total = len(self.experiment_ids())
        parts = [f"{s} {len(self.experiment_ids(s))} ({self.hours(s):.2f} h)" for s in SPLITS]
        lines.append(f"  experiments: {total}, {self.hours():.2f} h in all; " + ", ".join(parts))
        lines.append(f"  {'channel':<10} {'unit':<6} {'min':>11} {'max':>11} {'mean':>11}   (all splits)")
        for c, st in self.channel_stats().items():
            lines.append(
                f"  {c:<10} {self.units[c]:<6} {st['min']:>11.4g} {st['max']:>11.4g} {st['mean']:>11.4g}"
            )
        return "\n".join(lines)

    def verify(self, cached: bool = False, manifest_sha256: str | None = None) -> int:
        """Check files' sha256 against the manifest and their values (check_values); returns how many
        files were read.

        cached=False reads every file; cached=True skips a file whose stat and expected sha256 equal
        those that .verified.json recorded when it last passed under the same manifest (its sha256:
        manifest_sha256, default: read the manifest). The record is rewritten atomically afterwards
        (a read-only folder just is not cached). A large read shows a progress line on stderr.
        """
        from motorsweep.progress import Progress

        if manifest_sha256 is None:
            manifest_sha256 = file_sha256(self.path / MANIFEST)
        record = _read_verified(self.path, manifest_sha256) if cached else {}
        todo, kept = [], {}
        for e in self.manifest["experiments"]:
            key = _stat_key(self.path / e["file"])
            old = record.get(e["file"])
            if old is not None and old.get("stat") == key and old.get("sha256") == e["sha256"]:
                kept[e["file"]] = old
            else:
                todo.append((e, key))
        total = sum(e["bytes"] for e, _ in todo)
        with Progress(len(todo), f"verifying {self.path.name}", " files", enabled=total > 256 << 20) as p:
            for e, key in todo:
                if file_sha256(self.path / e["file"]) != e["sha256"]:
                    raise _damaged(
                        self.path,
                        f"{e['file']} does not match its sha256 in the manifest "
                        f"(its bytes changed after it was written)",
                    )
                self.check_values(e["id"], self.load(e["id"]))
                if _stat_key(self.path / e["file"]) == key:  # not rewritten while it was being read
                    kept[e["file"]] = {"stat": key, "sha256": e["sha256"]}
                p.update(1)
        if todo or set(kept) != set(record):
            _write_verified(self.path, manifest_sha256, kept)
        return len(todo)


def file_sha256(path: Path, block: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(block):
            h.update(chunk)
    return h.hexdigest()


def _stat_key(file: Path) -> list[int]:
    st = file.stat()
    return [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino]


def _read_verified(folder: Path, manifest_sha256: str) -> dict[str, dict]:
    """The per-file records of .verified.json, or {} if it is missing, unreadable or was written
    under another manifest."""
    try:
        rec = json.loads((folder / VERIFIED).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    if not isinstance(rec, dict) or rec.get("format") != VERIFIED_FORMAT:
        return {}
    if rec.get("manifest_sha256") != manifest_sha256 or not isinstance(rec.get("files"), dict):
        return {}
    return rec["files"]


def _write_verified(folder: Path, manifest_sha256: str, files: dict[str, dict]) -> None:
    """Write .verified.json atomically (a unique temporary file, then os.replace); a folder that
    cannot be written (read-only share) keeps no record: the next open verifies again."""
    rec = {"format": VERIFIED_FORMAT, "manifest_sha256": manifest_sha256, "files": files}
    part = folder / f"{VERIFIED}.{os.getpid()}.part"
    try:
        part.write_text(json.dumps(rec, indent=0, sort_keys=True), encoding="utf-8")
        os.replace(part, folder / VERIFIED)
    except OSError:
        part.unlink(missing_ok=True)


def _check_splits(mfile: Path, manifest: dict) -> None:
    """The manifest's splits are exactly train/val/test and name only its experiments."""
    splits = manifest["splits"]
    found = list(splits) if isinstance(splits, dict) else []
    if not isinstance(splits, dict) or set(found) != set(SPLITS):
        missing = [s for s in SPLITS if s not in found]
        unknown = [s for s in found if s not in SPLITS]
        detail = "; ".join(
            part
            for part in (
                f"missing {', '.join(missing)}" if missing else "",
                f"unknown {', '.join(unknown)}" if unknown else "",
            )
            if part
        )
        raise DatasetError(
            f"{mfile}: splits are {', '.join(found) or 'none'}, expected {', '.join(SPLITS)} ({detail}); "
            f"fix the manifest or generate the dataset again"
        )
    ids = {e.get("id") for e in manifest["experiments"]}
    for s in SPLITS:
        stray = [i for i in splits[s] if i not in ids]
        if stray:
            raise DatasetError(
                f"{mfile}: split {s} names experiment {stray[0]!r}, which the manifest's experiments lack"
            )
    for e in manifest["experiments"]:
        if e.get("split") not in SPLITS:
            raise DatasetError(
                f"{mfile}: experiment {e.get('id')!r} has split {e.get('split')!r}, expected one of "
                f"{', '.join(SPLITS)}"
            )


def open_dataset(path: str | os.PathLike, verify: bool | None = None) -> StoredDataset:
    """Open and check a dataset folder.

    verify: None (default) also checks the sha256 and values of every file that changed since it
    was last verified (see the module docstring: a first open reads everything once); True re-reads
    every file; False checks sizes only. Raises DatasetError naming what is wrong: no such folder,
    a leftover temporary folder of an interrupted generation, no/unreadable manifest, splits other
    than train/val/test, a missing, short or damaged experiment file, a value that is not finite or
    outside the manifest's range.
    """
    path = Path(path)
    if TMP_MARK in path.name:
        raise DatasetError(
            f"{path} is the temporary folder of an interrupted or running generation, not a dataset; "
            f"delete it (rm -r {path}) and generate the dataset again"
        )
    if not path.is_dir():
        leftovers = sorted(path.parent.glob(path.name + TMP_MARK + "*")) if path.parent.is_dir() else []
        hint = f" (an interrupted generation left {leftovers[0]}; delete it)" if leftovers else ""
        raise DatasetError(
            f"no dataset at {path}{hint}; make it with: {_generate_hint(path)}"
        )
    mfile = path / MANIFEST
    if not mfile.is_file():
        raise _damaged(path, f"{MANIFEST} is missing")
    try:
        raw = mfile.read_bytes()
        manifest = json.loads(raw.decode("utf-8"))
    except (OSError, ValueError) as e:
        raise _damaged(path, f"{MANIFEST} cannot be read ({e})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise _damaged(path, f"{MANIFEST} is not a {FORMAT} manifest")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise DatasetError(
            f"{path} has format version {manifest.get('format_version')}, this motorsweep reads "
            f"{FORMAT_VERSION}; generate the dataset again with this version"
        )
    for key in ("name", "hash", "kind", "sample_rate_hz", "channels", "splits", "experiments"):
        if key not in manifest:
            raise _damaged(path, f"{MANIFEST} has no {key!r}")
    _check_splits(mfile, manifest)
    for e in manifest["experiments"]:
        file = path / e["file"]
        if not file.is_file():
            raise _damaged(path, f"{e['file']} is missing")
        size = file.stat().st_size
        if size != e["bytes"]:
            raise _damaged(path, f"{e['file']} has {size} bytes, the manifest says {e['bytes']}")
    ds = StoredDataset(path, manifest)
    if verify is not False:
        ds.verify(cached=verify is None, manifest_sha256=hashlib.sha256(raw).hexdigest())
    return ds


class _HashingFile:
    """File wrapper that hashes what passes through write() (numpy writes .npy in blocks)."""

    def __init__(self, f):
        self.f, self.h, self.n = f, hashlib.sha256(), 0

    def write(self, b) -> int:
        self.h.update(b)
        self.n += len(b)
        return self.f.write(b)


class DatasetWriter:
    """Write a dataset into a temporary folder and rename it into place when complete.

    Use as a context manager: ``add()`` each experiment, then leaving the block writes the manifest
    (last) and renames ``<final>.tmp-<pid>`` to ``<final>``. An exception inside the block removes
    the temporary folder; a killed process leaves it behind, where :func:`open_dataset` names it and
    the next generation of the same dataset deletes it. If another process finished the same
    dataset first, its folder is kept and this one's is discarded (same hash: same content).
    """

    def __init__(self, final_path: Path, header: dict[str, Any]):
        self.final = Path(final_path)
        self.tmp = self.final.with_name(f"{self.final.name}{TMP_MARK}{os.getpid()}")
        self.header = header
        self.experiments: list[dict[str, Any]] = []

    def __enter__(self) -> DatasetWriter:
        if self.tmp.exists():
            shutil.rmtree(self.tmp)
        self.tmp.mkdir(parents=True)
        return self

    def add(self, exp_id: str, array: np.ndarray, **meta: Any) -> dict[str, Any]:
        """Write one experiment (T, C) float32 and record it with `meta` (seed, split, ...)."""
        array = np.ascontiguousarray(array, dtype=np.float32)
        if array.ndim != 2 or array.shape[1] != len(self.header["channels"]):
            n_ch = len(self.header["channels"])
            raise ValueError(f"experiment {exp_id}: expected an array (T, {n_ch}), got {array.shape}")
        fname = f"{exp_id}.npy"
        with open(self.tmp / fname, "wb") as f:
            hf = _HashingFile(f)
            np.lib.format.write_array(hf, array, allow_pickle=False)
            f.flush()
            os.fsync(f.fileno())
        entry = {
            "id": exp_id,
            "file": fname,
            **meta,
            "n_samples": int(array.shape[0]),
            "bytes": hf.n,
            "sha256": hf.h.hexdigest(),
            # float32 -> float is exact, so these reproduce a min/max computed from the file
            "min": [float(v) for v in array.min(axis=0)],
            "max": [float(v) for v in array.max(axis=0)],
            "mean": [float(v) for v in array.mean(axis=0, dtype=np.float64)],
        }
        self.experiments.append(entry)
        return entry

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            return
        self._commit()

    def _commit(self) -> None:
        splits = {s: [e["id"] for e in self.experiments if e.get("split") == s] for s in SPLITS}
        manifest = {**self.header, "splits": splits, "experiments": self.experiments}
        part = self.tmp / (MANIFEST + ".part")
        with open(part, "w", encoding="utf-8") as f:
            json.dump(manifest, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
        os.replace(part, self.tmp / MANIFEST)
        # The sha256s were taken from the bytes as they were written: record them as verified, so the
        # first open does not read the new dataset again (the rename below keeps inodes and ctimes).
        files = {e["file"]: {"stat": _stat_key(self.tmp / e["file"]), "sha256": e["sha256"]}
                 for e in self.experiments}
        _write_verified(self.tmp, file_sha256(self.tmp / MANIFEST), files)
        try:
            os.rename(self.tmp, self.final)
        except OSError:
            if not (self.final / MANIFEST).is_file():
                raise
            shutil.rmtree(self.tmp, ignore_errors=True)  # a concurrent writer won the race


def remove_leftovers(final_path: Path) -> list[Path]:
    """Delete temporary folders that interrupted generations of `final_path` left behind.

    Only call this while holding the dataset's generation lock (generate.ensure_dataset does):
    then no live process owns them.
    """
    removed = []
    for p in sorted(final_path.parent.glob(final_path.name + TMP_MARK + "*")):
        shutil.rmtree(p, ignore_errors=True)
        removed.append(p)
    return removed


def channel_entries(names: Iterable[str], units: dict[str, str], descriptions: dict[str, str]) -> list[dict]:
    return [{"name": n, "unit": units[n], "description": descriptions.get(n, "")} for n in names]
