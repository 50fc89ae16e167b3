"""Simulator throughput: simulated motor-seconds per wall-second, JIT compile time, peak memory.

    python bench/bench_sim.py [--batch 32] [--duration 60] [--threads 2]

Prints (not asserts) the numbers issue 2 asks for. The first call's time is the JIT compile, or loading
numba's on-disk cache when it is warm (both printed as such); it is excluded from the rate.
"""

from __future__ import annotations

import argparse
import resource
import time


def rss_mib() -> float:
    """Current resident set size of this process, MiB (Linux /proc)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=32, help="experiments per simulate() call (one chunk)")
    ap.add_argument("--duration", type=float, default=60.0, help="seconds per experiment")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()

    import numba

    from motorsweep.sim import SIM_VERSION, sim_config, simulate

    cfg = sim_config()
    dt_us = 1e6 / (cfg.controller.control_hz * cfg.integration.substeps)
    t0 = time.perf_counter()
    simulate(cfg, [0], 0.02)
    first = time.perf_counter() - t0
    print(f"sim {SIM_VERSION}: first call {first:.2f} s (JIT compile or numba cache load; cache=True)")

    for threads in sorted({1, args.threads}):
        numba.set_num_threads(threads)
        seeds = list(range(1000, 1000 + args.batch))
        rss0 = rss_mib()
        t0 = time.perf_counter()
        x = simulate(cfg, seeds, args.duration, chunk_size=args.batch)
        wall = time.perf_counter() - t0
        rate = args.batch * args.duration / wall
        print(f"sim: {rate:.0f} motor-s per wall-s (batch {args.batch} x {args.duration:g} s, "
              f"{threads} thread{'s' if threads > 1 else ''}, dt={dt_us:.1f} us RK4, "
              f"control {cfg.controller.control_hz:g} Hz) in {wall:.2f} s")
        print(f"sim: output {x.nbytes / 2**20:.0f} MiB, RSS before {rss0:.0f} MiB, "
              f"peak RSS {peak_rss_mib():.0f} MiB")
        del x
    hours = 100.0
    print(f"sim: at the {args.threads}-thread rate the paper's {hours:g} h take "
          f"{hours * 3600 / rate / 60:.1f} min")


if __name__ == "__main__":
    main()
