"""Training windows over whole experiments, and whole experiments for evaluation.

Window i of a WindowDataset is a (start, start + W) slice of one experiment: the series are stored
once (one float32 tensor of every experiment's rows) and a window is index arithmetic on it, so
windows never cross an experiment boundary and nothing is copied per window beyond the window.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterator, Sequence

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from motorsweep.data.store import DatasetError


def _shared_base(arrays: Sequence[np.ndarray]) -> tuple[np.ndarray, list[int]] | None:
    """(buffer, row offsets) when every array is a block of rows of one C-contiguous float32 buffer
    (what normalised_arrays returns), else None."""
    base = arrays[0].base
    if not (
        isinstance(base, np.ndarray)
        and base.ndim == 2
        and base.dtype == np.float32
        and base.flags.c_contiguous
        and base.flags.writeable
        and not isinstance(base, np.memmap)
    ):
        return None
    offsets = []
    for a in arrays:
        delta = a.ctypes.data - base.ctypes.data
        if (
            a.base is not base
            or a.dtype != np.float32
            or not a.flags.c_contiguous
            or a.shape[1] != base.shape[1]
            or delta % base.strides[0]
        ):
            return None
        offsets.append(delta // base.strides[0])
    return base, offsets


class WindowDataset(Dataset):
    """Windows of length `window` every `stride` samples over a list of (T, C) arrays.

    arrays: already-normalised experiments (e.g. normalised_arrays(ds, "train", norm)); row blocks of
    one buffer are used in place, other arrays (memmaps, separate arrays) are copied once into one.
    input_idx, target_idx: column indices (e.g. channel_index(INPUTS)).
    Item i is (x, y): x float32 (len(input_idx), W), y float32 (len(target_idx), W) — the whole target
    window (a middle-value model's loss takes index W // 2).
    """

    def __init__(
        self,
        arrays: Sequence[np.ndarray],
        input_idx: Sequence[int],
        target_idx: Sequence[int],
        window: int,
        stride: int = 1,
        experiment_ids: Sequence[str] | None = None,
    ):
        if not arrays:
            raise DatasetError("WindowDataset: no experiments given (is the split empty?)")
        window, stride = int(window), int(stride)
        if window < 1 or stride < 1:
            raise ValueError(f"WindowDataset: window={window} and stride={stride} must be at least 1")
        lengths = [int(a.shape[0]) for a in arrays]
        shortest = int(np.argmin(lengths))
        if window > lengths[shortest]:
            name = experiment_ids[shortest] if experiment_ids is not None else f"#{shortest}"
            raise DatasetError(
                f"window={window} is longer than experiment {name} ({lengths[shortest]} samples, the "
                f"shortest); use a window of at most {lengths[shortest]} or a dataset with longer experiments"
            )
        n_cols = int(arrays[0].shape[1])
        for idx in (*input_idx, *target_idx):
            if not 0 <= idx < n_cols:
                raise ValueError(f"WindowDataset: channel index {idx} out of range for {n_cols} columns")

        shared = _shared_base(arrays)
        if shared is not None:
            data, offsets = shared
        else:  # one copy, then the same index arithmetic
            data = np.concatenate([np.asarray(a, dtype=np.float32) for a in arrays], axis=0)
            offsets = list(np.cumsum([0] + lengths[:-1]))
        self.data = torch.from_numpy(data)  # (N, C), shared with the numpy buffer
        self.n_channels = n_cols
        self.window, self.stride = window, stride
        self.input_idx = torch.as_tensor(list(input_idx), dtype=torch.long)
        self.target_idx = torch.as_tensor(list(target_idx), dtype=torch.long)
        self.lengths = lengths
        self.offsets = torch.as_tensor(offsets, dtype=torch.long)
        per_exp = [(n - window) // stride + 1 for n in lengths]
        self.windows_per_experiment = per_exp
        self.first = torch.as_tensor(np.cumsum([0] + per_exp), dtype=torch.long)  # (E + 1,)
        # every (C, W) window of the buffer as a strided view (only valid starts are ever indexed)
        n_rows = self.data.shape[0]
        self._windows = self.data.as_strided((n_rows - window + 1, n_cols, window), (n_cols, 1, n_cols))
        self._np, self._first, self._offsets = data, self.first.tolist(), list(map(int, offsets))
        self._in_np = np.asarray(input_idx, dtype=np.intp)
        self._tgt_np = np.asarray(target_idx, dtype=np.intp)

    def __len__(self) -> int:
        return int(self.first[-1])

    def locate(self, i: torch.Tensor | int) -> tuple[torch.Tensor, torch.Tensor]:
        """(experiment index, start sample within it) of window(s) i."""
        i = torch.as_tensor(i, dtype=torch.long)
        if (i < 0).any() or (i >= len(self)).any():
            raise IndexError(f"window index out of range 0..{len(self) - 1}")
        e = torch.searchsorted(self.first, i, right=True) - 1
        return e, (i - self.first[e]) * self.stride

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        # plain Python and numpy here: per-item torch calls cost more than the copy of the window
        if i < 0:
            i += len(self)
        if not 0 <= i < len(self):
            raise IndexError(f"window index {i} out of range 0..{len(self) - 1}")
        e = bisect.bisect_right(self._first, i) - 1
        a = self._offsets[e] + (i - self._first[e]) * self.stride
        rows = self._np[a : a + self.window].T  # (C, W) view
        return torch.from_numpy(rows[self._in_np]), torch.from_numpy(rows[self._tgt_np])

    def batch(self, indices) -> tuple[torch.Tensor, torch.Tensor]:
        """Windows `indices` at once: x (B, C_in, W), y (B, C_out, W), one gather per tensor."""
        e, s = self.locate(indices)
        start = (self.offsets[e] + s)[:, None]  # (B, 1) absolute first rows
        return self._windows[start, self.input_idx[None, :]], self._windows[start, self.target_idx[None, :]]


class _Batches(Dataset):
    """Adapter: item = a tensor of window indices -> a whole batch (a DataLoader with batch_size=None)."""

    def __init__(self, windows: WindowDataset):
        self.windows = windows

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, indices: torch.Tensor):
        return self.windows.batch(indices)


class _IndexBatches(Sampler):
    """Batches of window indices as tensors: a fresh permutation per epoch when shuffling."""

    def __init__(self, n: int, batch_size: int, shuffle: bool, drop_last: bool, generator):
        self.n, self.batch_size, self.shuffle, self.drop_last = n, int(batch_size), shuffle, drop_last
        self.generator = generator

    def __len__(self) -> int:
        return self.n // self.batch_size if self.drop_last else -(-self.n // self.batch_size)

    def __iter__(self):
        if self.shuffle:
            g = self.generator
            if g is None:  # like RandomSampler: follow torch's global seed
                g = torch.Generator().manual_seed(int(torch.empty((), dtype=torch.int64).random_().item()))
            order = torch.randperm(self.n, generator=g)
        else:
            order = torch.arange(self.n)
        for k in range(len(self)):
            yield order[k * self.batch_size : (k + 1) * self.batch_size]


def batched_loader(
    windows: WindowDataset,
    batch_size: int,
    shuffle: bool = True,
    drop_last: bool = False,
    generator: torch.Generator | None = None,
    num_workers: int = 0,
    pin_memory: bool = False,
) -> DataLoader:
    """A DataLoader of (x (B, C_in, W), y (B, C_out, W)) batches gathered in bulk: the windows a
    DataLoader(windows, batch_size, shuffle) gives, each once per epoch, about 10x faster."""
    sampler = _IndexBatches(len(windows), batch_size, shuffle, drop_last, generator)
    return DataLoader(
        _Batches(windows), batch_size=None, sampler=sampler, num_workers=num_workers, pin_memory=pin_memory
    )


def iter_experiments(
    arrays: Sequence[np.ndarray], input_idx: Sequence[int], target_idx: Sequence[int]
) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
    """Whole experiments for evaluation: yields (x (C_in, T), y (C_out, T)) float32 tensors, one per
    array, in order (arrays: normalised (T, C) experiments)."""
    for a in arrays:
        x = np.ascontiguousarray(a[:, list(input_idx)].T, dtype=np.float32)  # a copy: memmaps stay read-only
        y = np.ascontiguousarray(a[:, list(target_idx)].T, dtype=np.float32)
        yield torch.from_numpy(x), torch.from_numpy(y)
