"""Where a CPU-scale run's wall time goes: training batches vs everything else (the dead time).

    python bench/bench_overhead.py [--jobs ffnn_shallow:25,rnn_shallow:100,cnn_shallow:100,lstm_shallow:50]

Runs a few jobs of the `benchmarks` sweep at CPU scale (dataset cpu, trainer cpu, one thread, tv_mse)
one after another in this process, as a sweep's worker does, into a temporary store, and splits each
job's wall time by timing the job's phases from outside (wrapping the functions train/job.py calls):

  start-up     this process's start to the first job: Python, torch, MLflow and motorsweep imports
  dataset      opening the dataset, normalising the train/val arrays (ensure_dataset, normalised_arrays)
  training     the training batches: forward, backward, optimiser step, batch gathering
  validation   the per-epoch validation loss (the epoch's time minus its training batches)
  evaluation   whole-experiment scoring (evaluate_split)
  figures      the prediction figure: drawing and logging it
  artifacts    the saved model, normaliser and evaluation arrays (log_artifact)
  logging      MLflow runs, params, metrics, tags (everything else the RunLogger does)
  other        what is left: config checks, model construction, the store's queries

The share that is not training batches is the dead time (target <= 15 % over the sweep). The cpu dataset
is generated first under a temporary MOTORSWEEP_HOME (not counted).
"""

from __future__ import annotations

import time

T_IMPORT = time.time()

import argparse  # noqa: E402
import os  # noqa: E402
import tempfile  # noqa: E402
from collections import defaultdict  # noqa: E402
from contextlib import contextmanager  # noqa: E402
from pathlib import Path  # noqa: E402


def process_start() -> float:
    """time.time() at which this process started (Linux /proc; else the first line of this script)."""
    try:
        ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        btime = next(int(line.split()[1]) for line in open("/proc/stat") if line.startswith("btime"))
        return btime + ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return T_IMPORT


PHASES = ("dataset", "training", "validation", "evaluation", "figures", "artifacts", "logging", "other")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", default="ffnn_shallow:25,rnn_shallow:100,cnn_shallow:100,lstm_shallow:50")
    args = ap.parse_args()
    started = process_start()

    import torch
    from hydra import compose, initialize_config_dir

    from motorsweep import config, paths, tracking
    from motorsweep.train import job as job_mod
    from motorsweep.train import loop

    startup = time.time() - started
    spent: dict[str, float] = defaultdict(float)

    @contextmanager
    def phase(name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            spent[name] += time.perf_counter() - t0

    def timed(fn, name: str):
        def wrapper(*a, **k):
            with phase(name):
                return fn(*a, **k)

        return wrapper

    # 1. the functions run_job calls, by phase
    for attr, name in (
        ("ensure_dataset", "dataset"),
        ("normalised_arrays", "dataset"),
        ("evaluate_split", "evaluation"),
        ("prediction_figure", "figures"),
    ):
        setattr(job_mod, attr, timed(getattr(job_mod, attr), name))
    run_logger = tracking.RunLogger
    for method, name in (
        ("log_artifact", "artifacts"),
        ("log_figure", "figures"),
        ("log_metrics", "logging"),
        ("log_params", "logging"),
        ("log_dict", "logging"),
        ("set_tags", "logging"),
        ("__enter__", "logging"),
        ("__exit__", "logging"),
    ):
        setattr(run_logger, method, timed(getattr(run_logger, method), name))

    # 2. fit: each epoch's record has throughput = training windows / training seconds, so the training
    # batches' time is windows / throughput; the rest of fit (minus the logging it calls) is validation
    fit = job_mod.fit

    def fit_split(model, loss_fn, train_ds, val_ds, cfg, *a, **k):
        t0, logged = time.perf_counter(), spent["logging"]
        result = fit(model, loss_fn, train_ds, val_ds, cfg, *a, **k)
        total = time.perf_counter() - t0 - (spent["logging"] - logged)
        n = len(train_ds) if cfg.windows_per_epoch is None else min(cfg.windows_per_epoch, len(train_ds))
        train = sum(n / r["throughput"] for r in result.history)
        spent["training"] += train
        spent["validation"] += total - train
        return result

    job_mod.fit = fit_split
    assert loop.fit is not None  # the trainer itself is unchanged; only the job's reference is wrapped

    config.register()
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["MOTORSWEEP_HOME"] = tmp
        from motorsweep.data import ensure_dataset

        t0 = time.perf_counter()
        ensure_dataset("cpu", progress=False)
        print(f"(cpu dataset generated in {time.perf_counter() - t0:.1f} s, not counted)")
        spent.clear()
        uri = f"sqlite:///{Path(tmp) / 'mlflow.db'}"
        wall, jobs = 0.0, []
        for spec in args.jobs.split(","):
            key, window = spec.split(":")
            overrides = [
                "sweep=benchmarks",
                f"model={key}",
                f"window={window}",
                "target=i_d",
                f"mlflow.tracking_uri={uri}",
            ]
            with initialize_config_dir(config_dir=str(paths.CONF_DIR), version_base="1.3"):
                cfg = config.resolved(compose("config", overrides=overrides))
            t0 = time.perf_counter()
            out = job_mod.run_job(cfg, log=lambda *_: None)
            jobs.append((spec, time.perf_counter() - t0, out["status"]))
            wall += jobs[-1][1]
    spent["other"] = wall - sum(spent[p] for p in PHASES if p != "other")
    total = startup + wall
    print(
        f"{len(jobs)} CPU-scale jobs of the benchmarks sweep in one process, torch threads "
        f"{torch.get_num_threads()}, load average {os.getloadavg()[0]:.1f}:"
    )
    for spec, sec, status in jobs:
        print(f"  {spec:<20} {sec:7.1f} s  {status}")
    print(f"  {'phase':<12} {'s':>8} {'share':>7}")
    for name, sec in (("start-up", startup), *((p, spent[p]) for p in PHASES)):
        print(f"  {name:<12} {sec:8.2f} {100 * sec / total:6.1f}%")
    dead = total - spent["training"]
    share = 100 * dead / total
    print(f"  not training batches: {dead:.1f} s of {total:.1f} s = {share:.1f} % (target <= 15 %)")


if __name__ == "__main__":
    main()
