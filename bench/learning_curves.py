"""Learning curves: validation loss against optimiser steps and wall-seconds, to choose a study budget.

Trains one model per benchmark family, and DiagBiRNN-Skip with both losses, on the `cpu` dataset with
the study's trainer (`trainer=study`: cosine schedule, early stopping) and a longer step cap, as real
runs in the MLflow experiment `curves` (so every point of the figure is a logged value); then reads their
`val/loss` histories back and draws them (PNG + PDF) with a summary table: the best validation loss, the
step it came at, the first step within 5 % / 2 % of it, and why the run stopped.

    python bench/learning_curves.py                       # all six curves, two at a time (one per core)
    python bench/learning_curves.py --plot-only           # redraw from the runs already in the store
    python bench/learning_curves.py --models rnn_shallow --max-steps 640
    python bench/learning_curves.py --plot-only --experiment motorsweep:claims,curves  # the study's seed 0
                                                          # beside the longer curves

An "epoch" is 32 batches of 128 windows, so the curve has a point every 32 steps.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

CURVES = [  # (model, loss), the slowest first so they start at once
    ("encdec_diag_birnn_skip", "tv_mse"),
    ("encdec_diag_birnn_skip", "mse"),
    ("ffnn_shallow", "tv_mse"),
    ("rnn_shallow", "tv_mse"),
    ("lstm_shallow", "tv_mse"),
    ("cnn_shallow", "tv_mse"),
]
STEPS_PER_EPOCH = 32  # trainer=study: windows_per_epoch 4096 / batch_size 128


def overrides(model: str, loss: str, args) -> list[str]:
    epochs = max(1, args.max_steps // STEPS_PER_EPOCH)
    return [
        f"model={model}",
        f"loss={loss}",
        f"dataset={args.dataset}",
        "trainer=study",
        f"trainer.epochs={epochs}",
        *([f"trainer.patience={args.patience}"] if args.patience is not None else []),
        *([f"trainer.lr_schedule={args.schedule}"] if args.schedule is not None else []),
        "trainer.threads=1",
        "trainer.progress=false",
        f"window={args.window}",
        f"target={args.target}",
        f"seed={args.seed}",
        "eval.max_experiments=1",
        f"mlflow.experiment={args.experiment.split(',')[0].partition(':')[0]}",
    ]


def train_all(args) -> None:
    """Run the curves as separate processes, `args.jobs` at a time; each prints its epochs to a log."""
    log_dir = Path(args.out) / "logs"
    log_dir.mkdir(parents=True, exist_ok=True)
    todo = [c for c in CURVES if not args.models or c[0] in args.models]
    running: list[tuple[subprocess.Popen, str, float]] = []
    t0 = time.time()
    while todo or running:
        while todo and len(running) < args.jobs:
            model, loss = todo.pop(0)
            name = f"{model}-{loss}"
            cmd = [sys.executable, "-m", "motorsweep", *overrides(model, loss, args)]
            log = open(log_dir / f"{name}.log", "w")
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
            running.append((proc, name, time.time()))
            print(f"[{time.time() - t0:6.0f} s] start {name} (log {log.name})", flush=True)
        time.sleep(5)
        for item in list(running):
            proc, name, started = item
            if proc.poll() is not None:
                running.remove(item)
                print(
                    f"[{time.time() - t0:6.0f} s] done  {name}: exit {proc.returncode} "
                    f"in {time.time() - started:.0f} s",
                    flush=True,
                )


def histories(args) -> list[dict]:
    """Per curve the newest finished run's val/loss and epoch times: steps, seconds, loss arrays."""
    import numpy as np
    from mlflow.tracking import MlflowClient

    from motorsweep import paths, record, tracking

    tracking.configure(args.tracking_uri or paths.default_tracking_uri())
    client = MlflowClient()
    out = []
    for entry in args.experiment.split(","):
        experiment, _, sweep = entry.partition(":")
        sweep = sweep or args.sweep
        for model, loss in CURVES:
            if args.models and model not in args.models:
                continue
            where = (
                f"tags.`{record.MODEL_TAG}` = '{model}' and tags.`{record.LOSS_TAG}` = '{loss}'"
                f" and tags.`{record.DATASET_TAG}` = '{args.dataset}' and params.seed = '{args.seed}'"
                f" and tags.`{record.MODE_TAG}` = 'train'"
            )
            if sweep:
                where += f" and tags.`{record.SWEEP_TAG}` = '{sweep}'"
            rows = tracking.runs_frame(experiment, filter_string=where)
            rows = [r for r in rows if r["status"] == "FINISHED"]
            if not rows:
                print(f"no finished curve for {model} {loss} in experiment {experiment}")
                continue
            run = rows[0]  # newest first
            val = sorted(client.get_metric_history(run["run_id"], "val/loss"), key=lambda m: m.step)
            times = {m.step: m.value for m in client.get_metric_history(run["run_id"], "epoch_time_s")}
            epochs = np.array([m.step for m in val])
            params = run["params"]
            cap = int(params.get("trainer.epochs", 0)) * STEPS_PER_EPOCH
            schedule = f"{params.get('trainer.lr_schedule')} {cap}"
            out.append(
                {
                    "model": model,
                    "loss": loss,
                    "schedule": schedule,  # e.g. "cosine 640": the schedule and its step cap
                    "experiment": experiment,
                    "run_id": run["run_id"],
                    "steps": epochs * STEPS_PER_EPOCH,
                    "seconds": np.cumsum([times.get(int(e), np.nan) for e in epochs]),
                    "val": np.array([m.value for m in val]),
                    "stopped": run["tags"].get(record.STOPPED_TAG, ""),
                }
            )
    return out


