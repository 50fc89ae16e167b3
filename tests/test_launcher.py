"""Cluster launching without a cluster: what is submitted, what SIGTERM does to a run, squeue states.

The same code runs against a real SLURM in tests/test_cluster.py (`make test-cluster`)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from mlflow import MlflowClient

from conftest import REPO, compose_run, run_cli
from motorsweep import config, paths
from motorsweep.launch import Terminated
from motorsweep.train.job import run_job

FAST = ["dataset=tiny", "trainer=smoke", "eval.max_experiments=1", "eval.step=4"]


def _runs(store: str, name: str) -> list:
    client = MlflowClient(store)
    exp = client.get_experiment_by_name("motorsweep")
    return client.search_runs([exp.experiment_id], f"attributes.run_name = '{name}'") if exp else []


def test_a_sweep_submits_only_the_jobs_without_a_finished_run(home, store, tmp_path, monkeypatch):
    monkeypatch.setenv("MOTORSWEEP_HOME", str(home))
    cfg = compose_run(["model=ffnn_shallow", "window=20", *FAST, f"mlflow.tracking_uri={store}"])
    done = run_job(cfg)
    assert done["status"] == "finished"

    sweep_dir = tmp_path / "sweep"
    out = run_cli(["-m", "hydra/launcher=local_submitit", "model=ffnn_shallow,cnn_shallow", "window=20,30",
                   "skip_unsupported_window=true", f"mlflow.tracking_uri={store}",
                   f"hydra.sweep.dir={sweep_dir}", *FAST], home)
    text = out.stdout + out.stderr
    assert f"#0 not submitted: ffnn_shallow-w20-i_d-tv_mse-s0: finished run {done['run_id']}" in text
    # the CNNs need windows of 52 and more: not applicable, so not submitted either
    assert ("#2 not submitted: cnn_shallow-w20-i_d-tv_mse-s0: not applicable (cnn_shallow needs window >= "
            in text)
    assert "submitting 1 of 4 jobs" in text and "submitted 1 job(s)" in text
    # one job folder (`%j` is where submitit stages a submission before the job has an id)
    assert len([p for p in (sweep_dir / ".submitit").iterdir() if p.is_dir() and p.name != "%j"]) == 1
    # job 1 kept its number (and its folder) in the sweep
    assert (sweep_dir / "1").is_dir() and not (sweep_dir / "0").exists()
    [run] = _runs(store, "ffnn_shallow-w30-i_d-tv_mse-s0")
    assert run.info.status == "FINISHED"
    assert [r.info.run_id for r in _runs(store, "ffnn_shallow-w20-i_d-tv_mse-s0")] == [done["run_id"]]


def test_sigterm_ends_a_training_run_killed_with_the_reason(home, store):
    """What scancel, a SLURM time limit or preemption sends; without the handler the run stays RUNNING."""
    args = [sys.executable, "-m", "motorsweep", "model=lstm_shallow", "window=20", *FAST,
            "trainer.epochs=500", "trainer.patience=500", f"mlflow.tracking_uri={store}"]
    # Create the store's tables first: the polling client below would otherwise race the run in MLflow's
    # schema migration of the fresh file (motorsweep serialises only its own processes' first touch).
    from motorsweep import tracking

    tracking.configure(store)
    proc = subprocess.Popen(args, cwd=REPO, env=dict(os.environ, MOTORSWEEP_HOME=str(home)),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        client, deadline, run = MlflowClient(store), time.time() + 240, None
        while run is None and time.time() < deadline and proc.poll() is None:
            found = [r for r in _runs(store, "lstm_shallow-w20-i_d-tv_mse-s0") if r.info.status == "RUNNING"]
            if found and client.get_metric_history(found[0].info.run_id, "val/loss"):
                run = found[0]
            time.sleep(0.3)
        assert run is not None, "the run never logged an epoch"
        proc.send_signal(signal.SIGTERM)
        output, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode != 0
    assert "Terminated: SIGTERM" in output
    ended = client.get_run(run.info.run_id)
    assert ended.info.status == "KILLED"
    assert ended.data.tags["motorsweep.failure"].startswith("Terminated: SIGTERM")
    assert len(client.get_metric_history(run.info.run_id, "val/loss")) < 500


@pytest.mark.parametrize("signum, raised", [(signal.SIGTERM, Terminated), (signal.SIGINT, KeyboardInterrupt)])
def test_a_signal_inside_a_store_commit_is_raised_after_it(store, signum, raised):
    """Raised inside SQLAlchemy's commit, the exception left SQLite's write lock held, and the run's
    KILLED record waited behind it for the busy timeout (20 s) on every retry."""
    from sqlalchemy import event
    from sqlalchemy.engine import Engine

    from motorsweep import launch, tracking

    tracking.configure(store)
    client = MlflowClient(store)
    experiment = client.create_experiment("signals")
    armed = []

    def signal_in_commit(connection):
        if armed:
            armed.clear()
            os.kill(os.getpid(), signum)

    event.listen(Engine, "commit", signal_in_commit)
    try:
        with pytest.raises(raised):
            with launch.fail_on_sigterm(), tracking.RunLogger(experiment, "signalled") as run:
                run.log_metrics({"loss": 1.0}, step=0)
                armed.append(True)
                start = time.monotonic()
                run.log_metrics({"loss": 0.5}, step=1)
    finally:
        event.remove(Engine, "commit", signal_in_commit)
    assert not armed, "the commit hook never ran"
    assert time.monotonic() - start < 10  # not behind the lock
    ended = client.get_run(run.run_id)
    assert ended.info.status == "KILLED"
    assert ended.data.tags["motorsweep.failure"].startswith(raised.__name__)
    # the batch that was being committed when the signal came is stored whole
    assert [m.step for m in client.get_metric_history(run.run_id, "loss")] == [0, 1]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_squeue_lines_become_submitit_job_states():
    from hydra_plugins.motorsweep_launcher.launcher import SqueueWatcher

    info = SqueueWatcher().read_info(b"12_0|COMPLETED\n12_1|RUNNING\n13|CANCELLED\n\n")
    assert {k: v["State"] for k, v in info.items()} == {"12_0": "COMPLETED", "12_1": "RUNNING",
                                                          "13": "CANCELLED"}
    watcher = SqueueWatcher()
    watcher.register_job("12_1")
    watcher._info_dict.update(info)
    assert not watcher.is_done("12_1", mode="cache")
    watcher.register_job("13")
    assert watcher.is_done("13", mode="cache")


def test_site_files_in_conf_local_set_the_slurm_presets_and_every_run(tmp_path, monkeypatch):
    # a copy of conf/ without this checkout's own site files, then the documented examples put in place
    conf = tmp_path / "conf"
    shutil.copytree(paths.CONF_DIR, conf, ignore=lambda folder, names: [
        n for n in names if Path(folder).name == "local" and n.endswith(".yaml")])
    monkeypatch.setenv("MOTORSWEEP_SLURM_PARTITION", "from-env")
    monkeypatch.setenv("MOTORSWEEP_SLURM_TIME_MIN", "30")
    config.register()

    def composed(launcher: str | None = None):
        with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
            if launcher is None:
                return compose("config")
            return compose("config", overrides=[f"hydra/launcher={launcher}"], return_hydra_config=True)

    assert composed("slurm").hydra.launcher.partition == "from-env"
    without_site = config.config_hash(config.resolved(composed()))
    for name in ("default", "slurm"):
        shutil.copy(conf / "local" / f"{name}.yaml.example", conf / "local" / f"{name}.yaml")
    slurm, cpu = composed("slurm").hydra.launcher, composed("slurm_cpu").hydra.launcher
    assert (slurm.partition, slurm.account, list(slurm.setup)) == ("gpu", "myproj", ["module load cuda/12.4"])
    assert slurm.timeout_min == 30  # what the site file leaves alone still comes from the environment
    assert (cpu.partition, cpu.account, cpu.gpus_per_node, cpu.timeout_min) == ("gpu", "myproj", None, 30)
    site = composed()  # default.yaml: every run, whatever the launcher
    assert site.mlflow.tracking_uri == "http://tracking-host:5000"
    assert config.config_hash(config.resolved(site)) == without_site  # the same runs as without it
