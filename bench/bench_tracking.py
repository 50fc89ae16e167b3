"""What MLflow tracking costs a run: per-epoch metric logging, run start, model logging.

    python bench/bench_tracking.py            # SQLite store in a temporary folder
    python bench/bench_tracking.py --http     # also against a local `mlflow server` (starts one)

Prints one line per figure, e.g. `tracking: log_metrics per epoch 3.1 ms (sqlite)`. The issue's target:
logging under 1 % of an epoch's time on the CPU-scale dataset.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import socket
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

t0 = time.perf_counter()
from motorsweep import record, tracking  # noqa: E402  (timed: part of every run's fixed cost)

IMPORT_S = time.perf_counter() - t0

EPOCH_METRICS = ("train/loss", "val/loss", "lr", "throughput", "epoch_time_s", "grad_norm")


def params(n: int = 80) -> dict[str, str]:
    """About the size of a flattened motorsweep config."""
    return {f"group{i // 10}.key{i % 10}": f"value-{i}" for i in range(n)}


def median_ms(samples: list[float]) -> str:
    return f"{1000 * statistics.median(samples):.1f} ms"


def bench_store(label: str, uri: str, repeats: int = 50) -> None:
    import torch

    t = time.perf_counter()
    tracking.configure(uri)
    exp_id = tracking.ensure_experiment("bench")
    elapsed = [time.perf_counter() - t]
    print(f"tracking: configure + ensure_experiment {median_ms(elapsed)} ({label}, new experiment)")

    starts = []
    for i in range(10):
        t = time.perf_counter()
        with tracking.RunLogger(exp_id, f"start-{i}", {record.MODEL_TAG: "lstm"}) as run:
            run.log_params(params())
            starts.append(time.perf_counter() - t)
    print(f"tracking: create run + log 80 params {median_ms(starts)} ({label}, median of 10)")

    with tracking.RunLogger(exp_id, "epochs", {}) as run:
        epochs = []
        for epoch in range(repeats):
            values = {k: 1.0 / (epoch + 1 + j) for j, k in enumerate(EPOCH_METRICS)}
            t = time.perf_counter()
            run.log_metrics(values, step=epoch)
            epochs.append(time.perf_counter() - t)
    worst = sorted(epochs)[int(0.9 * len(epochs))]
    print(f"tracking: log_metrics per epoch {median_ms(epochs)} ({label}, {len(EPOCH_METRICS)} metrics, "
          f"median of {repeats}; p90 {1000 * worst:.1f} ms)")

    model = torch.nn.LSTM(3, 64, num_layers=2, batch_first=True)  # ~50k parameters
    saves = []
    for i in range(4):
        with tracking.RunLogger(exp_id, f"model-{i}", {}) as run:
            t = time.perf_counter()
            run.log_model(model)
            saves.append(time.perf_counter() - t)
    print(f"tracking: log_model small LSTM {median_ms(saves[1:])} ({label}, median of 3 after a first "
          f"{1000 * saves[0]:.0f} ms)")


def start_server(folder: Path) -> tuple[subprocess.Popen, str]:
    """`mlflow server` on a free port, its SQLite file put in WAL mode first (as `configure` does)."""
    with contextlib.closing(sqlite3.connect(folder / "server.db")) as con:
        con.execute("PRAGMA journal_mode=WAL")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cmd = [str(Path(sys.executable).with_name("mlflow")), "server", "--host", "127.0.0.1",
           "--port", str(port), "--workers", "1", "--backend-store-uri", f"sqlite:///{folder / 'server.db'}",
           "--artifacts-destination", str(folder / "server_artifacts")]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            urllib.request.urlopen(url + "/health", timeout=2).close()
            return proc, url
        except OSError:
            time.sleep(0.3)
    os.killpg(proc.pid, signal.SIGTERM)
    raise RuntimeError("mlflow server did not start")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--http", action="store_true", help="also time a local mlflow server")
    parser.add_argument("--repeats", type=int, default=50, help="log_metrics calls to time")
    args = parser.parse_args()
    print(f"tracking: import motorsweep.tracking {IMPORT_S:.2f} s")
    with tempfile.TemporaryDirectory(prefix="bench_tracking_") as tmp:
        folder = Path(tmp)
        bench_store("sqlite", f"sqlite:///{folder / 'mlflow.db'}", args.repeats)
        if args.http:
            proc, url = start_server(folder)
            try:
                bench_store("http", url, args.repeats)
            finally:
                os.killpg(proc.pid, signal.SIGTERM)
                proc.wait(timeout=30)


if __name__ == "__main__":
    main()
