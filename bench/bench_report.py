"""How long `make tables` (`python -m motorsweep.report`) takes on a store of 1,000 runs.

    python bench/bench_report.py              # a fresh SQLite store in a temporary folder
    python bench/bench_report.py --runs 3000  # a bigger store

Fills the store through MlflowClient (one create_run + one log_batch + set_terminated per run) with runs
shaped like the paper's sweeps: the 8 benchmark models over 10 windows, the 6 encoder-decoders at W=100,
MSE runs for Table 3, sensor evaluation and fine-tuned runs for Table 4, all per target and over seeds,
plus failed runs; 60 params each (a flattened motorsweep config has 59), the final val/test metrics and 5
epochs of loss history; SC-SMAPE and prediction artifacts on the DiagBiRNN-Skip runs (the figures read a
few). Then times the report CLI in a subprocess, interpreter start and imports included, as `make tables`
runs it; prints wall and CPU seconds (on a shared machine the CPU figure is the steadier one).
Target: under 10 s.
"""

from __future__ import annotations

import argparse
import itertools
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from motorsweep import record, tracking
from motorsweep.models import MODELS, min_window

TARGETS = ("i_d", "i_q", "torque")
WINDOWS = (5, 10, 15, 20, 25, 30, 50, 100, 150, 200)
DIAG = "encdec_diag_birnn_skip"


def configurations(n: int) -> list[dict]:
    """`n` run descriptions in sweep order: seeds are the outer loop, so any `n` covers every table."""
    out = []
    for seed in itertools.count():
        for model in MODELS:
            windows = (100,) if MODELS[model].family == "encdec" else WINDOWS
            for window in windows:
                if window < min_window({"name": model}):
                    continue
                for target in TARGETS:
                    sweep = "benchmarks" if MODELS[model].family != "encdec" else "encdec"
                    out.append(dict(model=model, window=window, target=target, seed=seed, sweep=sweep))
        for target in TARGETS:
            out.append(dict(model=DIAG, window=100, target=target, seed=seed, sweep="loss", loss="mse"))
            out.append(
                dict(
                    model=DIAG,
                    window=100,
                    target=target,
                    seed=seed,
                    sweep="finetune",
                    dataset="sensor",
                    mode="evaluate",
                    init_from="0" * 32,
                )
            )
            out.append(
                dict(
                    model=DIAG,
                    window=100,
                    target=target,
                    seed=seed,
                    sweep="finetune",
                    dataset="sensor",
                    init_from="0" * 32,
                )
            )
        for i in range(10):  # some failures, spread over models
            out.append(
                dict(
                    model=list(MODELS)[i],
                    window=100,
                    target="i_q",
                    seed=seed + 100,
                    sweep="benchmarks",
                    status="FAILED",
                    failure="non-finite loss: nan in step 41",
                )
            )
        if len(out) >= n:
            return out[:n]
    raise AssertionError("unreachable")


