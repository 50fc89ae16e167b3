"""Data integrity on the training path: damaged data stops a run before MLflow hears of it, the data's
content is part of a run's identity, one configuration trains in one process at a time, and data/ has
no import cycle. Real tiny dataset (a private copy per test), real run_job, real SQLite stores."""

from __future__ import annotations

import ast
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mlflow.tracking import MlflowClient

from conftest import REPO, compose_run
from motorsweep import config
from motorsweep.data import DatasetError
from motorsweep.locks import file_lock, lock_path
from motorsweep.signals import CHANNELS

FAST = ["dataset=tiny", "trainer=smoke", "eval.max_experiments=1", "eval.step=4", "model=ffnn_shallow",
        "window=20"]


@pytest.fixture
def own_home(home, tmp_path, monkeypatch) -> Path:
    """An output root of this test's own, holding a copy of the session's tiny dataset."""
    root = tmp_path / "home"
    shutil.copytree(home / "data", root / "data", ignore=shutil.ignore_patterns("*.lock"))
    monkeypatch.setenv("MOTORSWEEP_HOME", str(root))
    return root


def tiny_folder(root: Path) -> Path:
    (folder,) = (root / "data").glob("tiny-*")
    return folder


def all_runs(uri: str) -> list:
    client = MlflowClient(uri)
    ids = [e.experiment_id for e in client.search_experiments()]
    return client.search_runs(ids) if ids else []


def rewrite(folder: Path, file: str, change) -> None:
    """Change the array in `file` with change(x) in place and give the manifest its new sha256: what a
    regeneration with other bytes (or a tool that rewrote the manifest) leaves."""
    x = np.load(folder / file)
    change(x)
    np.save(folder / file, x)
    m = json.loads((folder / "manifest.json").read_text())
    (entry,) = [e for e in m["experiments"] if e["file"] == file]
    entry["sha256"] = hashlib.sha256((folder / file).read_bytes()).hexdigest()
    (folder / "manifest.json").write_text(json.dumps(m, indent=1))


