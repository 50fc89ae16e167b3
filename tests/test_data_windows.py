"""Normaliser and training windows: (-1, 1) ranges, exact inverses, windows that are slices of one
experiment and never cross into the next."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from motorsweep.data import (
    DatasetError,
    Normaliser,
    WindowDataset,
    batched_loader,
    iter_experiments,
    normalised_arrays,
)
from motorsweep.signals import CHANNELS, INPUTS, TARGETS, channel_index

IN, OUT = channel_index(INPUTS), channel_index(TARGETS)

pytest_plugins = ["data_fixtures"]  # data_home, tiny (tests/data_fixtures.py)


def test_normaliser_maps_train_to_minus_one_one_and_back(tiny, tmp_path):
    train = tiny.arrays("train")
    norm = Normaliser.fit(train, tiny.channels)
    z = np.concatenate([norm.transform(a) for a in train])
    assert z.dtype == np.float32
    np.testing.assert_allclose(z.min(axis=0), -1.0, atol=1e-6)
    np.testing.assert_allclose(z.max(axis=0), 1.0, atol=1e-6)
    x = np.asarray(tiny.load(tiny.experiment_ids("test")[0]), dtype=np.float64)
    np.testing.assert_allclose(norm.inverse(norm.transform(x).astype(np.float64)), x, rtol=1e-6, atol=1e-4)
    # by channel names, in any order and subset
    sub = norm.transform(x[:, [6, 2]], ["torque", "i_d"])
    np.testing.assert_array_equal(sub, norm.transform(x)[:, [6, 2]])
    # the manifest's stats give the same normaliser without reading the data
    assert Normaliser.from_dataset(tiny, "train").to_dict() == norm.to_dict()
    back = Normaliser.load(norm.save(tmp_path / "normaliser.json"))
    assert back.to_dict() == norm.to_dict() and back.channels == CHANNELS


def test_normaliser_constant_channel_and_errors():
    a = np.array([[1.0, 5.0], [3.0, 5.0]], dtype=np.float32)
    norm = Normaliser.fit([a], ["x", "c"])
    np.testing.assert_array_equal(norm.transform(a), [[-1, 0], [1, 0]])  # constant -> 0, no NaN
    np.testing.assert_array_equal(norm.inverse(norm.transform(a)), a)
    with pytest.raises(ValueError, match="no channel 'y'"):
        norm.transform(a, ["x", "y"])
    with pytest.raises(ValueError, match="2 channels in its last axis but 1 names"):
        norm.transform(a, ["x"])
    with pytest.raises(DatasetError, match="no arrays"):
        Normaliser.fit([], ["x"])


@pytest.fixture(scope="module")
def train_norm(tiny):
    norm = Normaliser.from_dataset(tiny)
    return norm, normalised_arrays(tiny, "train", norm)


def test_normalised_arrays_are_blocks_of_one_buffer_used_in_place(tiny, train_norm):
    norm, arrays = train_norm
    assert len(arrays) == 6 and all(a.dtype == np.float32 and a.shape == (15000, 9) for a in arrays)
    np.testing.assert_array_equal(arrays[2], norm.transform(tiny.load(tiny.experiment_ids("train")[2])))
    ds = WindowDataset(arrays, IN, OUT, window=100)
    assert ds.data.data_ptr() == arrays[0].ctypes.data  # no copy of the series


def test_a_process_keeps_the_last_normalised_arrays_for_its_next_job(tiny, train_norm):
    from motorsweep.data.normalise import kept_normalised_arrays

    norm, arrays = train_norm
    first = kept_normalised_arrays(tiny, "train", norm)
    assert kept_normalised_arrays(tiny, "train", Normaliser.from_dict(norm.to_dict())) is first  # no new pass
    for a, b in zip(first, arrays, strict=True):
        np.testing.assert_array_equal(a, b)
    other = Normaliser(norm.channels, norm.minimum - 1, norm.maximum + 1)  # e.g. a source run's
    assert kept_normalised_arrays(tiny, "train", other) is not first
    assert kept_normalised_arrays(tiny, "val", norm)[0].shape == normalised_arrays(tiny, "val", norm)[0].shape


@pytest.mark.parametrize("window, stride", [(100, 1), (25, 7), (15000, 1)])
def test_windows_are_slices_and_never_cross_experiments(train_norm, window, stride):
    _, arrays = train_norm
    ds = WindowDataset(arrays, IN, OUT, window=window, stride=stride)
    per_exp = (15000 - window) // stride + 1
    assert len(ds) == 6 * per_exp
    idx = torch.arange(len(ds))
    e, s = ds.locate(idx)
    assert bool((s + window <= 15000).all())  # every window ends inside its own experiment
    assert torch.equal(torch.bincount(e), torch.full((6,), per_exp))
    for i in [0, 1, per_exp - 1, per_exp, len(ds) - 1, len(ds) // 2]:
        x, y = ds[i]
        ei, si = int(e[i]), int(s[i])
        assert si == (i % per_exp) * stride and ei == i // per_exp
        assert x.shape == (3, window) and y.shape == (3, window) and x.dtype == torch.float32
        np.testing.assert_array_equal(x.numpy(), arrays[ei][si : si + window, IN].T)
        np.testing.assert_array_equal(y.numpy(), arrays[ei][si : si + window, OUT].T)
    xb, yb = ds.batch(torch.tensor([0, per_exp - 1, per_exp, len(ds) - 1]))
    for k, i in enumerate([0, per_exp - 1, per_exp, len(ds) - 1]):
        assert torch.equal(xb[k], ds[i][0]) and torch.equal(yb[k], ds[i][1])


def test_memmaps_and_separate_arrays_work_too(tiny):
    raw = tiny.arrays("val") + tiny.arrays("test")
    ds = WindowDataset(raw, IN, [3], window=50, stride=10, experiment_ids=["a", "b"])
    x, y = ds[len(ds) - 1]
    np.testing.assert_array_equal(x.numpy(), raw[1][-50:, IN].T)
    assert y.shape == (1, 50)


def test_batched_loader_serves_every_window_once(train_norm):
    _, arrays = train_norm
    ds = WindowDataset(arrays[:2], IN, OUT, window=100, stride=50)
    seen, g = [], torch.Generator().manual_seed(0)
    for x, y in batched_loader(ds, batch_size=64, shuffle=True, generator=g):
        assert x.shape[1:] == (3, 100) and y.shape[1:] == (3, 100) and x.shape[0] <= 64
        seen.append(x[:, 0, 0])
    firsts = torch.cat(seen)
    assert len(firsts) == len(ds)
    expected = torch.stack([ds[i][0][0, 0] for i in range(len(ds))])
    assert torch.equal(torch.sort(firsts).values, torch.sort(expected).values)
    # and the plain per-item DataLoader path gives the same windows
    plain = next(iter(torch.utils.data.DataLoader(ds, batch_size=8, shuffle=False)))
    fast = ds.batch(torch.arange(8))
    assert torch.equal(plain[0], fast[0]) and torch.equal(plain[1], fast[1])


def test_window_longer_than_an_experiment_names_both(train_norm):
    _, arrays = train_norm
    short = [arrays[0], arrays[1][:80]]
    with pytest.raises(DatasetError, match=r"window=100 is longer than experiment exp0007 \(80 samples"):
        WindowDataset(short, IN, OUT, window=100, experiment_ids=["exp0000", "exp0007"])
    with pytest.raises(DatasetError, match=r"window=15001 is longer than experiment #0"):
        WindowDataset(arrays[:1], IN, OUT, window=15001)


def test_iter_experiments_yields_whole_series(tiny, train_norm):
    _, arrays = train_norm
    got = list(iter_experiments(arrays, IN, OUT))
    assert len(got) == 6
    x, y = got[3]
    assert x.shape == (3, 15000) and y.shape == (3, 15000)
    np.testing.assert_array_equal(y.numpy(), arrays[3][:, OUT].T)
    x, _ = next(iter_experiments(tiny.arrays("test"), IN, OUT))  # raw memmaps work (copied)
    assert x.shape == (3, 15000)
