"""Data benchmarks (printed, not asserted): generation rate and peak memory, windows per second.

    python bench/bench_data.py                 # generate `cpu` (4 h) fresh, then serve windows from it
    python bench/bench_data.py --dataset tiny  # generation figures for another dataset config
    python bench/bench_data.py --full          # generation of the paper-scale `sim` set (100 h, minutes)

Generation runs `python -m motorsweep.data generate` in a child process into a temporary root (so it
really generates), and reads the child's peak RSS from wait4(). Windows per second: batches of 512
windows of W=100 from the `cpu` training split, shuffled, num_workers=0, through (a) a plain
DataLoader over WindowDataset (one item at a time, default collate) and (b) batched_loader (one
gather per batch). The machine may be shared: rerun for stable figures.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def bench_generation(dataset: str, root: Path, overrides: list[str]) -> dict:
    """Generate `dataset` into `root` in a child process; wall time, motor-s/s and peak RSS."""
    env = dict(os.environ, MOTORSWEEP_HOME=str(root))
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "motorsweep.data", "generate", f"dataset={dataset}",
                             *overrides], env=env, cwd=root, stdout=subprocess.PIPE, text=True)
    out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"generation of {dataset} failed (exit {proc.returncode})")
    path = Path(out.strip().splitlines()[-1])
    m = json.loads((path / "manifest.json").read_text())
    motor_s = sum(e["n_samples"] for e in m["experiments"]) / m["sample_rate_hz"]
    gen_wall = m["generator"]["wall_s"]
    return {
        "dataset": dataset, "path": path, "experiments": len(m["experiments"]), "hours": motor_s / 3600,
        "gib": sum(e["bytes"] for e in m["experiments"]) / 2**30, "wall_s": wall, "generate_s": gen_wall,
        "motor_s_per_s": motor_s / gen_wall, "motor_s_per_s_incl_start": motor_s / wall,
        "peak_rss_mib": usage.ru_maxrss / 1024,  # Linux: kilobytes
    }


def bench_windows(path: Path, window: int = 100, batch_size: int = 512, seconds: float = 4.0) -> dict:
    """Windows per second from the training split of the dataset at `path`."""
    import torch
    from torch.utils.data import DataLoader

    from motorsweep.data import Normaliser, WindowDataset, batched_loader, normalised_arrays, open_dataset
    from motorsweep.signals import INPUTS, TARGETS, channel_index

    torch.set_num_threads(1)
    ds = open_dataset(path)
    t0 = time.perf_counter()
    norm = Normaliser.fit(ds.arrays("train"), ds.channels)
    arrays = normalised_arrays(ds, "train", norm)
    windows = WindowDataset(arrays, channel_index(INPUTS), channel_index(TARGETS), window)
    setup = time.perf_counter() - t0

    def rate(loader) -> float:
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            for x, y in loader:
                n += x.shape[0]
                x.sum(), y.sum()  # touch the batch as a training step would
                if time.perf_counter() - t0 > seconds:
                    break
        return n / (time.perf_counter() - t0)

    g = torch.Generator().manual_seed(0)
    per_item = rate(DataLoader(windows, batch_size=batch_size, shuffle=True, num_workers=0, generator=g))
    bulk = rate(batched_loader(windows, batch_size, shuffle=True, generator=g))
    return {"windows": len(windows), "setup_s": setup, "per_item": per_item, "batched": bulk,
            "hours": ds.hours("train")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", default="cpu", help="dataset config to time generation of (default cpu)")
    ap.add_argument("--full", action="store_true", help="time generation of the 100-h `sim` set instead")
    ap.add_argument("--root", type=Path, default=None, help="output root (default: a temporary one, removed)")
    ap.add_argument("--seconds", type=float, default=4.0, help="seconds per windows measurement")
    ap.add_argument("overrides", nargs="*", help="Hydra overrides for the generated dataset")
    args = ap.parse_args()
    dataset = "sim" if args.full else args.dataset

    tmp = None if args.root else Path(tempfile.mkdtemp(prefix="bench_data_"))
    root = args.root or tmp
    try:
        print(f"generating {dataset} into {root} ...", flush=True)
        g = bench_generation(dataset, root, args.overrides)
        print(f"generation  {g['dataset']}: {g['experiments']} experiments, {g['hours']:.2f} h, "
              f"{g['gib']:.2f} GiB on disk")
        print(f"            {g['generate_s']:.1f} s generating ({g['wall_s']:.1f} s with start-up and "
              f"numba load): {g['motor_s_per_s']:,.0f} motor-s/s ({g['motor_s_per_s_incl_start']:,.0f} "
              f"incl. start-up); peak RSS {g['peak_rss_mib']:,.0f} MiB")
        path = g["path"] if dataset == "cpu" and not args.overrides else None
        if path is None:
            print("generating cpu for the windows benchmark ...", flush=True)
            path = bench_generation("cpu", root, [])["path"]
        w = bench_windows(path, seconds=args.seconds)
        print(f"windows     cpu train split ({w['hours']:.2f} h, {w['windows']:,} windows of W=100), "
              f"batch 512, shuffle, num_workers=0; set-up (fit + normalise) {w['setup_s']:.2f} s")
        print(f"            DataLoader(WindowDataset)  {w['per_item']:>12,.0f} windows/s")
        print(f"            batched_loader             {w['batched']:>12,.0f} windows/s")
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