def test_a_flipped_bit_stops_the_next_run_before_it_opens_an_mlflow_run(own_home, store):
    from motorsweep.data import open_dataset
    from motorsweep.train.job import run_job

    folder = tiny_folder(own_home)
    ds = open_dataset(folder)  # verified and recorded: the flip below must get past the record
    assert ds.verify(cached=True) == 0
    file = folder / ds.experiment(ds.experiment_ids("test")[0])["file"]
    st = file.stat()
    data = bytearray(file.read_bytes())
    data[len(data) // 2] ^= 0x10  # one bit in the middle of the samples: same size
    file.write_bytes(bytes(data))
    os.utime(file, ns=(st.st_atime_ns, st.st_mtime_ns))  # and the mtime put back
    with pytest.raises(DatasetError) as err:
        run_job(compose_run([*FAST, f"mlflow.tracking_uri={store}"]))
    msg = str(err.value)
    assert f"{file.name} does not match its sha256" in msg and str(folder) in msg and "\n" not in msg
    assert all_runs(store) == []


def test_a_nan_in_a_training_file_is_named_before_a_run_opens(own_home, store):
    from motorsweep.train.job import run_job

    folder = tiny_folder(own_home)
    m = json.loads((folder / "manifest.json").read_text())
    name = next(e["file"] for e in m["experiments"] if e["split"] == "train")

    def put_nan(x):
        x[500, CHANNELS.index("u_q")] = np.nan

    rewrite(folder, name, put_nan)  # the checksum agrees: only the value check can see it
    with pytest.raises(DatasetError, match=rf"{name} channel u_q row 500 \(t = 2.000 s\) is nan"):
        run_job(compose_run([*FAST, f"mlflow.tracking_uri={store}"]))
    assert all_runs(store) == []


def test_a_dataset_with_other_bytes_is_a_new_run_not_skipped(own_home, store):
    from motorsweep.train.job import run_job

    cfg = compose_run([*FAST, f"mlflow.tracking_uri={store}"])
    first = run_job(cfg)
    assert first["status"] == "finished"
    assert run_job(cfg)["status"] == "skipped"  # same bytes: the same run
    folder = tiny_folder(own_home)
    m = json.loads((folder / "manifest.json").read_text())
    name = next(e["file"] for e in m["experiments"] if e["split"] == "train")

    def scale(x):
        x[:, CHANNELS.index("i_d")] *= np.float32(0.5)  # inside the old range, so the values pass

    rewrite(folder, name, scale)
    second = run_job(cfg)
    assert second["status"] == "finished" and second["run_id"] != first["run_id"]
    client = MlflowClient(store)
    a, b = (client.get_run(o["run_id"]).data.tags for o in (first, second))
    assert a["motorsweep.dataset_digest"] != b["motorsweep.dataset_digest"]
    assert a["motorsweep.config_hash"] != b["motorsweep.config_hash"]


JOB = """
import json, sys
from motorsweep.train.job import run_job
out = run_job(json.loads(sys.argv[1]))
print("RESULT", json.dumps({"status": out["status"], "run_id": out["run_id"]}), flush=True)
"""


def test_one_configuration_started_twice_at_once_trains_once(own_home, store, tmp_path):
    from motorsweep import tracking
    from motorsweep.train.job import prepare

    cfg = compose_run([*FAST, f"mlflow.tracking_uri={store}"])
    # the identity run_job locks on, beside the store: the second process has another output root
    lock = lock_path(prepare(config.typed(cfg)).config_hash, tracking.lock_root(store))
    assert lock.parent.parent.parent == Path(store.removeprefix("sqlite:///")).parent
    other_home = tmp_path / "other_home"
    shutil.copytree(own_home / "data", other_home / "data", ignore=shutil.ignore_patterns("*.lock"))
    logs = [tmp_path / f"job{k}.log" for k in range(2)]
    with file_lock(lock):  # hold the job's lock: both processes must reach it and wait
        procs = [
            subprocess.Popen([sys.executable, "-c", JOB, json.dumps(cfg)], cwd=REPO,
                             env=dict(os.environ, MOTORSWEEP_HOME=str(home), PYTHONUNBUFFERED="1"),
                             stdout=open(log, "w"), stderr=subprocess.STDOUT)
            for log, home in zip(logs, (own_home, other_home), strict=True)
        ]
        deadline = time.monotonic() + 240
        while not all("waiting for" in log.read_text() for log in logs):
            assert time.monotonic() < deadline and all(p.poll() is None for p in procs), [
                log.read_text()[-2000:] for log in logs
            ]
            time.sleep(0.2)
    for p in procs:
        p.wait(timeout=300)
    texts = [log.read_text() for log in logs]
    assert [p.returncode for p in procs] == [0, 0], texts
    assert f"waiting for {lock}" in texts[0] and f"waiting for {lock}" in texts[1]
    results = [json.loads(t.split("RESULT ", 1)[1].splitlines()[0]) for t in texts]
    assert sorted(r["status"] for r in results) == ["finished", "skipped"], texts
    assert results[0]["run_id"] == results[1]["run_id"]  # the skipped one names the finished run
    runs = all_runs(store)
    assert [r.info.status for r in runs] == ["FINISHED"]


def test_file_lock_excludes_another_process_until_released(tmp_path):
    lock = tmp_path / "deep" / "x.lock"
    code = (
        "import sys, time; from motorsweep.locks import file_lock\n"
        "with file_lock(sys.argv[1], waiting=lambda m: print(m, flush=True)):\n"
        "    print('got it', time.time(), flush=True)\n"
    )
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"))
    with file_lock(lock) as held:
        assert held == lock and lock.read_text().strip() == str(os.getpid())
        proc = subprocess.Popen([sys.executable, "-c", code, str(lock)], env=env, stdout=subprocess.PIPE,
                                text=True)
        first = proc.stdout.readline()
        assert first.startswith(f"waiting for {lock} (held by pid {os.getpid()})"), first
        time.sleep(0.5)
        assert proc.poll() is None  # still waiting
        released = time.time()
    second = proc.stdout.readline()
    proc.wait(timeout=30)
    assert second.startswith("got it") and float(second.split()[2]) >= released


def _imports(file: Path) -> set[str]:
    """The motorsweep modules `file` imports, at any depth (function-level imports too)."""
    out = set()
    for node in ast.walk(ast.parse(file.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("motorsweep"):
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("motorsweep"))
    return out


def test_data_has_no_import_cycle_and_no_upward_import():
    folder = REPO / "src" / "motorsweep" / "data"
    mods = {f"motorsweep.data.{f.stem}": f for f in folder.glob("*.py") if f.stem != "__init__"}
    graph = {m: {i for i in _imports(f) if i in mods and i != m} for m, f in mods.items()}
    for m, f in mods.items():
        upward = [i for i in _imports(f) if i.split(".")[1:2] in (["train"], ["report"], ["tracking"])]
        assert not upward, (m, upward)

    def reach(start: str) -> set[str]:
        seen, todo = set(), [start]
        while todo:
            for nxt in graph[todo.pop()] - seen:
                seen.add(nxt)
                todo.append(nxt)
        return seen

    cycles = [m for m in mods if m in reach(m)]
    assert not cycles, {m: graph[m] for m in cycles}
