"""Generation: configs are typed, a dataset is keyed by a hash of what shapes it, writing is atomic."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import motorsweep.sim as sim
from motorsweep.data import (
    DatasetConfigError,
    DatasetError,
    assign_splits,
    dataset_config,
    dataset_hash,
    dataset_path,
    ensure_dataset,
    experiment_seed,
    load_dataset_config,
    open_dataset,
)
from motorsweep.data.generate import SplitFractions

pytest_plugins = ["data_fixtures"]  # data_home, tiny (tests/data_fixtures.py)


REPO = Path(__file__).resolve().parents[1]


def _hash(small, **changes) -> str:
    return dataset_hash(dataset_config(small(**changes)))


def test_hash_is_stable_across_processes(small):
    code = ("from motorsweep.data import dataset_hash, dataset_config; import data_fixtures as f; "
            "print(dataset_hash(dataset_config(f.small_config())))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO / "tests", capture_output=True, text=True,
                         check=True, env=dict(os.environ, PYTHONHASHSEED="123")).stdout.strip()
    assert out == _hash(small) == _hash(small)


def test_hash_changes_with_what_shapes_the_data(small, monkeypatch):
    base = _hash(small)
    changed = {
        "seed": _hash(small, seed=8),
        "n_experiments": _hash(small, n_experiments=4),
        "duration_s": _hash(small, duration_s=5.0),
        "split": _hash(small, split={"train": 0.67, "val": 0.33, "test": 0.0}),
        "sim": _hash(small, sim={"motor": {"J": 0.09}}),
    }
    assert base not in changed.values() and len(set(changed.values())) == len(changed)
    # the resolved simulator config is hashed, so spelling out a default changes nothing
    assert _hash(small, sim={"motor": {"J": 0.045}}) == base
    # name and chunking do not shape the bytes (test_chunking_does_not_change_the_bytes)
    assert _hash(small, name="other", chunk_experiments=1) == base
    assert dataset_path(dataset_config(small(name="other"))).name.startswith("other-")
    monkeypatch.setattr(sim, "SIM_VERSION", sim.SIM_VERSION + "-changed")
    assert _hash(small) != base


def test_seeds_and_splits_are_deterministic():
    seeds = [experiment_seed(0, i) for i in range(300)]
    assert len(set(seeds)) == 300 and seeds == [experiment_seed(0, i) for i in range(300)]
    assert experiment_seed(1, 0) != seeds[0]
    paper_split = SplitFractions(0.7, 0.15, 0.15)  # conf/dataset/sim.yaml's
    labels = assign_splits(300, paper_split, seed=0)
    assert labels == assign_splits(300, paper_split, seed=0) != assign_splits(300, paper_split, 1)
    assert [labels.count(s) for s in ("train", "val", "test")] == [210, 45, 45]
    paper = assign_splits(300, SplitFractions(0.7, 0.3, 0.0), seed=0)
    assert [paper.count(s) for s in ("train", "val", "test")] == [210, 90, 0]
    counts = {n: [assign_splits(n, paper_split, 0).count(s) for s in ("train", "val", "test")]
              for n in (1, 2, 3, 8, 24)}
    assert counts == {1: [1, 0, 0], 2: [1, 1, 0], 3: [1, 1, 1], 8: [6, 1, 1], 24: [16, 4, 4]}


def test_second_call_does_not_simulate(tiny, data_home, monkeypatch):
    def boom(*a, **k):
        raise AssertionError("simulate() called for an existing dataset")

    monkeypatch.setattr(sim, "simulate", boom)
    again = ensure_dataset("tiny", root=data_home, progress=False)  # a name works as well as a config
    assert again.path == tiny.path and again.manifest == tiny.manifest


def test_config_change_makes_a_new_dataset(small, tmp_path, capsys):
    a = ensure_dataset(small(), root=tmp_path)
    assert "generating small" in capsys.readouterr().err  # the progress line
    b = ensure_dataset(small(n_experiments=2), root=tmp_path, progress=False)
    assert a.path != b.path and a.path.is_dir() and b.path.is_dir()
    # experiment seeds derive from the dataset seed only: the shared experiments are identical
    np.testing.assert_array_equal(a.load("exp0001"), b.load("exp0001"))


def test_chunking_does_not_change_the_bytes(small, tmp_path):
    one = ensure_dataset(small(chunk_experiments=1), root=tmp_path / "a", progress=False)
    three = ensure_dataset(small(chunk_experiments=3), root=tmp_path / "b", progress=False)
    assert [e["sha256"] for e in one.manifest["experiments"]] == [
        e["sha256"] for e in three.manifest["experiments"]]


def test_error_inside_the_writer_leaves_nothing_that_looks_complete(small, tmp_path, monkeypatch):
    real, calls = sim.simulate, []

    def fails_on_second_chunk(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("simulated crash")
        return real(*a, **k)

    monkeypatch.setattr(sim, "simulate", fails_on_second_chunk)
    cfg = small(chunk_experiments=1)
    with pytest.raises(RuntimeError, match="simulated crash"):
        ensure_dataset(cfg, root=tmp_path, progress=False)
    assert list((tmp_path / "data").glob("small-*")) == []  # no final folder, temp folder removed
    monkeypatch.setattr(sim, "simulate", real)
    ds = ensure_dataset(cfg, root=tmp_path, progress=False)
    assert len(ds.experiment_ids()) == 3


def test_killed_generation_is_detected_and_a_rerun_succeeds(small, tmp_path):
    """SIGKILL a real generation after two of three experiments are on disk."""
    cfg = small(chunk_experiments=1)
    script = textwrap.dedent(f"""
        import time, motorsweep.sim as sim
        real, calls = sim.simulate, []
        def stalls(*a, **k):
            calls.append(1)
            if len(calls) == 3:
                print("STALLED", flush=True)
                time.sleep(120)
            return real(*a, **k)
        sim.simulate = stalls
        from motorsweep.data import ensure_dataset
        ensure_dataset({cfg!r}, root={str(tmp_path)!r}, progress=False)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "STALLED"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    final = dataset_path(dataset_config(cfg), tmp_path)
    (tmp,) = final.parent.glob(final.name + ".tmp-*")
    assert not final.exists() and len(list(tmp.glob("*.npy"))) == 2 and not (tmp / "manifest.json").exists()
    with pytest.raises(DatasetError, match="interrupted generation left"):
        open_dataset(final)
    with pytest.raises(DatasetError, match="temporary folder"):
        open_dataset(tmp)
    ds = ensure_dataset(cfg, root=tmp_path, progress=False)  # removes the leftover, makes it again
    assert not tmp.exists() and len(ds.experiment_ids()) == 3
    open_dataset(ds.path, verify=True)


