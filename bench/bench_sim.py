"""Simulator throughput: simulated motor-seconds per wall-second, JIT compile time, peak memory.

    python bench/bench_sim.py [--batch 32] [--duration 60] [--threads 2] [--paper-chunk]

Prints (does not assert) the figures issue 2 asks for:
  * cold JIT compile time (a subprocess with an empty numba cache) and the warm first call (cache load);
  * motor-s per wall-s on one chunk, 1 thread and `--threads` threads, excluding the compile; also
    motor-s per CPU-s, which stays meaningful when other jobs share the cores (the load average is shown);
  * peak RSS of the process while simulating the chunk (`--paper-chunk`: one 10 x 1200 s chunk of the
    100-h `sim` dataset, ~110 MB of output).
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time

COLD = (
    "import time; t = time.perf_counter(); from motorsweep.sim import sim_config, simulate; "
    "t1 = time.perf_counter(); simulate(sim_config(), [0], 0.02); "
    "print(f'{t1 - t:.2f} {time.perf_counter() - t1:.2f}')"
)


def rss_mib() -> float:
    """Current resident set size of this process, MiB (Linux /proc)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def cold_compile_s() -> tuple[float, float]:
    """(import s, first-call s) in a fresh interpreter whose numba cache is empty."""
    with tempfile.TemporaryDirectory() as d:
        env = {**os.environ, "NUMBA_CACHE_DIR": d}
        cmd = [sys.executable, "-c", COLD]
        out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True)
    a, b = out.stdout.split()
    return float(a), float(b)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=32, help="experiments per simulate() call (one chunk)")
    ap.add_argument("--duration", type=float, default=60.0, help="seconds per experiment")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--paper-chunk", action="store_true", help="also one 10 x 1200 s chunk (memory)")
    args = ap.parse_args()

    import numba

    from motorsweep.sim import SIM_VERSION, sim_config, simulate

    cfg = sim_config()
    dt_us = 1e6 / (cfg.controller.control_hz * cfg.integration.substeps)
    imp, comp = cold_compile_s()
    t0 = time.perf_counter()
    simulate(cfg, [0], 0.02)
    warm = time.perf_counter() - t0
    print(f"sim {SIM_VERSION}: JIT compile {comp:.2f} s cold (import {imp:.2f} s), "
          f"{warm:.2f} s with numba's cache warm")

    runs = [(t, args.batch, args.duration) for t in sorted({1, args.threads})]
    if args.paper_chunk:
        runs.append((args.threads, 10, 1200.0))
    for threads, batch, duration in runs:
        numba.set_num_threads(threads)
        seeds = list(range(1000, 1000 + batch))
        rss0 = rss_mib()
        load = os.getloadavg()[0]
        t0, c0 = time.perf_counter(), time.process_time()
        x = simulate(cfg, seeds, duration, chunk_size=batch)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        motor_s = batch * duration
        plural = "s" if threads > 1 else ""
        print(f"sim: {motor_s / wall:.0f} motor-s per wall-s (batch {batch} x {duration:g} s, {threads} "
              f"thread{plural}, dt={dt_us:.1f} us RK4 at {cfg.controller.control_hz:g} Hz control) "
              f"in {wall:.2f} s; {motor_s / cpu:.0f} motor-s per CPU-s; load avg {load:.1f}")
        print(f"sim: output {x.nbytes / 2**20:.0f} MiB, RSS before {rss0:.0f} MiB, "
              f"peak RSS {peak_rss_mib():.0f} MiB")
        del x
        if threads == args.threads and batch == args.batch:
            rate = motor_s / wall
    print(f"sim: at that {args.threads}-thread rate the paper's 100 h take {100 * 3600 / rate / 60:.1f} min")


if __name__ == "__main__":
    main()
