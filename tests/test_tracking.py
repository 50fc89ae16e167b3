"""motorsweep.tracking against real MLflow stores: a fresh SQLite file per test, a real `mlflow server`,
real subprocesses for races and killed jobs, and a real Hydra multirun of a tiny app."""

from __future__ import annotations

import os
import signal
import socket
import sqlite3
import subprocess
import sys
import textwrap
import time
import urllib.request
from pathlib import Path

import mlflow
import pytest
from mlflow import MlflowClient
from omegaconf import OmegaConf

from conftest import sqlite_store
from motorsweep import paths, tracking
from motorsweep.record import FAILURE_TAG
from motorsweep.tracking import (
    PARENT_ENV,
    PARENT_FILE,
    PARENT_TAG,
    STALE_REASON,
    RunLogger,
    SweepCallback,
    configure,
    ensure_experiment,
    flatten_config,
    parent_run_id,
    previous_runs,
)

REPO = Path(__file__).resolve().parents[1]
APP = REPO / "tests" / "apps" / "tiny_sweep.py"


@pytest.fixture(scope="module")
def shared_store(tmp_path_factory) -> str:
    # tests that need no store of their own share one
    return sqlite_store(tmp_path_factory.mktemp("shared") / "mlflow.db")


@pytest.fixture
def uri(shared_store) -> str:
    """The shared SQLite store, configured as MLflow's current one."""
    return configure(shared_store)


@pytest.fixture
def exp_id(uri, request) -> str:
    """An experiment of its own for each test, in the shared store."""
    return ensure_experiment(request.node.name)


@pytest.fixture(autouse=True)
def no_parent_env(monkeypatch):
    monkeypatch.delenv(PARENT_ENV, raising=False)


def python(code: str, **kwargs) -> subprocess.Popen:
    """Start `python -c code` (dedented) with this interpreter, stdout piped."""
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=REPO, **kwargs)


# -- store and experiment


def test_default_store_is_sqlite_under_the_root_with_artifacts_beside_it(tmp_path, monkeypatch):
    monkeypatch.setenv("MOTORSWEEP_HOME", str(tmp_path / "store"))
    db = tmp_path / "store" / "mlflow.db"
    assert configure() == paths.default_tracking_uri() == f"sqlite:///{db}" and db.exists()
    exp_id = ensure_experiment("motors")
    assert ensure_experiment("motors") == exp_id  # create-if-missing, then found
    location = MlflowClient().get_experiment(exp_id).artifact_location
    assert location == (paths.artifacts_dir() / "motors").as_uri()
    with sqlite3.connect(db) as con:  # write-ahead log: cheap commits, readers never block writers
        assert con.execute("PRAGMA journal_mode").fetchone() == ("wal",)


def test_flatten_config_dotted_keys_and_plain_values():
    cfg = OmegaConf.create({"model": {"name": "lstm", "hidden": [64, 64], "dropout": 0.1},
                            "window": 100, "alias": "${window}", "opt": {}, "none": None})
    assert flatten_config(cfg) == {"model.name": "lstm", "model.hidden": "[64, 64]", "model.dropout": "0.1",
                                   "window": "100", "alias": "100", "opt": "{}", "none": "None"}


def test_git_commit_inside_and_outside_git(monkeypatch):
    commit = tracking.git_commit()
    assert commit is None or (len(commit) == 40 and int(commit, 16) >= 0)
    monkeypatch.setenv("PATH", "")  # no git at all: None, no crash
    assert tracking.git_commit.__wrapped__() is None


# -- one run


