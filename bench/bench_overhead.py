"""Where a CPU-scale run's wall time goes: optimiser steps vs everything else (the dead time).

    python bench/bench_overhead.py                  8 jobs: every benchmark network, short and long windows
    python bench/bench_overhead.py --sweep          every (model, window) of the benchmarks sweep, one target
    python bench/bench_overhead.py --jobs cnn_deep:200,ffnn_shallow:5 [--reference-eval]
    python bench/bench_overhead.py trainer=study     the same jobs at another budget (any Hydra overrides)

Runs jobs of the `benchmarks` sweep at CPU scale (dataset cpu, trainer cpu, one thread, tv_mse) one after
another in this process, as a sweep's worker does, into a temporary store, and splits each job's wall
time by timing the job's phases from outside (wrapping the functions train/job.py calls):

  start-up     this process's start to the first job: Python, torch, MLflow and motorsweep imports
  dataset      opening the dataset, normalising the train/val arrays (ensure_dataset, kept_normalised_arrays)
  training     the training batches: forward, backward, optimiser step, batch gathering
  validation   the per-epoch validation loss (the epoch's time minus its training batches), optimiser set-up
  evaluation   whole-experiment scoring (evaluate_split)
  figures      the prediction figure: drawing and logging it
  artifacts    the saved model, normaliser and evaluation arrays (log_artifact)
  logging      MLflow runs, params, metrics, tags (everything else the RunLogger does)
  other        what is left: config checks, model construction, the store's queries

The share that is not training batches is the dead time (target <= 15 % over the sweep). A job's cost
does not depend on its target, so `--sweep` runs each (model, window) once and counts it three times;
a sweep's workers (the `local` launcher: 2 processes) each pay the start-up once, which the sweep line
adds. The first job of a process also pays one-time costs (the store's schema, torch._dynamo's import
in the first optimiser, ...), so the list starts with a short warm-up job, counted as start-up.
Each job's `cost/first_batch_s` is read back from its run (it counts from the job's own start).

Per family, the floor the scoring protocol implies: FLOPs of training (every epoch the trainer allows,
forward + backward), validation (val_windows per epoch) and evaluation (every scored step of one val
and one test experiment, as the evaluation runs them), matmuls and convolutions by FlopCounterMode,
the recurrences by hand.
`--reference-eval` scores window by window with the whole model (predict_experiment(fast=False)).
The cpu dataset is generated first under a temporary MOTORSWEEP_HOME (not counted).
"""

from __future__ import annotations

import time

T_IMPORT = time.time()

import argparse  # noqa: E402
import os  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from collections import defaultdict  # noqa: E402
from contextlib import contextmanager  # noqa: E402
from pathlib import Path  # noqa: E402

DEFAULT_JOBS = ("ffnn_shallow:5,ffnn_deep:200,rnn_shallow:10,rnn_deep:150,lstm_shallow:20,lstm_deep:100,"
                "cnn_shallow:100,cnn_deep:200")
WARM_UP = "rnn_shallow:5"
SWEEP_WORKERS = 2  # conf/hydra/launcher/local.yaml: n_jobs
TARGETS = 3  # the sweep's targets: i_d, i_q, torque (same cost)


def process_start() -> float:
    """time.time() at which this process started (Linux /proc; else the first line of this script)."""
    try:
        ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        btime = next(int(line.split()[1]) for line in open("/proc/stat") if line.startswith("btime"))
        return btime + ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return T_IMPORT


PHASES = ("dataset", "training", "validation", "evaluation", "figures", "artifacts", "logging", "other")


def sweep_jobs() -> list[str]:
    """model:window of every job of the benchmarks sweep that runs (one target)."""
    from omegaconf import OmegaConf

    from motorsweep import paths
    from motorsweep.config import window_shortfall
    from motorsweep.models import default_config, min_window

    params = OmegaConf.load(paths.CONF_DIR / "sweep" / "benchmarks.yaml").hydra.sweeper.params
    out = []
    for key in str(params.model).split(","):
        for w in str(params.window).split(","):
            if not window_shortfall(default_config(key), int(w), min_window):
                out.append(f"{key}:{w}")
    return out


