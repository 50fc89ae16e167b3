"""A new user's wrong commands: each is one line naming key, value and what is allowed, exit code 2, at
once (checked before torch, mlflow, data or the store are loaded or touched); later errors are one line
too."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO, sqlite_store

FAST = ["dataset=tiny", "trainer=smoke", "eval.max_experiments=1", "eval.step=4"]


HEAVY = {"torch", "mlflow", "matplotlib"}  # what makes a start take seconds (numba, 0.2 s: the sim config)


def motorsweep(args: list[str], home: Path, timeout: float = 300, **env):
    """`python -m motorsweep ARGS` in a fresh process, under `-X importtime`: (CompletedProcess, the set
    of modules it imported)."""
    full_env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    full_env.update(MOTORSWEEP_HOME=str(home), PYTHONUNBUFFERED="1", **env)
    proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "motorsweep", *args], cwd=REPO,
                          env=full_env, capture_output=True, text=True, timeout=timeout)
    timing = [ln for ln in proc.stderr.splitlines() if ln.startswith("import time:")]
    imported = {ln.rsplit("|", 1)[1].strip() for ln in timing}
    proc.stderr = "\n".join(ln for ln in proc.stderr.splitlines() if not ln.startswith("import time:"))
    return proc, imported


def error_lines(proc: subprocess.CompletedProcess) -> list[str]:
    return [ln for ln in proc.stderr.splitlines() if ln.startswith("error: ")]


CASES = [
    # (overrides, words the one line must hold)
    (["model=cnn_shallow", "window=20"], ["window=20", "cnn_shallow needs window >= 52"]),
    (["dataset=recordings"], ["no recordings folder", "dataset.path='recordings'"]),
    (["dataset=recordings", "dataset.columns.torq.column=T"],  # the first missing key of the path
     ["unknown key dataset.columns.torq (value 'T')", "did you mean dataset.columns.torque?",
      "dataset.columns's keys are u_d, u_q"]),
    (["trainer.epoch=3"], ["unknown key trainer.epoch", "did you mean trainer.epochs",
                            "Adding it as '+trainer.epoch=...' would not help"]),
    (["+trainer.epoch=3"], ["unknown key trainer.epoch", "did you mean trainer.epochs", "Nothing reads it"]),
    (["modle=cnn_deep"], ["unknown key modle", "did you mean model?"]),  # the group with that option
    (["+verify=true"], ["unknown key verify", "top-level keys are"]),
    (["model=rnn_shallow", "+model.hiden_size=3"],
     ["unknown key model.hiden_size", "model.hidden_size?", "'+model.hiden_size' adds a key"]),
    (["loss.flor=0.1"], ["unknown key loss.flor", "did you mean loss.floor"]),
    (["trainer.batch_size=0"], ["trainer.batch_size=0", "must be an integer > 0"]),
    (["trainer.lr=-1"], ["trainer.lr=-1.0", "must be a number > 0"]),
    (["trainer.epochs=0"], ["trainer.epochs=0", "> 0"]),
    (["trainer.optimizer=adamw"], ["trainer.optimizer='adamw'", "adam, sgd"]),
    (["window=0"], ["window=0", "must be an integer > 0"]),
    (["window=abc"], ["window=abc", "could not be converted to Integer"]),
    (["target=i_x"], ["target='i_x'", "i_d, i_q, torque, all"]),
    (["mode=score"], ["mode='score'", "train, evaluate"]),
    (["mode=evaluate"], ["init_from", "mode=evaluate needs init_from"]),
    (["eval.splits=[tset]"], ["eval.splits", "train, val, test"]),
    (["eval.step=0"], ["eval.step=0"]),
    (["dataset.n_experiments=0"], ["dataset.n_experiments=0", "at least 1"]),
    (["model=nope"], ["model=nope", "available:", "encdec_diag_birnn_skip"]),
    (["model=encdec_skp"], ["model=encdec_skp: no such model; did you mean model=encdec_skip? available:"]),
    (["dataset=tinny"], ["dataset=tinny: no such dataset; did you mean dataset=tiny?"]),
    (["loss=l1"], ["loss=l1", "mse, tv_mse"]),
    (["+sweep=demo"], ["+sweep=demo", "takes no '+': sweep=demo"]),
    (["mlflow.tracking_uri=http://127.0.0.1:9"], ["http://127.0.0.1:9", "does not answer"]),
]


@pytest.mark.parametrize("overrides,words", CASES, ids=[" ".join(c[0]) for c in CASES])
def test_a_wrong_command_is_one_line_exit_2_before_anything_heavy_loads(tmp_path, overrides, words):
    proc, imported = motorsweep([*overrides], tmp_path)
    lines = error_lines(proc)
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for word in words:
        assert word in lines[0], lines[0]
    assert not HEAVY & imported, sorted(HEAVY & imported)  # so it answers at once, whatever the load
    assert not (tmp_path / "mlflow.db").exists() and not (tmp_path / "data").exists()  # nothing was made


def test_a_multirun_lists_every_bad_job_before_any_starts(tmp_path):
    proc, imported = motorsweep(["-m", "model=cnn_deep", "window=20,64,30"], tmp_path)
    lines = error_lines(proc)
    assert proc.returncode == 2 and len(lines) == 2, proc.stderr
    assert "window=20" in lines[0] and "window=30" in lines[1] and "needs window >= 64" in lines[1]
    assert not (tmp_path / "mlflow.db").exists() and not (tmp_path / "multirun").exists()
    assert not HEAVY & imported, sorted(HEAVY & imported)


def test_a_sweep_file_is_checked_job_by_job(tmp_path):
    proc, _ = motorsweep(["sweep=demo", "trainer.lr=0"], tmp_path)
    assert proc.returncode == 2 and len(error_lines(proc)) == 1  # one problem, shared by the 14 jobs
    assert "trainer.lr=0" in error_lines(proc)[0]


def test_hydra_full_error_keeps_the_traceback(tmp_path):
    proc, _ = motorsweep(["trainer.epoch=3"], tmp_path, HYDRA_FULL_ERROR="1")
    assert proc.returncode != 0 and "Traceback" in proc.stderr


def test_a_corrupt_store_is_named(tmp_path):
    db = tmp_path / "mlflow.db"
    db.write_bytes(b"this is not a database" * 100)
    proc, imported = motorsweep(["model=ffnn_shallow", "window=20"], tmp_path)
    lines = error_lines(proc)
    assert proc.returncode == 2 and len(lines) == 1 and str(db) in lines[0], proc.stderr
    assert "not a usable SQLite database" in lines[0] and not HEAVY & imported, sorted(HEAVY & imported)


def test_a_damaged_dataset_found_later_is_one_line_exit_2(home, tmp_path):
    shutil.copytree(home / "data", tmp_path / "data")
    victim = sorted((tmp_path / "data").glob("tiny-*/exp*.npy"))[0]
    victim.write_bytes(victim.read_bytes()[:1000])  # truncated
    proc, _ = motorsweep(["model=ffnn_shallow", "window=20", *FAST], tmp_path)
    lines = error_lines(proc)
    assert proc.returncode == 2 and len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert victim.parent.name in lines[0]


def test_a_failed_single_run_exits_non_zero(home, tmp_path):
    store = sqlite_store(tmp_path / "mlflow.db")
    args = ["model=ffnn_shallow", "window=20", "debug.nan_at_step=2", f"mlflow.tracking_uri={store}", *FAST]
    proc, _ = motorsweep(args, home)
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert "failed: training loss is nan" in error_lines(proc)[0]


def test_window_rule_without_torch_matches_the_models():
    from omegaconf import OmegaConf

    from motorsweep.config import conv_min_window
    from motorsweep.models import MODELS, default_config, min_window

    for key in MODELS:
        cfg = OmegaConf.to_container(default_config(key))
        assert conv_min_window(cfg) == min_window(cfg), key
        cfg.update(kernels=[5, 3], strides=[2, 1], channels=[8, 8]) if "kernels" in cfg else None
        if "kernels" in cfg:
            assert conv_min_window(cfg) == min_window(cfg), key


def test_model_and_loss_yaml_files_list_every_key_of_their_dataclass():
    # what makes a `+model.KEY` / `+loss.KEY` not in the YAML a misspelling (rejected before torch loads)
    import dataclasses

    from omegaconf import OmegaConf

    from motorsweep import paths
    from motorsweep.losses import loss_config
    from motorsweep.models import MODELS, default_config, model_config

    for key in MODELS:  # a model file with the family file it starts from (what Hydra composes)
        yaml = OmegaConf.to_container(default_config(key))
        assert set(yaml) == {f.name for f in dataclasses.fields(model_config(yaml))}, key
    for file in (paths.CONF_DIR / "loss").glob("*.yaml"):
        yaml = OmegaConf.to_container(OmegaConf.load(file))
        assert set(yaml) == {f.name for f in dataclasses.fields(loss_config(yaml))}, file.name


def _under_read_only(folder: Path, args: list[str], home: Path) -> subprocess.CompletedProcess:
    """`python -m motorsweep ARGS` with `folder` read-only: a read-only bind mount in a private mount
    namespace when root (whom permission bits do not stop), else the folder's write bits cleared."""
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    env.update(MOTORSWEEP_HOME=str(home), PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", "motorsweep", *args]
    if os.geteuid() != 0:
        folder.chmod(0o555)
        try:
            return subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
        finally:
            folder.chmod(0o755)
    if not shutil.which("unshare"):
        pytest.skip("root without unshare: no way to make a folder read-only for this process")
    script = f'mount --bind "{folder}" "{folder}" && mount -o remount,bind,ro "{folder}" && exec "$@"'
    proc = subprocess.run(["unshare", "-m", "sh", "-c", script, "sh", *cmd], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=300)
    if "mount" in proc.stderr and "error: " not in proc.stderr:
        pytest.skip(f"no private read-only mount here: {proc.stderr.strip()[:200]}")
    return proc


def test_a_store_or_an_output_root_that_cannot_be_written_is_one_line(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    store = f"mlflow.tracking_uri=sqlite:///{ro}/mlflow.db"
    proc = _under_read_only(ro, ["model=ffnn_shallow", "window=20", store], tmp_path / "home")
    lines = error_lines(proc)
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-3000:]
    assert store in lines[0] and "is not writable" in lines[0]
    proc = _under_read_only(ro, ["model=ffnn_shallow", "window=20"], ro)
    lines = error_lines(proc)
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-3000:]
    assert f"the output root {ro} is not writable" in lines[0] and "MOTORSWEEP_HOME" in lines[0]
    assert not list(ro.iterdir())  # nothing written there


def test_a_bad_value_or_key_in_a_sweep_file_names_the_file_and_the_key(tmp_path):
    conf = tmp_path / "conf"
    shutil.copytree(REPO / "conf", conf)
    (conf / "sweep" / "bad_type.yaml").write_text("# @package _global_\nwindow: twenty\n")
    (conf / "arm" / "bad_key.yaml").write_text("# @package _global_\ntrainer:\n  epochz: 3\n")
    proc, _ = motorsweep(["sweep=bad_type"], tmp_path, MOTORSWEEP_CONF=str(conf))
    assert proc.returncode == 2 and error_lines(proc) == [
        "error: conf/sweep/bad_type.yaml: window: Value 'twenty' of type 'str' could not be converted to "
        "Integer"], proc.stderr  # fmt: skip
    proc, _ = motorsweep(["arm=bad_key"], tmp_path, MOTORSWEEP_CONF=str(conf))
    (line,) = error_lines(proc)
    assert proc.returncode == 2 and line.startswith(
        "error: conf/arm/bad_key.yaml: unknown key trainer.epochz (value 3): did you mean trainer.epochs?")