def test_run_logger_logs_params_metrics_artifacts_and_model(exp_id, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    params = {f"p{i:03d}": i for i in range(250)}  # more than one batch of 100
    params["long"] = "x" * 7000  # over MLflow's 6000-character limit
    (tmp_path / "norm.json").write_text('{"i_d": [-1, 1]}')
    model = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.Tanh(), torch.nn.Linear(8, 1))
    with RunLogger(exp_id, "lstm-w100-i_d-s0", {"motorsweep.model": "lstm", "motorsweep.window": 100}) as run:
        run.log_params(params)
        for epoch in range(3):
            run.log_metrics({"train/loss": 1.0 / (epoch + 1), "val/loss": 2.0, "lr": 1e-3}, step=epoch)
        run.log_metrics({"test/i_d/mae": 0.25})
        run.log_artifact(tmp_path / "norm.json")
        run.log_dict({"window": 100}, "config/resolved.yaml")
        fig, ax = plt.subplots()
        ax.plot([0, 1], [1, 0])
        run.log_figure(fig, "prediction.png")
        plt.close(fig)
        assert run.log_model(model) == f"runs:/{run.run_id}/model"

    client = MlflowClient()
    got = client.get_run(run.run_id)
    assert got.info.status == "FINISHED" and got.info.run_name == "lstm-w100-i_d-s0"
    assert got.data.tags["motorsweep.model"] == "lstm" and got.data.tags["motorsweep.window"] == "100"
    assert got.data.tags["motorsweep.pid"] == str(os.getpid()) and "motorsweep.host" in got.data.tags
    assert len(got.data.params) == 251 and got.data.params["p249"] == "249"
    assert len(got.data.params["long"]) == 6000 and got.data.params["long"].endswith("...[truncated]")
    assert got.data.metrics == {"train/loss": pytest.approx(1 / 3), "val/loss": 2.0, "lr": 1e-3,
                                "test/i_d/mae": 0.25}
    assert [m.step for m in client.get_metric_history(run.run_id, "train/loss")] == [0, 1, 2]
    history = tracking.metric_history(run.run_id, "train/loss")
    assert history == [(0, 1.0), (1, 0.5), (2, pytest.approx(1 / 3))]
    assert {a.path for a in client.list_artifacts(run.run_id)} >= {"norm.json", "config", "prediction.png"}
    assert tracking.download(run.run_id, "norm.json", tmp_path / "dl").read_text() == '{"i_d": [-1, 1]}'
    x = torch.randn(5, 3)
    torch.testing.assert_close(tracking.load_model(run.run_id)(x), model(x))


def test_exception_marks_run_failed_with_reason_and_reraises(exp_id):
    with pytest.raises(ValueError, match="boom"):
        with RunLogger(exp_id, "bad", {}) as run:
            raise ValueError("boom at epoch 3\nsecond line is not kept")
    got = MlflowClient().get_run(run.run_id)
    assert got.info.status == "FAILED"
    assert got.data.tags[FAILURE_TAG] == "ValueError: boom at epoch 3"


def test_fail_ends_run_failed_and_exit_keeps_it(exp_id):
    with RunLogger(exp_id, "nan", {}) as run:
        run.fail("non-finite loss at epoch 2")
    got = MlflowClient().get_run(run.run_id)
    assert got.info.status == "FAILED" and got.data.tags[FAILURE_TAG] == "non-finite loss at epoch 2"


def test_child_runs_nest_under_a_parent_and_read_back(exp_id):
    with RunLogger(exp_id, "sweep", {"motorsweep.kind": "parent"}) as parent:
        for w in (5, 10):
            with RunLogger(exp_id, f"w{w}", {"motorsweep.window": w}, parent_run_id=parent.run_id) as child:
                child.log_metrics({"test/i_d/mae": w / 100})
    children = MlflowClient().search_runs([exp_id], f"tags.`{PARENT_TAG}` = '{parent.run_id}'")
    assert sorted(r.info.run_name for r in children) == ["w10", "w5"]
    rows = tracking.runs_frame(exp_id, parent_run_id=parent.run_id)
    assert sorted((r["run_name"], r["metrics"]["test/i_d/mae"]) for r in rows) == [("w10", 0.1),
                                                                                    ("w5", 0.05)]
    assert len(tracking.runs_frame(exp_id)) == 2
    assert len(tracking.runs_frame(exp_id, include_parents=True)) == 3
    only_w5 = tracking.runs_frame(exp_id, filter_string="tags.`motorsweep.window` = '5'")
    assert [r["run_name"] for r in only_w5] == ["w5"]