def fill(uri: str, n: int, tmp: Path) -> float:
    """Log `n` runs; returns the seconds it took."""
    from mlflow import MlflowClient
    from mlflow.entities import Metric, Param

    t0 = time.perf_counter()
    tracking.configure(uri)
    exp = tracking.ensure_experiment("motorsweep")
    client = MlflowClient(uri)
    rng = np.random.default_rng(0)
    parents = {}
    sc = {t: tmp / f"sc_{t}" / "sc_smape_test.npz" for t in TARGETS}
    pred = {t: tmp / f"pred_{t}" / "prediction_test.npz" for t in TARGETS}
    for t in TARGETS:
        sc[t].parent.mkdir()
        pred[t].parent.mkdir()
        x = rng.gamma(2.0, 5.0, 20_000)
        np.savez_compressed(sc[t], **{f"{t}/sc": x, f"{t}/smape": 5 + x * rng.random(x.size)})
        true = np.sin(np.arange(5000) / 40.0)[:, None]
        np.savez_compressed(
            pred[t],
            steps=np.arange(5000),
            true=true,
            pred=true + 0.05 * rng.standard_normal(true.shape),
            targets=np.array([t]),
        )
    for c in configurations(n):
        sweep = c["sweep"]
        if sweep not in parents:
            run = client.create_run(
                exp, run_name=sweep, tags={record.KIND_TAG: record.PARENT_KIND, record.SWEEP_TAG: sweep}
            )
            parents[sweep] = run.info.run_id
        t = c["target"]
        tags = {
            record.MODEL_TAG: c["model"],
            record.FAMILY_TAG: MODELS[c["model"]].family,
            record.WINDOW_TAG: str(c["window"]),
            record.LOSS_TAG: c.get("loss", "tv_mse"),
            record.DATASET_TAG: c.get("dataset", "cpu"),
            record.TARGET_TAG: t,
            record.SEED_TAG: str(c["seed"]),
            record.MODE_TAG: c.get("mode", "train"),
            record.SWEEP_TAG: sweep,
            record.CONFIG_HASH_TAG: f"{rng.integers(1 << 62):016x}",
            record.HOST_TAG: "bench",
            record.VERSION_TAG: "0",
            tracking.PARENT_TAG: parents[sweep],
        }
        if c.get("init_from"):
            tags[record.INIT_FROM_TAG] = c["init_from"]
        if c.get("failure"):
            tags[record.FAILURE_TAG] = c["failure"]
        name = f"{c['model']}-w{c['window']}-{t}-{c.get('loss', 'tv_mse')}-s{c['seed']}"
        run = client.create_run(exp, run_name=name, tags=tags)
        rid = run.info.run_id
        now = int(time.time() * 1000)
        metrics = [
            Metric(k, float(rng.random()), now, e) for e in range(5) for k in ("train/loss", "val/loss")
        ]
        if "failure" not in c:
            metrics.append(Metric(record.N_PARAMS, 618465.0, now, 0))
            for split in ("val", "test"):
                for m in ("mae", "rmse", "smape", "r2"):
                    v = float(rng.random() * 10)
                    names = (record.score_name(split, t, m), record.score_name(split, record.MEAN, m))
                    metrics += [Metric(name, v, now, 0) for name in names]
        params = [Param(f"group{i // 10}.key{i % 10}", f"value-{i}") for i in range(60)]
        client.log_batch(rid, metrics=metrics, params=params)
        if c["model"] == DIAG and "failure" not in c:  # what a real run stores; the figures read a few
            client.log_artifact(rid, str(sc[t]), "eval")
            client.log_artifact(rid, str(pred[t]), "eval")
        client.set_terminated(rid, c.get("status", "FINISHED"))
    for rid in parents.values():
        client.set_terminated(rid, "FINISHED")
    return time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--runs", type=int, default=1000)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        uri = f"sqlite:///{tmp / 'mlflow.db'}"
        fill_s = fill(uri, args.runs, tmp)
        print(f"report: store of {args.runs} runs filled in {fill_s:.1f} s")
        cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-m", "motorsweep.report", "--tracking-uri", uri, "--out", str(tmp / "reports")],
            capture_output=True,
            text=True,
            env=dict(os.environ, MOTORSWEEP_HOME=str(tmp)),
        )
        wall = time.perf_counter() - t0
        cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)  # robust to a loaded machine
        if proc.returncode != 0:
            sys.exit(f"report failed:\n{proc.stderr[-4000:]}")
        breakdown = proc.stdout.strip().splitlines()[-1]
        n_files = sum(1 for line in proc.stdout.splitlines() if line.startswith("wrote "))
        print(
            f"report: {args.runs} runs -> tables+figures in {wall:.1f} s ({cpu:.1f} s CPU; {n_files} files; "
            f"load average {os.getloadavg()[0]:.1f}; inside the process: {breakdown})"
        )


if __name__ == "__main__":
    main()
