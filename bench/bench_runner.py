"""Runner figures: fixed cost of a run (process start to first batch), MLflow logging share of an epoch,
training throughput (windows/s through the real loop) per model family at W=100 on the CPU dataset.

    python bench/bench_runner.py            # prints `runner: ...` lines
Outputs go to a temporary MOTORSWEEP_HOME; the `cpu` dataset is generated there first (about 10 s).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FAMILIES = {
    "ffnn": "ffnn_shallow",
    "rnn": "rnn_shallow",
    "lstm": "lstm_shallow",
    "cnn": "cnn_shallow",
    "encdec": "encdec_diag_birnn_skip",
}
QUICK_EVAL = ["eval.max_experiments=1", "eval.step=25", "eval.splits=[test]"]


def metrics_of(uri: str, name: str) -> dict:
    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("motorsweep")
    run = client.search_runs([exp.experiment_id], f"attributes.run_name = '{name}'", max_results=1)[0]
    return run.data.metrics


def fixed_cost(home: Path, uri: str, reps: int) -> None:
    for rep in range(reps):
        env = dict(os.environ, MOTORSWEEP_HOME=str(home), MOTORSWEEP_T0=repr(time.time()))
        args = [
            "model=ffnn_shallow",
            "window=20",
            "dataset=tiny",
            "trainer=smoke",
            f"seed={rep}",
            f"mlflow.tracking_uri={uri}",
            *QUICK_EVAL,
        ]
        t0 = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "motorsweep", *args], cwd=REPO, env=env, check=True, capture_output=True
        )
        total = time.perf_counter() - t0
        m = metrics_of(uri, f"ffnn_shallow-w20-i_d-tv_mse-s{rep}")
        what = "fresh store" if rep == 0 else "existing store"
        print(
            f"runner: process start to first batch {m['cost/process_first_batch_s']:.2f} s ({what}), "
            f"of which the job's own start to first batch {m['cost/first_batch_s']:.2f} s; "
            f"whole tiny run {total:.1f} s"
        )


def family_throughput(uri: str, windows: int) -> None:
    from hydra import compose, initialize_config_dir
    from mlflow.tracking import MlflowClient

    from motorsweep import config, paths
    from motorsweep.train.job import run_job

    config.register()
    for fam, key in FAMILIES.items():
        overrides = [
            f"model={key}",
            "window=100",
            "dataset=cpu",
            "trainer=cpu",
            "trainer.epochs=1",
            f"trainer.windows_per_epoch={windows}",
            "trainer.val_windows=2000",
            "trainer.progress=false",
            f"mlflow.tracking_uri={uri}",
            *QUICK_EVAL,
        ]
        with initialize_config_dir(config_dir=str(paths.CONF_DIR), version_base="1.3"):
            cfg = config.resolved(compose("config", overrides=overrides))
        out = run_job(cfg, log=lambda *_: None)
        m = MlflowClient(uri).get_run(out["run_id"]).data.metrics
        print(
            f"runner: {fam:6s} ({key}) {m['throughput']:9,.0f} windows/s train, W=100, batch 256, "
            f"epoch {m['cost/epoch_s']:.1f} s, MLflow logging {1e3 * m['cost/epoch_log_s']:.1f} ms/epoch "
            f"= {100 * m['cost/log_fraction']:.3f} % of the epoch"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--windows", type=int, default=20000, help="training windows per epoch (the cpu trainer has 4096)"
    )
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(2)
    with tempfile.TemporaryDirectory() as tmp:
        home = Path(tmp)
        os.environ["MOTORSWEEP_HOME"] = str(home)
        from motorsweep.data import ensure_dataset

        ensure_dataset("tiny", progress=False)
        ensure_dataset("cpu", progress=False)
        fixed_cost(home, f"sqlite:///{home / 'fixed.db'}", args.reps)
        family_throughput(f"sqlite:///{home / 'mlflow.db'}", args.windows)


if __name__ == "__main__":
    main()