def flops(key: str, window: int, cfg) -> dict[str, float]:
    """FLOPs of one job's training, validation and evaluation (see the module docstring)."""
    import numpy as np
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from motorsweep.models import build_model, default_config, lstm, step_head
    from motorsweep.signals import SAMPLE_RATE_HZ
    from motorsweep.train.evaluate import predict_experiment, scored_steps

    def count(fn) -> float:
        # the heads' plain modules; nn.LSTM's own, whose recurrence is counted by hand (below) in every
        # phase, though training runs `lstm`'s path, whose matmuls the counter would see
        with FlopCounterMode(display=False) as fc, step_head.unfused(), lstm.plain():
            fn()
        return float(fc.get_total_flops())

    torch.manual_seed(0)
    model = build_model(default_config(key), window, 3, 1)
    tc, ec = cfg.trainer, cfg.eval
    x = torch.randn(tc.batch_size, 3, window)

    def step():
        model.train()
        model(x).float().square().mean().backward()

    rec = 0.0  # a fused kernel (oneDNN's nn.LSTM on CPU) counts 0 FLOPs: by hand, per window (nn.RNN's
    # CPU path and `elman`'s run as matmuls, which the counter sees)
    rnn = getattr(model, "rnn", None)
    if isinstance(rnn, (torch.nn.RNN, torch.nn.LSTM)) and count(lambda: rnn(x[:1].transpose(1, 2))) == 0:
        h, gates = model.rnn.hidden_size, 4 if isinstance(model.rnn, torch.nn.LSTM) else 1
        layers = range(model.rnn.num_layers)
        rec = window * sum(2 * gates * ((3 if i == 0 else h) * h + h * h) for i in layers)
    steps_run = tc.epochs * -(-tc.windows_per_epoch // tc.batch_size)
    train = steps_run * (count(step) + 3 * rec * tc.batch_size)
    model.eval()
    with torch.no_grad():
        val = tc.epochs * tc.val_windows * (count(lambda: model(x[:1])) + rec)
    n_exp = int(round(cfg.dataset["duration_s"] * SAMPLE_RATE_HZ))  # one val/test experiment's samples
    small = 4000 + 2 * ec.margin
    xs = np.random.default_rng(0).uniform(-1, 1, (small, 3)).astype(np.float32)
    steps = scored_steps(small, ec.margin, ec.step)
    ev = count(lambda: predict_experiment(model, xs, window, steps, torch.device("cpu"), ec.batch_size))
    if model.output_mode == "seq2seq":
        ev += rec * small / max(window // 2, 1)  # a window every W/2 steps (all W of it: an upper bound)
    scale = len(scored_steps(n_exp, ec.margin, ec.step)) / len(steps)
    ev *= scale * len(ec.splits) * (ec.max_experiments or 1)
    return {"training": train, "validation": val, "evaluation": ev}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", default=DEFAULT_JOBS, help="model:window,... (default: %(default)s)")
    ap.add_argument("--sweep", action="store_true", help="every (model, window) of the benchmarks sweep")
    ap.add_argument("--reference-eval", action="store_true", help="score window by window (fast=False)")
    ap.add_argument("overrides", nargs="*", help="Hydra overrides for every job, e.g. trainer=study")
    args = ap.parse_args()
    started = process_start()

    import mlflow
    import torch
    from hydra import compose, initialize_config_dir

    from motorsweep import config, paths, tracking
    from motorsweep.models import family
    from motorsweep.train import evaluate as eval_mod
    from motorsweep.train import job as job_mod
    from motorsweep.train import loop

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
        ("kept_normalised_arrays", "dataset"),
        ("evaluate_split", "evaluation"),
        ("prediction_figure", "figures"),
    ):
        if hasattr(job_mod, attr):  # (an older job module, to measure it: PYTHONPATH=<its src>)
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
    if args.reference_eval:
        predict = eval_mod.predict_experiment
        eval_mod.predict_experiment = lambda *a, **k: predict(*a, **{**k, "fast": False})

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
    specs = sweep_jobs() if args.sweep else args.jobs.split(",")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["MOTORSWEEP_HOME"] = tmp
        from motorsweep.data import ensure_dataset

        t0 = time.perf_counter()
        ensure_dataset("cpu", progress=False)
        generated = time.perf_counter() - t0
        uri = f"sqlite:///{Path(tmp) / 'mlflow.db'}"

        def compose_job(spec: str, target: str = "i_d"):
            key, window = spec.split(":")
            overrides = ["sweep=benchmarks", f"model={key}", f"window={window}", f"target={target}",
                         f"mlflow.tracking_uri={uri}", *args.overrides]
            with initialize_config_dir(config_dir=str(paths.CONF_DIR), version_base="1.3"):
                return config.resolved(compose("config", overrides=overrides))

        job_mod.run_job(compose_job(WARM_UP, "i_q"), log=lambda *_: None)
        startup = time.time() - started - generated  # imports + the first job's one-time costs
        for i, spec in enumerate(specs, 1):
            print(f"job {i}/{len(specs)}: {spec}", file=sys.stderr, flush=True)  # the sweep runs minutes
            cfg = compose_job(spec)
            spent.clear()
            t0 = time.perf_counter()
            out = job_mod.run_job(cfg, log=lambda *_: None)
            wall = time.perf_counter() - t0
            parts = {p: spent[p] for p in PHASES if p != "other"}
            parts["other"] = wall - sum(parts.values())
            first = mlflow.MlflowClient().get_run(out["run_id"]).data.metrics.get("cost/first_batch_s")
            rows.append((spec, wall, parts, first, out["status"], config.typed(cfg)))
    load = os.getloadavg()

    print(f"(cpu dataset generated in {generated:.1f} s, not counted; eval "
          f"{'window by window (reference)' if args.reference_eval else 'fast paths'})")
    scale = f"jobs of the benchmarks sweep with {' '.join(args.overrides)}" if args.overrides else (
        "CPU-scale jobs of the benchmarks sweep")
    print(f"{len(rows)} {scale} in one process, torch threads "
          f"{torch.get_num_threads()}, load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} "
          "(1/5/15 min):")
    print(f"  {'job':<17} {'wall s':>7} {'train':>6} {'valid':>6} {'eval':>6} {'rest':>6} {'dead':>6}"
          f" {'first_batch_s':>13}")
    total: dict[str, float] = defaultdict(float)
    fams: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    for spec, wall, parts, first, status, _ in rows:
        rest = wall - parts["training"] - parts["validation"] - parts["evaluation"]
        print(f"  {spec:<17} {wall:7.1f} {parts['training']:6.1f} {parts['validation']:6.1f} "
              f"{parts['evaluation']:6.1f} {rest:6.1f} {100 * (1 - parts['training'] / wall):5.0f}%"
              f" {first if first is not None else float('nan'):13.2f}"
              f"  {status if status != 'finished' else ''}")
        for p, v in parts.items():
            total[p] += v
        fam = fams[family(spec.split(":")[0])]
        fam["wall"] += wall
        fam["training"] += parts["training"]
    wall = sum(r[1] for r in rows)

    def split_lines(start: float, scale: float) -> None:
        whole = start + scale * wall
        print(f"  {'phase':<12} {'s':>8} {'share':>7}")
        for name, sec in (("start-up", start), *((p, scale * total[p]) for p in PHASES)):
            print(f"  {name:<12} {sec:8.1f} {100 * sec / whole:6.1f}%")
        dead = whole - scale * total["training"]
        print(f"  not training batches: {dead:.1f} s of {whole:.1f} s = {100 * dead / whole:.1f} % "
              "(target <= 15 %)")

    print(f"these {len(rows)} jobs, start-up (imports, warm-up job {WARM_UP}) once:")
    split_lines(startup, 1.0)
    if args.sweep:
        print(f"the sweep: each job x {TARGETS} targets, start-up once per worker ({SWEEP_WORKERS} workers):")
        split_lines(SWEEP_WORKERS * startup, TARGETS)

    print("per family: measured dead share, and the floor the protocol implies (GFLOP per job, summed):")
    fl: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    for spec, *_, cfg in rows:
        key, window = spec.split(":")
        for p, v in flops(key, int(window), cfg).items():
            fl[family(key)][p] += v / 1e9
    print(f"  {'family':<8} {'dead':>6} {'train GF':>9} {'valid GF':>9} {'eval GF':>9} {'eval/train':>10}"
          f" {'non-train FLOP share':>21}")
    for fam, f in fl.items():
        share = (f["validation"] + f["evaluation"]) / sum(f.values())
        print(f"  {fam:<8} {100 * (1 - fams[fam]['training'] / fams[fam]['wall']):5.0f}% {f['training']:9.1f}"
              f" {f['validation']:9.1f} {f['evaluation']:9.1f} {f['evaluation'] / f['training']:10.2f}"
              f" {100 * share:20.0f}%")


if __name__ == "__main__":
    main()