def test_runs_frame_sqlite_read_equals_search_runs(exp_id):
    # The direct SQLite read must give exactly what search_runs gives: names, status, times, tags, params,
    # latest metrics (NaN included), order, parents, filters; a deleted run is left out by both.
    with RunLogger(exp_id, "sweep", {"motorsweep.kind": "parent", "motorsweep.sweep": "s"}) as parent:
        for w in (5, 10, 20):
            with RunLogger(exp_id, f"w{w}", {"motorsweep.window": str(w), "motorsweep.sweep": "s"},
                           parent_run_id=parent.run_id) as child:
                child.log_params({"model.name": "lstm", "window": w})
                for step in range(3):
                    child.log_metrics({"val/loss": 1.0 / (step + 1), "test/i_d/mae": w / 100}, step=step)
                child.log_metrics({"odd": float("nan")})
    with pytest.raises(RuntimeError), RunLogger(exp_id, "broken", {"motorsweep.sweep": "s"}):
        raise RuntimeError("boom")
    with RunLogger(exp_id, "gone") as gone:
        pass
    MlflowClient().delete_run(gone.run_id)

    def same(**kwargs) -> list[dict]:
        direct = tracking.runs_frame(exp_id, **kwargs)
        searched = tracking.runs_frame(exp_id, direct=False, **kwargs)
        assert repr(direct) == repr(searched), kwargs  # repr: NaN == NaN, and the key order counts
        return direct

    assert len(same()) == 4 and len(same(include_parents=True)) == 5
    assert [r["run_name"] for r in same(parent_run_id=parent.run_id)] == ["w20", "w10", "w5"]
    assert len(same(filter_string="tags.`motorsweep.window` = '5' and tags.`motorsweep.sweep` = 's'")) == 1
    assert len(same(filter_string="tags.`motorsweep.window` != '5'")) == 2  # not a tag equality: search_runs
    assert same(parent_run_id=parent.run_id)[0]["params"] == {"model.name": "lstm", "window": "20"}
    name = MlflowClient().get_experiment(exp_id).name
    by_name = tracking.runs_frame(name, tracking_uri=mlflow.get_tracking_uri())
    assert repr(by_name) == repr(same())  # by name, and with the store named rather than current


# -- resume


def test_previous_runs_finds_finished_and_fails_runs_of_dead_processes(uri, exp_id):
    assert previous_runs(exp_id, "h1") is None
    # A job that opens a run of hash h1 and is killed mid-run.
    proc = python(f"""
        import time
        from motorsweep.tracking import RunLogger, configure
        configure({uri!r})
        with RunLogger({exp_id!r}, "killed", {{"motorsweep.config_hash": "h1"}}) as run:
            print(run.run_id, flush=True)
            time.sleep(120)
        """)
    killed_id = proc.stdout.readline().strip()
    assert killed_id, proc.stderr.read()
    client = MlflowClient()
    assert previous_runs(exp_id, "h1") is None  # alive: left alone, not finished
    assert client.get_run(killed_id).info.status == "RUNNING"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    proc.stdout.close()
    proc.stderr.close()
    with RunLogger(exp_id, "other hash", {"motorsweep.config_hash": "h2"}):
        pass
    assert previous_runs(exp_id, "h1") is None
    killed = client.get_run(killed_id)
    assert killed.info.status == "FAILED" and killed.data.tags[FAILURE_TAG] == STALE_REASON
    with RunLogger(exp_id, "done", {"motorsweep.config_hash": "h1"}) as done:
        pass
    assert previous_runs(exp_id, "h1").info.run_id == done.run_id


def test_running_run_from_another_host_is_stale_only_after_the_timeout(exp_id):
    run = RunLogger(exp_id, "elsewhere", {"motorsweep.config_hash": "h3", "motorsweep.host": "node-17"})
    run.__enter__()  # left RUNNING, as by a job on another machine
    assert previous_runs(exp_id, "h3") is None
    assert MlflowClient().get_run(run.run_id).info.status == "RUNNING"  # fresh: may still be running
    assert previous_runs(exp_id, "h3", stale_after_s=0.0) is None
    assert MlflowClient().get_run(run.run_id).info.status == "FAILED"


