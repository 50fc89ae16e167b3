"""The runner end to end: real Hydra (compose and multirun), real MLflow stores, tiny real training."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from mlflow.tracking import MlflowClient

from conftest import REPO, compose_run, run_cli, sqlite_store
from motorsweep import config, paths
from motorsweep.models import MODELS, build_model, family, min_window

FAST = ["dataset=tiny", "trainer=smoke", "eval.max_experiments=1", "eval.step=4"]


def child_runs(uri: str, experiment: str = "motorsweep") -> list:
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name(experiment)
    runs = client.search_runs([exp.experiment_id], max_results=1000)
    return [r for r in runs if r.data.tags.get("motorsweep.kind") != "parent"]


def statuses(runs) -> dict:
    out: dict[str, list[str]] = {}
    for r in runs:
        out.setdefault(r.info.run_name, []).append(r.info.status)
    return out


def test_every_model_config_composes_and_builds():
    for key in MODELS:
        cfg = compose_run([f"model={key}"])
        assert cfg["model"]["name"] == key
        w = max(cfg["window"], min_window(cfg["model"]))
        build_model(cfg["model"], w, 3, 1)


@pytest.mark.parametrize(
    "model,window",
    [
        ("ffnn_shallow", 20),
        ("rnn_shallow", 30),
        ("lstm_shallow", 30),
        ("cnn_shallow", 60),
        ("encdec_diag_birnn_skip", 40),
    ],
)
def test_one_short_training_run_per_family(home, store, model, window):
    from motorsweep.record import load_run_model
    from motorsweep.train.job import run_job

    cfg = compose_run(
        [
            f"model={model}",
            f"window={window}",
            f"mlflow.tracking_uri={store}",
            *FAST,
            "eval.step=1",
            "eval.sc_stride=50",
        ]
    )
    out = run_job(cfg)
    assert out["status"] == "finished", out
    run = MlflowClient(store).get_run(out["run_id"])
    assert run.info.status == "FINISHED"
    tags = run.data.tags
    assert tags["motorsweep.family"] == family(model) and tags["motorsweep.window"] == str(window)
    assert len(tags["motorsweep.config_hash"]) == 16
    for split in ("val", "test"):
        for metric in ("mae", "rmse", "smape", "r2"):
            assert f"{split}/i_d/{metric}" in run.data.metrics
    assert 0 <= run.data.metrics["test/i_d/smape"] <= 100
    history = MlflowClient(store).get_metric_history(out["run_id"], "val/loss")
    assert [m.step for m in history] == list(range(1, len(history) + 1))
    artifacts = {a.path for a in MlflowClient(store).list_artifacts(out["run_id"], "eval")}
    assert "eval/prediction_test.png" in artifacts and "eval/sc_smape_test.npz" in artifacts
    # the logged weights reproduce the model
    model_back, normaliser, spec = load_run_model(out["run_id"])
    assert spec["window"] == window and sum(p.numel() for p in model_back.parameters()) == int(
        run.data.metrics["n_params"]
    )


def test_same_config_and_seed_give_same_numbers(home, store, tmp_path):
    from motorsweep.train.job import run_job

    base = ["model=ffnn_shallow", "window=20", *FAST]
    a = run_job(compose_run([*base, f"mlflow.tracking_uri={store}"]))
    b = run_job(compose_run([*base, f"mlflow.tracking_uri={sqlite_store(tmp_path / 'other.db')}"]))
    assert a["metrics"] == b["metrics"]
    again = run_job(compose_run([*base, f"mlflow.tracking_uri={store}"]))
    assert again["status"] == "skipped" and again["run_id"] == a["run_id"]


def _sweep_args(store: str) -> list[str]:
    return [
        "-m",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=2",
        "model=ffnn_shallow,rnn_shallow",
        "window=20,30",
        f"mlflow.tracking_uri={store}",
        *FAST,
    ]


# the second attempt repeats the first on a fresh file (the table-creation race): slow, 22 s
@pytest.mark.parametrize("attempt", [0, pytest.param(1, marks=pytest.mark.slow)])
def test_joblib_multirun_logs_four_children_under_one_parent_then_skips(home, tmp_path, attempt):
    store = f"sqlite:///{tmp_path / 'fresh.db'}"  # fresh file each time: the table-creation race
    run_cli(_sweep_args(store), home)
    client = MlflowClient(store)
    exp = client.get_experiment_by_name("motorsweep")
    runs = client.search_runs([exp.experiment_id])
    parents = [r for r in runs if r.data.tags.get("motorsweep.kind") == "parent"]
    children = [r for r in runs if r.data.tags.get("motorsweep.kind") != "parent"]
    assert len(parents) == 1 and len(children) == 4
    assert all(r.info.status == "FINISHED" for r in children)
    assert {r.data.tags["mlflow.parentRunId"] for r in children} == {parents[0].info.run_id}
    assert len({r.data.tags["motorsweep.config_hash"] for r in children}) == 4
    # no sweep file: the parent is named after the command line's overrides, and its jobs tagged so
    name = parents[0].data.tags["motorsweep.sweep"]
    assert "model=ffnn_shallow,rnn_shallow" in name and parents[0].info.run_name == f"sweep {name}"
    assert {r.data.tags["motorsweep.sweep"] for r in children} == {name}
    if attempt == 0:
        again = run_cli(_sweep_args(store), home)
        assert (again.stdout + again.stderr).count("skip ") == 4
        assert len(child_runs(store)) == 4
        runs = client.search_runs([exp.experiment_id])
        parents = [r for r in runs if r.data.tags.get("motorsweep.kind") == "parent"]
        assert len(parents) == 1 and parents[0].data.tags["motorsweep.attempts"] == "2"  # no empty parent


@pytest.mark.slow  # 33 s on 2 cores: a sweep killed mid-run, then run again to the end
def test_killed_sweep_restarts_and_finishes_each_config_once(home, store, tmp_path):
    args = [
        "-m",
        "model=ffnn_shallow",
        "window=20,30,40",
        f"mlflow.tracking_uri={store}",
        *FAST,
        "trainer.epochs=25",
        "trainer.patience=100",
    ]
    env = dict(os.environ, MOTORSWEEP_HOME=str(home))
    # Create the store's tables first: this test's own polling client would otherwise race the sweep's
    # callback in MLflow's schema migration on the fresh file (the callback serialises only motorsweep).
    from motorsweep import tracking

    tracking.configure(store)
    log = tmp_path / "first_attempt.log"
    with open(log, "w") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "motorsweep", *args],
            cwd=REPO,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    deadline = time.time() + 240
    try:
        while time.time() < deadline:
            time.sleep(0.5)
            if proc.poll() is not None:
                pytest.fail(f"the sweep ended before it could be interrupted:\n{log.read_text()[-4000:]}")
            try:
                s = [r.info.status for r in child_runs(store)]
            except Exception:  # store or experiment not created yet
                continue
            if s.count("FINISHED") >= 1 and "RUNNING" in s:
                break
        else:
            pytest.fail(f"no run was seen running in time:\n{log.read_text()[-4000:]}")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    run_cli(args, home)
    by_name = statuses(child_runs(store))
    assert set(by_name) == {f"ffnn_shallow-w{w}-i_d-tv_mse-s0" for w in (20, 30, 40)}
    for name, st in by_name.items():
        assert st.count("FINISHED") == 1, (name, st)
        assert set(st) <= {"FINISHED", "FAILED"}
    assert sum(st.count("FAILED") for st in by_name.values()) == 1  # the killed one, marked on restart


def test_nan_loss_fails_that_run_and_the_sweep_goes_on(home, store):
    proc = run_cli(
        [
            "-m",
            "model=ffnn_shallow",
            "window=20",
            "debug.nan_at_step=3,null",
            f"mlflow.tracking_uri={store}",
            *FAST,
        ],
        home,
        check=False,
    )
    assert proc.returncode == 1, proc.stderr[-3000:]  # the sweep went on, and says it had a failure
    runs = child_runs(store)
    assert sorted(r.info.status for r in runs) == ["FAILED", "FINISHED"]
    failed = next(r for r in runs if r.info.status == "FAILED")
    assert "non-finite loss" in failed.data.tags["motorsweep.failure"]
    # the sweep ends by naming the failed job (the override that differs) and why
    listing = "1 of 2 jobs failed:\n  debug.nan_at_step=3: training loss is nan"
    assert listing in proc.stderr, proc.stderr[-3000:]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow  # 30 s: a training sweep against a real server (test_tracking talks to one by default)
def test_logs_to_a_real_mlflow_server(home, tmp_path):
    port = _free_port()
    server = subprocess.Popen(
        [
            str(Path(sys.executable).parent / "mlflow"),
            "server",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--backend-store-uri",
            sqlite_store(tmp_path / "server.db"),
            "--artifacts-destination",
            str(tmp_path / "server_artifacts"),
            "--workers",
            "1",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    uri = f"http://127.0.0.1:{port}"
    try:
        for _ in range(120):
            try:
                urllib.request.urlopen(f"{uri}/health", timeout=1)
                break
            except OSError:
                time.sleep(0.5)
        else:
            pytest.fail("mlflow server did not start")
        run_cli(["model=ffnn_shallow", "window=20", f"mlflow.tracking_uri={uri}", *FAST], home)
        runs = child_runs(uri)
        assert len(runs) == 1 and runs[0].info.status == "FINISHED"
        assert "test/i_d/mae" in runs[0].data.metrics
        # MLflow resolves the run's logged model (listed under "model/" too) through the process-wide
        # tracking URI, not the client's: point it at the server first
        import mlflow
        import mlflow.pytorch

        previous = mlflow.get_tracking_uri()
        mlflow.set_tracking_uri(uri)
        try:
            assert {a.path for a in MlflowClient(uri).list_artifacts(runs[0].info.run_id, "model")} >= {
                "model/state_dict.pt",
                "model/spec.json",
                "model/MLmodel",
            }
            assert mlflow.pytorch.load_model(f"runs:/{runs[0].info.run_id}/model").key == "ffnn_shallow"
        finally:
            mlflow.set_tracking_uri(previous)
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)


@pytest.mark.parametrize(
    "override,message",
    [
        ("model=nope", "encdec_diag_birnn_skip"),  # Hydra lists the available models
        ("window=abc", "window"),
        ("trainer.lrr=0.1", "lrr"),
        ("target=speed", "target='speed'"),
        ("model.hiden_size=3", "hiden_size"),
    ],
)
def test_bad_overrides_give_clear_errors(home, store, override, message):
    proc = run_cli([override, f"mlflow.tracking_uri={store}", *FAST], home, check=False)
    assert proc.returncode != 0
    assert message in proc.stderr + proc.stdout


@pytest.mark.slow  # 31 s; test_launcher's local_submitit sweep covers the path by default
def test_submitit_launcher_path_runs_jobs_under_one_parent(home, store):
    # submitit_local: the same code path as submitit_slurm, with jobs as local processes
    run_cli(
        [
            "-m",
            "hydra/launcher=local_submitit",
            "model=ffnn_shallow",
            "window=20,30",
            f"mlflow.tracking_uri={store}",
            *FAST,
        ],
        home,
    )
    client = MlflowClient(store)
    exp = client.get_experiment_by_name("motorsweep")
    runs = client.search_runs([exp.experiment_id])
    parents = [r for r in runs if r.data.tags.get("motorsweep.kind") == "parent"]
    children = [r for r in runs if r.data.tags.get("motorsweep.kind") != "parent"]
    assert len(parents) == 1 and sorted(r.info.status for r in children) == ["FINISHED", "FINISHED"]
    assert {r.data.tags["mlflow.parentRunId"] for r in children} == {parents[0].info.run_id}


def test_sweep_files_compose_and_command_line_overrides_win():
    config.register()
    with initialize_config_dir(config_dir=str(paths.CONF_DIR), version_base="1.3"):
        for name in ("benchmarks", "encdec", "loss", "demo"):
            cfg = compose("config", overrides=[f"sweep={name}"], return_hydra_config=True)
            assert cfg.sweep == name and cfg.hydra.mode.name == "MULTIRUN"
            assert set(cfg.hydra.sweeper.params) >= {"window", "target", "seed"}
        cfg = compose("config", overrides=["sweep=benchmarks", "dataset=sim", "trainer=paper"])
        assert cfg.dataset.name == "sim" and cfg.trainer.epochs == 100


def test_the_output_root_is_one_node_that_shapes_no_result(tmp_path, monkeypatch):
    monkeypatch.setenv("MOTORSWEEP_HOME", str(tmp_path))
    config.register()
    with initialize_config_dir(config_dir=str(paths.CONF_DIR), version_base="1.3"):
        cfg = compose("config", return_hydra_config=True)
        plain = config.resolved(compose("config"))
    assert cfg.paths.root == str(paths.home()) == str(tmp_path)
    assert str(cfg.hydra.run.dir).startswith(f"{tmp_path}/outputs/")
    assert str(cfg.hydra.sweep.dir).startswith(f"{tmp_path}/multirun/")
    assert config.config_hash(plain) == config.config_hash({**plain, "paths": {"root": "/elsewhere"}})


def test_a_window_the_model_does_not_accept_is_not_applicable_in_a_sweep(home, store):
    from motorsweep.train.job import run_job

    cfg = compose_run(["model=cnn_shallow", "window=5", f"mlflow.tracking_uri={store}", *FAST])
    with pytest.raises(ValueError, match="cnn_shallow needs window >= "):
        run_job(cfg)
    cfg["skip_unsupported_window"] = True
    assert run_job(cfg)["status"] == "not_applicable"


def test_retraining_the_source_model_makes_the_finetune_run_again(home, store):
    from motorsweep.train.job import run_job

    base = ["model=ffnn_shallow", "window=20", f"mlflow.tracking_uri={store}", *FAST]
    tune = [*base, "init_from=dataset:tiny", "trainer.lr=1e-4"]
    client = MlflowClient(store)
    source = run_job(compose_run(base))["run_id"]
    first = run_job(compose_run(tune))
    tags = client.get_run(first["run_id"]).data.tags
    assert first["status"] == "finished"
    assert tags["motorsweep.init_from"] == source and tags["motorsweep.init_from_ref"] == "dataset:tiny"
    assert run_job(compose_run(tune))["status"] == "skipped"

    retrained = run_job(compose_run([*base, "force=true"]))["run_id"]
    assert retrained != source
    again = run_job(compose_run(tune))  # same config, new source: a new run, not "skipped as finished"
    assert again["status"] == "finished"
    new_tags = client.get_run(again["run_id"]).data.tags
    assert new_tags["motorsweep.init_from"] == retrained
    assert new_tags["motorsweep.config_hash"] != tags["motorsweep.config_hash"]

    scored = run_job(compose_run([*base, "mode=evaluate", "init_from=dataset:tiny"]))
    ev = client.get_run(scored["run_id"]).data.tags
    assert ev["motorsweep.init_from"] == retrained and ev["motorsweep.precision"] == "fp32"
    settings = json.loads(ev["motorsweep.settings"])
    assert settings["precision"] == "cpu/fp32" and settings["eval.step"] == 4
    assert not any(k.startswith("trainer.") for k in settings)  # scoring trains nothing


def test_scoring_a_run_as_another_target_model_or_window_stops_before_a_run_opens(home, store):
    from motorsweep.config import ConfigError
    from motorsweep.train.job import run_job

    base = ["model=ffnn_shallow", "window=20", f"mlflow.tracking_uri={store}", *FAST]
    source = run_job(compose_run([*base, "target=i_q"]))["run_id"]
    client = MlflowClient(store)
    before = len(client.search_runs([client.get_experiment_by_name("motorsweep").experiment_id]))
    for wrong, fix in (("target=i_d", "set target=i_q"), ("window=25", "set window=20")):
        cfg = compose_run([*base, "target=i_q", "mode=evaluate", f"init_from={source}", wrong])
        want = f"init_from={source} is a run of ffnn_shallow at window 20 for target i_q; this run asks for "
        with pytest.raises(ConfigError, match=f"{want}{wrong}: {fix}"):
            run_job(cfg)
    # fine-tuning may move to another target, but not to another number of outputs
    with pytest.raises(ConfigError, match="this run asks for target=all: set target=i_q"):
        run_job(compose_run([*base, "target=all", f"init_from={source}"]))
    out = run_cli(["model=ffnn_shallow", "window=20", f"mlflow.tracking_uri={store}", *FAST, "mode=evaluate",
                   f"init_from={source}"], home, check=False)
    assert out.returncode == 2 and "this run asks for target=i_d: set target=i_q" in out.stderr
    assert "Traceback" not in out.stderr + out.stdout
    assert len(client.search_runs([client.get_experiment_by_name("motorsweep").experiment_id])) == before


def test_device_and_precision_are_tags_and_part_of_the_identity(home, store):
    from motorsweep.train.job import run_job

    cfg = compose_run(["model=ffnn_shallow", "window=20", f"mlflow.tracking_uri={store}", *FAST])
    out = run_job(cfg)
    tags = MlflowClient(store).get_run(out["run_id"]).data.tags
    assert (tags["motorsweep.device"], tags["motorsweep.precision"]) == ("cpu", "fp32")
    settings = json.loads(tags["motorsweep.settings"])
    assert settings["precision"] == "cpu/fp32" and settings["trainer.lr"] == 3e-3
    assert settings["eval.margin"] == 100 and "model.name" not in settings and "seed" not in settings
    here = {"init_from": None, "device": "cpu", "precision": "fp32",
            "dataset_digest": tags["motorsweep.dataset_digest"]}
    assert config.config_hash(cfg, here) == tags["motorsweep.config_hash"]
    assert (
        config.config_hash(cfg, {**here, "device": "cuda", "precision": "bf16"})
        != tags["motorsweep.config_hash"]
    )
    assert config.config_hash(cfg, {**here, "device": "cuda"}) != tags["motorsweep.config_hash"]


def test_cpu_bf16_is_asked_for_and_is_its_own_identity(home, store):
    from motorsweep.models.isa import cpu_bf16_native
    from motorsweep.train.job import run_job

    base = ["model=encdec_shallow", "window=30", f"mlflow.tracking_uri={store}", *FAST]
    fp32, bf16 = compose_run(base), compose_run([*base, "trainer.cpu_amp=true"])
    # the flag alone is no identity: the precision it resolves to is (float32 on a CPU without bf16)
    here = {"init_from": None, "device": "cpu", "precision": "fp32", "dataset_digest": "d"}
    assert config.config_hash(fp32, here) == config.config_hash(bf16, here)
    if not cpu_bf16_native():
        pytest.skip("this CPU has no bf16 in hardware: trainer.cpu_amp keeps float32")
    out = run_job(bf16)
    tags = MlflowClient(store).get_run(out["run_id"]).data.tags
    assert tags["motorsweep.precision"] == "bf16"
    assert json.loads(tags["motorsweep.settings"])["precision"] == "cpu/bf16"
    assert run_job(bf16)["status"] == "skipped"  # found again by its identity
    assert run_job(fp32)["status"] == "finished"  # a float32 run is another one


def test_first_batch_cost_counts_from_the_jobs_own_start(home, store):
    # two jobs in one process (as a sweep runs them): the second's cost/first_batch_s must not include
    # the first job, while cost/process_first_batch_s (from process start) does
    import matplotlib.pyplot as plt

    from motorsweep.train.job import run_job

    open_before = plt.get_fignums()
    base = ["model=ffnn_shallow", "window=20", *FAST, f"mlflow.tracking_uri={store}"]
    t0 = time.time()
    first = run_job(compose_run([*base, "seed=0"]))
    first_wall = time.time() - t0
    t1 = time.time()
    second = run_job(compose_run([*base, "seed=1"]))
    second_wall = time.time() - t1
    m = MlflowClient(store).get_run(second["run_id"]).data.metrics
    assert first["status"] == second["status"] == "finished"
    assert 0 < m["cost/first_batch_s"] < second_wall
    assert m["cost/process_first_batch_s"] - m["cost/first_batch_s"] >= first_wall
    assert plt.get_fignums() == open_before  # each job releases its figure once logged: none pile up


def test_run_names_tell_a_loss_sweep_apart():
    from types import SimpleNamespace

    from motorsweep.train.job import run_name

    names = {run_name(SimpleNamespace(model={"name": "encdec_skip"}, window=100, target="i_d",
                                      loss={"name": loss}, seed=0)) for loss in ("mse", "tv_mse")}
    assert names == {"encdec_skip-w100-i_d-mse-s0", "encdec_skip-w100-i_d-tv_mse-s0"}
