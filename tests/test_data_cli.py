"""python -m motorsweep.data generate / info / plot, through real subprocesses."""

from __future__ import annotations

from pathlib import Path

pytest_plugins = ["data_fixtures"]  # data_home, tiny (tests/data_fixtures.py)


def _ok(proc):
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    return proc


def test_generate_finds_the_existing_dataset_and_prints_where(data_cli, data_home, tiny):
    out = _ok(data_cli(["generate", "dataset=tiny"], data_home)).stdout.strip()
    assert out == str(tiny.path)
    assert not list(data_home.rglob("*.log")) and not list(data_home.rglob(".hydra"))


def test_generate_with_overrides_makes_a_new_one(data_cli, data_home):
    proc = _ok(data_cli(["generate", "dataset=tiny", "dataset.n_experiments=2", "dataset.duration_s=3",
                             "dataset.name=cli"], data_home))
    path = Path(proc.stdout.strip())
    assert path.parent == data_home / "data" and path.name.startswith("cli-")
    assert "generating cli" in proc.stderr and "motor-s/s" in proc.stderr
    assert len(list(path.glob("*.npy"))) == 2


def test_info_summarises_splits_hours_and_channels(data_cli, data_home, tiny):
    out = _ok(data_cli(["info", "dataset=tiny"], data_home)).stdout
    assert str(tiny.path) in out
    assert "train 6" in out and "val 1" in out and "test 1" in out and "0.13 h" in out
    assert "torque     N*m" in out and "omega_r    rad/s" in out
    out2 = _ok(data_cli(["info", f"path={tiny.path}", "verify=true"], data_home)).stdout
    assert out2 == out


def test_plot_writes_figure_1_under_the_root(data_cli, data_home):
    png = Path(_ok(data_cli(["plot", "dataset=tiny", "experiment=exp0002", "seconds=40"],
                                data_home)).stdout.strip())
    assert png.is_file() and png.suffix == ".png" and png.is_relative_to(data_home / "reports" / "figures")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_bad_input_is_one_line_saying_what_to_do(data_cli, data_home, tmp_path):
    cases = [
        (["generate", "dataset=nope"], "dataset=nope: no such dataset; available: cpu, sim, tiny", 2),
        (["generate", "dataset=tiny", "dataset.duration_s=-1"], "dataset.duration_s=-1.0: must be", 2),
        (["generate", "dataset=tiny", "+dataset.sim.motor.J=-2"], "motor.J=-2", 2),
        (["info", f"path={tmp_path / 'missing'}"], "no dataset at", 2),
        (["frobnicate"], "unknown command 'frobnicate'", 2),
        (["plot", "dataset=tiny", "second=40"], "unknown key second: did you mean seconds?", 2),
        (["info", "dataset=tiny", "dataset.n_experiment=3"], "did you mean dataset.n_experiments?", 2),
        (["generate", "dataset=tiny", "dataset.sim.motor.J=0.09"], "simulator keys need a '+'", 2),
        (["generate", "dataset=tiny", "+dataset.sim.motor.JJ=0.09"], "did you mean motor.J?", 2),
        (["plot", "dataset=tiny", "seconds=-5"], "seconds=-5", 2),
    ]
    for args, text, code in cases:
        proc = data_cli(args, data_home)
        assert proc.returncode == code, (args, proc.stderr)
        first = proc.stderr.strip().splitlines()[0]
        assert first.startswith("error: ") and text.split(":")[0] in first, (args, proc.stderr)
        assert "Traceback" not in proc.stderr
