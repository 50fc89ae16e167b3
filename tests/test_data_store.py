"""The on-disk format: readable with numpy alone, checked on open, damage detected and named."""

from __future__ import annotations

import hashlib
import json
import os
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


def flip_bit(file, offset: int = -5) -> None:
    """Flip one bit of `file` in place (same size) and put its mtime back as it was."""
    st = file.stat()
    data = bytearray(file.read_bytes())
    data[offset] ^= 0x01
    file.write_bytes(bytes(data))
    os.utime(file, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert file.stat().st_size == st.st_size and file.stat().st_mtime_ns == st.st_mtime_ns


def test_a_flipped_bit_is_caught_on_the_next_open_even_with_mtime_restored(copy_of_tiny):
    ds = open_dataset(copy_of_tiny)  # a copy (new inodes): every file is read once, then recorded
    assert ds.verify(cached=True) == 0  # nothing changed since: nothing is read again
    flip_bit(copy_of_tiny / "exp0001.npy")
    open_dataset(copy_of_tiny, verify=False)  # sizes only: cannot see it
    with pytest.raises(DatasetError, match="exp0001.npy does not match its sha256") as err:
        open_dataset(copy_of_tiny)
    assert str(copy_of_tiny) in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(DatasetError, match="exp0001.npy does not match its sha256"):
        open_dataset(copy_of_tiny)  # a failed file is not recorded as verified
    flip_bit(copy_of_tiny / "exp0001.npy")  # flipped back: the bytes pass again
    assert open_dataset(copy_of_tiny).verify(cached=True) == 0


def test_the_verification_record_follows_stat_and_manifest(copy_of_tiny):
    open_dataset(copy_of_tiny)
    record = json.loads((copy_of_tiny / ".verified.json").read_text())
    assert set(record["files"]) == {f"exp{i:04d}.npy" for i in range(8)}
    ds = open_dataset(copy_of_tiny)
    os.utime(copy_of_tiny / "exp0004.npy")  # touched: read again, same bytes pass
    assert ds.verify(cached=True) == 1
    assert ds.verify(cached=True) == 0
    assert ds.verify(cached=False) == 8  # verify=True reads everything
    m = json.loads((copy_of_tiny / "manifest.json").read_text())
    (copy_of_tiny / "manifest.json").write_text(json.dumps(m, indent=2))  # another manifest
    assert open_dataset(copy_of_tiny, verify=False).verify(cached=True) == 8
    (copy_of_tiny / ".verified.json").write_text("{ broken")  # a damaged record is only a cache miss
    assert open_dataset(copy_of_tiny, verify=False).verify(cached=True) == 8


def test_a_new_dataset_is_recorded_verified_by_its_writer(tiny):
    # the writer hashed the bytes it wrote: the first open reads nothing again
    assert (tiny.path / ".verified.json").is_file()
    assert tiny.verify(cached=True) == 0


def test_values_are_checked_finite_and_inside_the_manifest_range(copy_of_tiny):
    from motorsweep.data import Normaliser, normalised_arrays

    f = copy_of_tiny / "exp0002.npy"
    x = np.load(f)
    x[1234, CHANNELS.index("i_q")] = np.nan
    np.save(f, x)  # same size; its sha256 in the manifest is now stale
    ds = open_dataset(copy_of_tiny, verify=False)
    norm = Normaliser.from_dataset(ds)
    split = ds.experiment(ds.experiment_ids()[2])["split"]
    pattern = r"exp0002.npy channel i_q row 1234 \(t = 4.936 s\) is nan"
    with pytest.raises(DatasetError, match=pattern):
        normalised_arrays(ds, split, norm)
    with pytest.raises(DatasetError, match=pattern):
        ds.arrays(split)
    x[1234, CHANNELS.index("i_q")] = 1e30
    np.save(f, x)
    with pytest.raises(DatasetError, match=r"exp0002.npy channel i_q row 1234 .* is 1e\+30, outside the "):
        ds.arrays(split)
    m = json.loads((copy_of_tiny / "manifest.json").read_text())
    m["experiments"][2]["sha256"] = hashlib.sha256(f.read_bytes()).hexdigest()  # a consistent manifest
    (copy_of_tiny / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(DatasetError, match=r"exp0002.npy channel i_q row 1234 .* outside the"):
        open_dataset(copy_of_tiny)  # caught on open, with its checksum right


def test_unknown_or_missing_splits_name_the_manifest(copy_of_tiny):
    mfile = copy_of_tiny / "manifest.json"
    good = json.loads(mfile.read_text())
    m = json.loads(mfile.read_text())
    m["splits"]["validation"] = m["splits"].pop("val")
    mfile.write_text(json.dumps(m))
    with pytest.raises(DatasetError) as err:
        open_dataset(copy_of_tiny)
    msg = str(err.value)
    assert str(mfile) in msg and "splits are train, test, validation, expected train, val, test" in msg
    assert "missing val; unknown validation" in msg and "\n" not in msg
    m = dict(good, splits={"train": good["splits"]["train"]})
    mfile.write_text(json.dumps(m))
    with pytest.raises(DatasetError, match=r"splits are train, expected .* \(missing val, test\)"):
        open_dataset(copy_of_tiny)
    m = json.loads(json.dumps(good))
    m["splits"]["test"].append("exp0099")
    mfile.write_text(json.dumps(m))
    with pytest.raises(DatasetError, match="split test names experiment 'exp0099'"):
        open_dataset(copy_of_tiny)


def test_content_digest_follows_the_bytes_not_the_folder(tiny, copy_of_tiny):
    assert open_dataset(copy_of_tiny).content_digest == tiny.content_digest
    assert len(tiny.content_digest) == 64
    x = np.load(copy_of_tiny / "exp0005.npy")
    x[0, 0] += 1.0
    np.save(copy_of_tiny / "exp0005.npy", x)
    m = json.loads((copy_of_tiny / "manifest.json").read_text())
    m["experiments"][5]["sha256"] = hashlib.sha256((copy_of_tiny / "exp0005.npy").read_bytes()).hexdigest()
    (copy_of_tiny / "manifest.json").write_text(json.dumps(m))
    assert open_dataset(copy_of_tiny, verify=False).content_digest != tiny.content_digest


def test_unreadable_manifest_and_header(copy_of_tiny):
    f = copy_of_tiny / "exp0002.npy"
    data = bytearray(f.read_bytes())
    data[:6] = b"NOTNPY"
    f.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match="exp0002.npy does not match its sha256"):
        open_dataset(copy_of_tiny)
    ds = open_dataset(copy_of_tiny, verify=False)  # sizes only: found when it is loaded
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