def test_damaged_existing_dataset_is_reported_then_force_remakes_it(small, tmp_path):
    ds = ensure_dataset(small(), root=tmp_path, progress=False)
    (ds.path / "exp0000.npy").unlink()
    with pytest.raises(DatasetError, match=r"exp0000.npy is missing; delete the folder"):
        ensure_dataset(small(), root=tmp_path, progress=False)
    again = ensure_dataset(small(), root=tmp_path, progress=False, force=True)
    assert again.manifest["experiments"] == ds.manifest["experiments"]  # same bytes again


def test_manifest_records_what_made_the_data(tiny):
    m = tiny.manifest
    assert m["dataset"]["name"] == "tiny" and m["seed"] == 0 and m["kind"] == "sim"
    assert m["source"]["sim_version"] == sim.SIM_VERSION
    assert m["source"]["sim_config"] == json.loads(json.dumps(
        __import__("dataclasses").asdict(sim.sim_config(None))))
    assert [e["seed"] for e in m["experiments"]] == [experiment_seed(0, i) for i in range(8)]
    assert m["created"] and m["generator"]["wall_s"] > 0


@pytest.mark.parametrize("cfg, match", [
    (dict(duration_s=-5.0), r"dataset.duration_s=-5.0: must be a positive number"),
    (dict(n_experiments=0), r"dataset.n_experiments=0: must be at least 1"),
    (dict(sim={"motor": {"J": -0.045}}), r"dataset.sim: .*motor.J=-0.045 .*> 0"),
    (dict(sim={"motor": {"inertia": 1.0}}), r"dataset.sim: .*inertia"),
    (dict(n_experimnts=3), r"dataset.n_experimnts: Key 'n_experimnts' not in .*the keys are name, kind"),
    (dict(seed="abc"), r"dataset.seed: Value 'abc' .* could not be converted to Integer"),
    (dict(split={"train": 0.5, "val": 0.1, "test": 0.1}), r"fractions must be >= 0 and sum to 1"),
    (dict(kind="video"), r"dataset.kind='video' is not available; kinds are sim, recordings, sensor"),
])
def test_bad_configs_fail_with_one_line_naming_the_key(small, cfg, match):
    with pytest.raises(DatasetConfigError, match=match) as err:
        dataset_config(small(**cfg))
    assert "\n" not in str(err.value)


def test_unknown_dataset_name_lists_the_available_ones():
    with pytest.raises(DatasetConfigError,
                       match=r"dataset=tinny: no such dataset; did you mean dataset=tiny\? "
                             r"available: cpu, recordings, sensor, sim, tiny"):
        load_dataset_config("tinny")


def test_named_configs_have_the_documented_sizes():
    sizes = {n: load_dataset_config(n) for n in ("tiny", "cpu", "sim")}
    assert sizes["sim"].n_experiments * sizes["sim"].duration_s / 3600 == pytest.approx(100.0)
    assert 2 <= sizes["cpu"].n_experiments * sizes["cpu"].duration_s / 3600 <= 8
    assert sizes["tiny"].n_experiments * sizes["tiny"].duration_s <= 600
    assert load_dataset_config("tiny", {"n_experiments": 4}).n_experiments == 4


def test_dataset_files_list_every_key_of_their_dataclass():
    """The values live in conf/dataset/ alone (the dataclasses have no defaults): every file spells every
    key of its kind's dataclass, nested ones included, and a mapping that leaves keys out takes its
    kind's file's values."""
    import dataclasses

    from omegaconf import OmegaConf

    from motorsweep import paths
    from motorsweep.data.generate import KINDS, dataset_config

    def keys(node, typed, where):
        if dataclasses.is_dataclass(typed):
            assert set(node) == {f.name for f in dataclasses.fields(typed)}, where
            for f in dataclasses.fields(typed):
                keys(node[f.name], getattr(typed, f.name), f"{where}.{f.name}")

    for file in sorted((paths.CONF_DIR / "dataset").glob("*.yaml")):
        node = OmegaConf.to_container(OmegaConf.load(file))
        keys(node, dataset_config(node), file.name)
    for kind, entry in KINDS.items():
        assert entry.defaults == kind and dataset_config({"kind": kind}) == load_dataset_config(kind)
    assert dataset_config({"kind": "sim", "n_experiments": 2}).split == load_dataset_config("sim").split


def test_parallel_jobs_generate_a_dataset_once(small, tmp_path):
    """Sweep jobs that start together: one generates, the others wait for it and open it."""
    code = ("import sys; from motorsweep.data import ensure_dataset; "
            f"print(ensure_dataset({small()!r}, root={str(tmp_path)!r}).path)")
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    assert outs[0][0] == outs[1][0] and Path(outs[0][0].strip()).is_dir()
    assert sum("generating small" in err for _, err in outs) == 1
