"""The on-disk format: readable with numpy alone, checked on open, damage detected and named."""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pytest

from motorsweep.data import DatasetError, open_dataset
from motorsweep.signals import CHANNELS, SAMPLE_RATE_HZ, UNITS

pytest_plugins = ["data_fixtures"]  # data_home, tiny (tests/data_fixtures.py)


def test_format_is_readable_with_numpy_alone(tiny):
    m = json.loads((tiny.path / "manifest.json").read_text())
    assert m["format"] == "motorsweep-dataset" and m["format_version"] == 1
    assert [c["name"] for c in m["channels"]] == list(CHANNELS)
    assert {c["name"]: c["unit"] for c in m["channels"]} == UNITS
    assert m["sample_rate_hz"] == SAMPLE_RATE_HZ
    assert m["source"]["sim_version"] and m["source"]["sim_config"]["motor"]["J"] == 0.045
    assert m["dataset"]["n_experiments"] == len(m["experiments"]) == 8
    assert tiny.path.name == f"tiny-{m['hash'][:12]}"
    for e in m["experiments"]:
        x = np.load(tiny.path / e["file"], mmap_mode="r")
        assert x.dtype == np.float32 and x.shape == (e["n_samples"], len(CHANNELS)) == (15000, 9)
        assert hashlib.sha256((tiny.path / e["file"]).read_bytes()).hexdigest() == e["sha256"]
        np.testing.assert_array_equal(x.min(axis=0), np.float32(e["min"]))
        np.testing.assert_array_equal(x.max(axis=0), np.float32(e["max"]))
        assert e["split"] in m["splits"] and e["id"] in m["splits"][e["split"]]


def test_stored_dataset_api_round_trip(tiny):
    ids = tiny.experiment_ids()
    assert ids == [f"exp{i:04d}" for i in range(8)]
    splits = {s: tiny.experiment_ids(s) for s in ("train", "val", "test")}
    assert [len(v) for v in splits.values()] == [6, 1, 1]
    assert sorted(sum(splits.values(), [])) == ids  # a partition by experiment
    x = tiny.load(ids[0])
    assert isinstance(x, np.memmap) and not x.flags.writeable
    np.testing.assert_array_equal(x, np.load(tiny.path / "exp0000.npy"))
    assert len(tiny.arrays("train")) == 6
    assert tiny.hours() == pytest.approx(8 * 60 / 3600)
    stats = tiny.channel_stats("train")
    assert stats["i_q"]["min"] == min(float(a[:, 3].min()) for a in tiny.arrays("train"))
    assert tiny.channels == CHANNELS and tiny.sample_rate_hz == 250.0
    open_dataset(tiny.path, verify=True)  # checksums of the real thing pass
    with pytest.raises(DatasetError, match="unknown split 'validation'"):
        tiny.experiment_ids("validation")
    with pytest.raises(DatasetError, match="no experiment 'exp9999'"):
        tiny.load("exp9999")


@pytest.fixture
def copy_of_tiny(tiny, tmp_path):
    dst = tmp_path / tiny.path.name
    shutil.copytree(tiny.path, dst)
    return dst


def test_missing_manifest_is_named(copy_of_tiny):
    (copy_of_tiny / "manifest.json").unlink()
    with pytest.raises(DatasetError, match=r"manifest.json is missing.*delete the folder"):
        open_dataset(copy_of_tiny)


def test_missing_and_short_files_are_named(copy_of_tiny):
    f = copy_of_tiny / "exp0003.npy"
    data = f.read_bytes()
    f.write_bytes(data[:-100])
    with pytest.raises(DatasetError, match=r"exp0003.npy has \d+ bytes, the manifest says \d+"):
        open_dataset(copy_of_tiny)
    f.unlink()
    with pytest.raises(DatasetError, match=r"exp0003.npy is missing") as err:
        open_dataset(copy_of_tiny)
    assert str(copy_of_tiny) in str(err.value) and "\n" not in str(err.value)


def test_damaged_bytes_need_verify(copy_of_tiny):
    f = copy_of_tiny / "exp0001.npy"
    data = bytearray(f.read_bytes())
    data[-5] ^= 0xFF  # same size, different content
    f.write_bytes(bytes(data))
    open_dataset(copy_of_tiny)  # the size check cannot see it
    with pytest.raises(DatasetError, match="exp0001.npy does not match its sha256"):
        open_dataset(copy_of_tiny, verify=True)


def test_unreadable_manifest_and_header(copy_of_tiny):
    f = copy_of_tiny / "exp0002.npy"
    data = bytearray(f.read_bytes())
    data[:6] = b"NOTNPY"
    f.write_bytes(bytes(data))
    ds = open_dataset(copy_of_tiny)
    with pytest.raises(DatasetError, match="exp0002.npy cannot be read"):
        ds.load("exp0002")
    (copy_of_tiny / "manifest.json").write_text('{"format": "motorsweep-dataset", "format_version": 1}')
    with pytest.raises(DatasetError, match="manifest.json has no 'name'"):
        open_dataset(copy_of_tiny)
    (copy_of_tiny / "manifest.json").write_text("{ not json")
    with pytest.raises(DatasetError, match="manifest.json cannot be read"):
        open_dataset(copy_of_tiny)


def test_missing_path_and_leftover_temp_folder(tmp_path):
    with pytest.raises(DatasetError, match=r"no dataset at .*generate dataset="):
        open_dataset(tmp_path / "nothing-here")
    tmp = tmp_path / "tiny-0123456789ab.tmp-4242"
    tmp.mkdir()
    with pytest.raises(DatasetError, match="temporary folder of an interrupted"):
        open_dataset(tmp)
    with pytest.raises(DatasetError, match=r"an interrupted generation left .*tmp-4242"):
        open_dataset(tmp_path / "tiny-0123456789ab")
