"""The limit cycle of the load law near standstill, and how much of each dataset it touches.

    python bench/sim_load_cycle.py [--datasets tiny,cpu,sim] [--seconds 6]

The load is T_load = load_ref·Ω/√(Ω² + ε²). With a negative set-point it drives the motion, and near
Ω = 0 its slope |load_ref|·ε²/(Ω² + ε²)^1.5 can exceed the speed loop's proportional gain (J·2ξω0 per
mechanical rad/s): the speed set-point is then unstable and speed and torque swing for as long as the
pair holds. Prints (asserts nothing):
  * per held (speed set-point, load set-point) pair, simulated from rest for `--seconds` s: the range of
    speed and torque over its last half;
  * per dataset config, from its seeded reference profiles alone (no simulation): the experiments and
    the seconds in which both set-points hold still inside that unstable region, and the share of the
    samples that pass through it (ramps included).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from motorsweep.data.generate import load_dataset_config
from motorsweep.data.seeds import experiment_seed
from motorsweep.signals import CHANNELS
from motorsweep.sim import sim_config, simulate
from motorsweep.sim.profiles import draw_profiles, evaluate

RATE_HZ = 250  # the stored channels' rate


def unstable(cfg, speed_ref_el: np.ndarray, load_ref: np.ndarray) -> np.ndarray:
    """Where the held pair is an unstable equilibrium: the load's slope at the set-point beats the speed
    loop's gain (both in N·m per mechanical rad/s)."""
    m, eps = cfg.motor, cfg.load.speed_eps
    gain = m.J * 2 * cfg.controller.speed_xi * cfg.controller.speed_omega0
    w = speed_ref_el / m.pole_pairs
    return (load_ref < 0) & (np.abs(load_ref) * eps**2 / (w**2 + eps**2) ** 1.5 > gain)


def held_pairs(cfg, seconds: float) -> None:
    col = {c: i for i, c in enumerate(CHANNELS)}
    print(f"held pairs, simulated {seconds:g} s from rest (last half):")
    print("  speed_ref (rad/s el)  load_ref (N·m) | speed (rad/s el)    torque (N·m)   unstable")
    for speed in (1.07, 3.0, 5.0, 10.0):
        for load in (-25.0, -5.0, 25.0):
            ref = (np.array([0, 0.5, seconds]), np.array([0, speed, speed]),
                   np.array([0, 0.5, 1.0, seconds]), np.array([0, 0, load, load]))  # fmt: skip
            y = simulate(cfg, [0], seconds, references=[ref])[0, -int(seconds * RATE_HZ / 2):].astype(float)
            w, t = y[:, col["omega_r"]], y[:, col["torque"]]
            flag = bool(unstable(cfg, np.array(speed), np.array(load)))
            print(f"  {speed:20.2f}  {load:14.1f} | {w.min():7.1f} .. {w.max():6.1f}   "
                  f"{t.min():6.1f} .. {t.max():5.1f}   {flag}")  # fmt: skip


def coverage(cfg, name: str) -> None:
    dc = load_dataset_config(name)
    t = np.arange(int(dc.duration_s * RATE_HZ)) / RATE_HZ
    held_s, held_exps, passing = 0.0, 0, 0.0
    for i in range(dc.n_experiments):
        ts, vs, tl, vl = draw_profiles(experiment_seed(dc.seed, i), cfg.profile, cfg.motor, dc.duration_s)
        s, load = evaluate(ts, vs, t), evaluate(tl, vl, t)
        bad = unstable(cfg, s, load)
        still = np.r_[True, np.abs(np.diff(s)) < 1e-9] & np.r_[True, np.abs(np.diff(load)) < 1e-9]
        held = bad & still
        held_s += held.sum() / RATE_HZ
        held_exps += bool(held.any())
        passing += bad.mean() / dc.n_experiments
    share = held_s / (dc.n_experiments * dc.duration_s)
    print(f"  {name:5s} {held_exps:3d} of {dc.n_experiments:3d} experiments hold a pair there: "
          f"{held_s:7.1f} s ({100 * share:.2f} % of the samples); {100 * passing:.2f} % pass through it")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--datasets", default="tiny,cpu,sim")
    ap.add_argument("--seconds", type=float, default=6.0)
    args = ap.parse_args()
    t0 = time.perf_counter()
    cfg = sim_config()
    m, eps = cfg.motor, cfg.load.speed_eps
    gain = m.J * 2 * cfg.controller.speed_xi * cfg.controller.speed_omega0
    edge = ((25.0 * eps**2 / gain) ** (2 / 3) - eps**2) ** 0.5 * m.pole_pairs
    print(f"speed loop gain {gain:.3f} N·m per mechanical rad/s; the load's slope at standstill at -25 N·m "
          f"{25.0 / eps:.1f}; unstable there within ±{edge:.2f} rad/s electrical")
    held_pairs(cfg, args.seconds)
    print("dataset configs, from their reference profiles (both set-points still, inside the region):")
    for name in args.datasets.split(","):
        coverage(cfg, name)
    print(f"({time.perf_counter() - t0:.1f} s; load average {' '.join(f'{x:.2f}' for x in os.getloadavg())})")


if __name__ == "__main__":
    main()