def summarise(curves: list[dict]) -> list[dict]:
    """Best loss, its step, and the first step within 5 % and 2 % of the best, per curve."""
    import numpy as np

    rows = []
    for c in curves:
        best = float(np.min(c["val"]))
        within = {p: int(c["steps"][np.argmax(c["val"] <= best * (1 + p / 100))]) for p in (5, 2)}
        rows.append(
            {
                "curve": f"{c['model']} {c['loss']}, {c['schedule']}",
                "best_val": best,
                "best_step": int(c["steps"][int(np.argmin(c["val"]))]),
                "steps_within_5pct": within[5],
                "steps_within_2pct": within[2],
                "steps_run": int(c["steps"][-1]),
                "seconds_run": float(c["seconds"][-1]),
                "stopped": c["stopped"],
                "run_id": c["run_id"],
            }
        )
    return rows


def draw(curves: list[dict], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    experiments = list(dict.fromkeys(c["experiment"] for c in curves))
    styles = {e: ("-", "--", ":", "-.")[k % 4] for k, e in enumerate(experiments)}
    for c in curves:
        name = f"{c['model']} ({c['loss']}, {c['schedule']} steps)"
        style = dict(marker=".", linestyle=styles.get(c["experiment"], "-"), label=name)
        axes[0].plot(c["steps"], c["val"], **style)
        axes[1].plot(c["seconds"], c["val"], **style)
    xlabels = ("optimiser steps (batch 128)", "training wall-seconds (1 thread, machine shared)")
    for ax, xlabel in zip(axes, xlabels, strict=True):
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("validation loss (normalised units)")
        ax.grid(True, which="both", alpha=0.3)
    axes[1].set_xscale("log")
    axes[1].legend(loc="center left", bbox_to_anchor=(1.02, 0.5), fontsize=8)
    fig.suptitle("Learning curves on the cpu dataset (target=all, W = 100)")
    fig.tight_layout()
    paths = [out / "learning_curves.png", out / "learning_curves.pdf"]
    for p in paths:
        fig.savefig(p, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return paths


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--dataset", default="cpu")
    p.add_argument("--models", nargs="*", default=[], help="only these model keys")
    p.add_argument("--max-steps", type=int, default=2048, help="step cap of each curve (the study's is 640)")
    p.add_argument("--patience", type=int, default=None, help="early-stopping patience in epochs (study's)")
    p.add_argument("--schedule", default=None, help="trainer.lr_schedule of the curves (study's: cosine)")
    p.add_argument("--sweep", default=None, help="with --plot-only: only runs of this sweep (e.g. claims)")
    p.add_argument("--window", type=int, default=100)
    p.add_argument("--target", default="all")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jobs", type=int, default=2, help="curves trained at once (one thread each)")
    p.add_argument("--experiment", default="curves",
                   help="MLflow experiment(s), comma-separated to overlay; NAME:SWEEP: one sweep's runs")
    p.add_argument("--tracking-uri", default=None)
    p.add_argument("--out", default=None, help="output folder (default: <root>/reports/curves)")
    p.add_argument("--plot-only", action="store_true", help="draw from the runs already in the store")
    args = p.parse_args(argv)

    from motorsweep import paths

    args.out = args.out or str(paths.reports_dir() / "curves")
    Path(args.out).mkdir(parents=True, exist_ok=True)
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
    if not args.plot_only:
        train_all(args)
    curves = histories(args)
    if not curves:
        print("no curves to draw")
        return 1
    rows = summarise(curves)
    lines = [
        "| curve | best val loss | at step | first step within 5 % | within 2 % | steps run | s run "
        "| stopped |",
        "|:---|---:|---:|---:|---:|---:|---:|:---|",
    ]
    lines += [
        f"| {r['curve']} | {r['best_val']:.4g} | {r['best_step']} | {r['steps_within_5pct']} | "
        f"{r['steps_within_2pct']} | {r['steps_run']} | {r['seconds_run']:.0f} | {r['stopped']} |"
        for r in rows
    ]
    (Path(args.out) / "learning_curves.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    for path in draw(curves, Path(args.out)):
        print(f"wrote {path}")
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