def _race_job(store: str, start, errors) -> None:
    """One job of the race test: set up tracking on `store` and log a short run."""
    try:
        start.wait(60)  # all processes touch the fresh file at the same moment
        configure(store)
        exp_id = ensure_experiment("race")
        with RunLogger(exp_id, f"job{os.getpid()}", {"motorsweep.config_hash": str(os.getpid())}) as run:
            run.log_params({f"p{i}": i for i in range(40)})
            for epoch in range(5):
                run.log_metrics({"train/loss": 1.0, "val/loss": 2.0}, step=epoch)
    except BaseException as exc:
        errors.put(f"{os.getpid()}: {type(exc).__name__}: {exc}")
        raise


def test_parallel_processes_on_a_fresh_sqlite_file_never_race(tmp_path):
    # Forked, not spawned: the race is in the store's first touch, not in imports (saves ~10 s of CPU).
    import multiprocessing

    store = f"sqlite:///{tmp_path / 'fresh' / 'mlflow.db'}"  # not created yet: every process races on it
    ctx = multiprocessing.get_context("fork")
    start, errors = ctx.Barrier(4), ctx.Queue()
    procs = [ctx.Process(target=_race_job, args=(store, start, errors)) for _ in range(4)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    failures = [errors.get() for _ in range(errors.qsize())]
    assert [p.exitcode for p in procs] == [0, 0, 0, 0], failures
    client = MlflowClient(store)
    runs = client.search_runs([client.get_experiment_by_name("race").experiment_id])
    assert len(runs) == 4 and {r.info.status for r in runs} == {"FINISHED"}


# -- a real tracking server


@pytest.fixture
def server(tmp_path):
    """`mlflow server` on a free 127.0.0.1 port with its own SQLite store and artifact folder."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cmd = [str(Path(sys.executable).with_name("mlflow")), "server", "--host", "127.0.0.1",
           "--port", str(port), "--workers", "1",
           "--backend-store-uri", sqlite_store(tmp_path / "server.db"),
           "--artifacts-destination", str(tmp_path / "server_artifacts")]
    log = open(tmp_path / "server.log", "w")
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 90
        while True:
            try:
                with urllib.request.urlopen(url + "/health", timeout=2) as r:
                    if r.status == 200:
                        break
            except OSError:
                pass
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"mlflow server did not start:\n{(tmp_path / 'server.log').read_text()}")
            time.sleep(0.3)
        yield url
    finally:
        os.killpg(proc.pid, signal.SIGTERM)  # the server's own process group (it forks workers)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        log.close()


def test_logging_to_a_real_mlflow_server(server, tmp_path):
    import torch

    assert configure(server) == server
    exp_id = ensure_experiment("served")
    (tmp_path / "note.txt").write_text("hello")
    model = torch.nn.Linear(3, 1)
    with RunLogger(exp_id, "remote", {"motorsweep.model": "ffnn"}) as run:
        run.log_params({"window": 50, "model.name": "ffnn"})
        run.log_metrics({"train/loss": 0.5}, step=1)
        run.log_artifact(tmp_path / "note.txt", "notes")
        run.log_model(model)
    client = MlflowClient(server)
    got = client.get_run(run.run_id)
    assert got.info.status == "FINISHED" and got.data.params == {"window": "50", "model.name": "ffnn"}
    assert got.data.metrics == {"train/loss": 0.5}
    assert tracking.download(run.run_id, "notes/note.txt", tmp_path / "dl").read_text() == "hello"
    x = torch.randn(4, 3)
    torch.testing.assert_close(tracking.load_model(run.run_id)(x), model(x))
    assert not (tmp_path / "store").exists()  # nothing written to a local store on the side


# -- the sweep callback


def sweep_config(sweep_dir: Path):
    return OmegaConf.create({"hydra": {"sweep": {"dir": str(sweep_dir)},
                                       "overrides": {"task": ["model=lstm", "window=5,10"]}}})


def test_sweep_callback_creates_parent_before_jobs_and_closes_it(tmp_path, shared_store):
    store = shared_store
    sweep_dir = tmp_path / "sweep"
    callback = SweepCallback(tracking_uri=store, experiment="swept", sweep_name="table2")
    callback.on_multirun_start(sweep_config(sweep_dir))
    parent = (sweep_dir / PARENT_FILE).read_text().strip()
    assert os.environ[PARENT_ENV] == parent == parent_run_id(sweep_dir)
    client = MlflowClient(store)
    run = client.get_run(parent)
    assert run.info.status == "RUNNING" and run.info.run_name == "sweep table2"
    assert run.data.tags["motorsweep.kind"] == "parent" and run.data.tags["motorsweep.sweep"] == "table2"
    assert run.data.params["overrides"] == "model=lstm window=5,10"
    exp_id = run.info.experiment_id
    with RunLogger(exp_id, "w5", {}, parent_run_id(sweep_dir)):
        pass
    with pytest.raises(RuntimeError):
        with RunLogger(exp_id, "w10", {}, parent_run_id(sweep_dir)):
            raise RuntimeError("diverged")
    callback.on_multirun_end(sweep_config(sweep_dir))
    run = client.get_run(parent)
    assert run.info.status == "FINISHED"
    assert run.data.tags["motorsweep.children.finished"] == "1"
    assert run.data.tags["motorsweep.children.failed"] == "1"
    assert PARENT_ENV not in os.environ and parent_run_id(sweep_dir) == parent  # the file still says it
    assert parent_run_id(tmp_path / "elsewhere") is None and parent_run_id(None) is None

    # The same sweep run again into its folder (to finish it) reopens that parent.
    again = SweepCallback(tracking_uri=store, experiment="swept")
    again.on_multirun_start(sweep_config(sweep_dir))
    assert again.run_id == parent and client.get_run(parent).info.status == "RUNNING"
    with RunLogger(exp_id, "w10", {}, parent_run_id(sweep_dir)):
        pass
    again.on_multirun_end(sweep_config(sweep_dir))
    run = client.get_run(parent)
    assert run.info.status == "FINISHED" and run.data.tags["motorsweep.attempts"] == "2"
    assert run.data.tags["motorsweep.children.finished"] == "2"


def test_sweep_parent_is_named_after_the_sweep_and_a_rerun_reuses_it(tmp_path, shared_store):
    client = MlflowClient(shared_store)

    def sweep(folder: str, name: str | None, task: list[str]) -> str:
        cfg = OmegaConf.create({"sweep": name, "hydra": {"sweep": {"dir": str(tmp_path / folder)},
                                                         "overrides": {"task": task}}})
        callback = SweepCallback(tracking_uri=shared_store, experiment="named")
        callback.on_multirun_start(cfg)
        assert os.environ["MOTORSWEEP_SWEEP"] == (name or " ".join(task))  # the jobs' sweep tag
        callback.on_multirun_end(cfg)
        return parent_run_id(tmp_path / folder)

    first = sweep("a", "demo", ["sweep=demo"])
    run = client.get_run(first)
    assert run.info.run_name == "sweep demo" and run.data.tags["motorsweep.sweep"] == "demo"
    # Run again (a new Hydra sweep folder, every job skipped): the same parent, not a new empty one.
    assert sweep("b", "demo", ["sweep=demo"]) == first
    assert client.get_run(first).data.tags["motorsweep.attempts"] == "2"
    # Other overrides are another sweep; without a sweep file its name is the command line's overrides.
    other = sweep("c", None, ["model=lstm", "window=5,10"])
    assert other != first and client.get_run(other).info.run_name == "sweep model=lstm window=5,10"
    assert client.get_run(other).data.tags["motorsweep.sweep"] == "model=lstm window=5,10"
    assert "MOTORSWEEP_SWEEP" not in os.environ


def test_sweep_callback_stops_the_sweep_when_the_store_is_unreachable(tmp_path, capsys):
    callback = SweepCallback(tracking_uri="http://127.0.0.1:1", experiment="swept")
    with pytest.raises(SystemExit) as stop:
        callback.on_multirun_start(sweep_config(tmp_path / "sweep"))
    assert stop.value.code == 2
    assert "not reachable" in capsys.readouterr().err
    assert not (tmp_path / "sweep" / PARENT_FILE).exists() and PARENT_ENV not in os.environ


def run_app(tmp_path: Path, *overrides: str) -> subprocess.CompletedProcess:
    """`python tests/apps/tiny_sweep.py -m OVERRIDES` in a subprocess, no parent run id inherited."""
    env = {k: v for k, v in os.environ.items() if k != PARENT_ENV}
    return subprocess.run([sys.executable, str(APP), "-m", *overrides], capture_output=True, text=True,
                          cwd=tmp_path, env=env, timeout=120)


def test_real_hydra_multirun_gets_one_parent_and_child_runs(tmp_path):
    store = sqlite_store(tmp_path / "mlflow.db")
    sweep_dir = tmp_path / "sweep"
    proc = run_app(tmp_path, "x=1,2,3", f"tracking_uri={store}", f"hydra.sweep.dir={sweep_dir}")
    assert proc.returncode == 0, proc.stderr
    configure(store)
    parent = (sweep_dir / PARENT_FILE).read_text().strip()
    rows = tracking.runs_frame("tiny", include_parents=True)
    assert len(rows) == 4
    (top,) = [r for r in rows if r["run_id"] == parent]
    assert top["status"] == "FINISHED" and top["tags"]["motorsweep.children.finished"] == "3"
    children = [r for r in rows if r["parent_run_id"] == parent]
    assert sorted((r["run_name"], r["status"], r["metrics"]["y"]) for r in children) == [
        ("x=1", "FINISHED", 1.0), ("x=2", "FINISHED", 4.0), ("x=3", "FINISHED", 9.0)]

    # An unreachable store stops a real sweep before its first job (Hydra only warns on Exception).
    bad = run_app(tmp_path, "x=1,2", "tracking_uri=http://127.0.0.1:1", f"hydra.sweep.dir={tmp_path / 'bad'}")
    assert bad.returncode == 2 and "no job was started" in bad.stderr, bad.stderr
    assert not list(tmp_path.glob("bad/*/.hydra"))  # no job folder


@pytest.mark.slow
def test_parallel_joblib_jobs_find_the_parent_the_callback_made(tmp_path):
    # loky workers start after the callback: they inherit MOTORSWEEP_PARENT_RUN_ID and a ready store.
    store = sqlite_store(tmp_path / "mlflow.db")
    sweep_dir = tmp_path / "sweep"
    proc = run_app(tmp_path, "x=1,2,3,4", f"tracking_uri={store}", f"hydra.sweep.dir={sweep_dir}",
                   "hydra/launcher=joblib", "hydra.launcher.n_jobs=2")
    assert proc.returncode == 0, proc.stderr
    configure(store)
    parent = (sweep_dir / PARENT_FILE).read_text().strip()
    rows = tracking.runs_frame("tiny", parent_run_id=parent)
    assert sorted((r["run_name"], r["status"]) for r in rows) == [(f"x={x}", "FINISHED")
                                                                   for x in (1, 2, 3, 4)]
    assert MlflowClient().get_run(parent).info.status == "FINISHED"


def test_real_hydra_multirun_with_a_raising_job_closes_parent_failed(tmp_path):
    store = sqlite_store(tmp_path / "mlflow.db")
    sweep_dir = tmp_path / "sweep"
    proc = run_app(tmp_path, "x=1,2", "fail_on=1", f"tracking_uri={store}", f"hydra.sweep.dir={sweep_dir}")
    assert proc.returncode == 1 and "failed on purpose" in proc.stderr  # Hydra re-raises after the batch
    configure(store)
    parent = (sweep_dir / PARENT_FILE).read_text().strip()
    rows = {r["run_name"]: r for r in tracking.runs_frame("tiny", include_parents=True)}
    assert rows["x=1"]["status"] == "FAILED" and rows["x=2"]["status"] == "FINISHED"
    assert rows["x=1"]["tags"][FAILURE_TAG] == "RuntimeError: job x=1 failed on purpose"
    top = rows["sweep tiny"]
    assert top["run_id"] == parent and top["status"] == "FAILED"
    # Hydra re-raises the job's error after the batch; the list of failed jobs still comes last.
    listing = "1 of 2 jobs failed:\n  x=1: RuntimeError: job x=1 failed on purpose"
    assert top["tags"][FAILURE_TAG] == listing
    assert proc.stderr.rstrip().endswith(listing), proc.stderr[-2000:]
