"""Seeded reference profiles: piecewise-linear speed and load references as knot lists.

One experiment draws, from `numpy.random.default_rng(seed)`, an independent speed profile and load profile
(reference §2): 5 to 15 set-points, speed uniform in +-70 Hz electrical (x 2 pi, rad/s), load uniform in
+-120 % of T_nom (N*m), each held U(1, 5) s, ramps between set-points log-uniform in [0.25 ms, 1 s]
(skewed towards short ones), linear interpolation. Both start from 0 at t = 0 (motor at rest, no load)
and the cycle of set-points repeats until the experiment's duration.

The kernel gets knots (time, value) instead of sampled arrays, so memory does not grow with the control
rate and a 0.25 ms ramp stays a 0.25 ms ramp.
"""

from __future__ import annotations

import math

import numpy as np

from .params import MotorParams, ProfileParams


def _one_profile(rng: np.random.Generator, p: ProfileParams, amplitude: float, duration_s: float):
    """Knot times (s) and values for one reference covering [0, duration_s]: float64 (K,), (K,)."""
    n = int(rng.integers(p.n_setpoints_min, p.n_setpoints_max + 1))
    values = rng.uniform(-amplitude, amplitude, n)
    holds = rng.uniform(p.hold_min_s, p.hold_max_s, n)
    ramps = np.exp(rng.uniform(math.log(p.ramp_min_s), math.log(p.ramp_max_s), n))
    cycle = float(np.sum(holds + ramps))
    n_cycles = int(math.ceil(duration_s / cycle)) + 1
    # Knots: (0, 0), then per set-point: end of ramp, end of hold.
    seg = np.empty(2 * n)
    seg[0::2] = ramps
    seg[1::2] = holds
    dt = np.tile(seg, n_cycles)
    t = np.concatenate(([0.0], np.cumsum(dt)))
    v = np.concatenate(([0.0], np.repeat(np.tile(values, n_cycles), 2)))
    keep = int(np.searchsorted(t, duration_s, side="left")) + 1  # first knot at or past the end
    return t[:keep], v[:keep]


def draw_profiles(seed: int, p: ProfileParams, motor: MotorParams, duration_s: float):
    """Speed and load knots of one experiment.

    Returns (t_speed, speed, t_load, load): float64 arrays; speed electrical rad/s, load N*m. The speed
    profile is drawn first, then the load profile, from the same Generator.
    """
    rng = np.random.default_rng(seed)
    t_s, v_s = _one_profile(rng, p, 2.0 * math.pi * p.speed_max_hz, duration_s)
    t_l, v_l = _one_profile(rng, p, p.load_max_frac * motor.T_nom, duration_s)
    return t_s, v_s, t_l, v_l


def check_knots(ref, duration_s: float, name: str = "references"):
    """Validate user knots (t_speed, speed, t_load, load); return them as float64 arrays.

    ValueError naming `name` if a pair has different lengths, fewer than 2 knots, times that do not start
    at 0, do not increase strictly or end before duration_s, or non-finite values.
    """
    try:
        t_s, v_s, t_l, v_l = (np.asarray(a, dtype=np.float64) for a in ref)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: expected (t_speed, speed, t_load, load) arrays: {e}") from None
    for what, t, v in (("speed", t_s, v_s), ("load", t_l, v_l)):
        if t.ndim != 1 or t.shape != v.shape or len(t) < 2:
            raise ValueError(f"{name}: {what} knots need two 1-D arrays of equal length >= 2")
        if not (np.isfinite(t).all() and np.isfinite(v).all()):
            raise ValueError(f"{name}: {what} knots contain NaN or inf")
        if t[0] != 0.0 or np.any(np.diff(t) <= 0) or t[-1] < duration_s:
            raise ValueError(f"{name}: {what} knot times must start at 0, increase strictly and reach "
                             f"duration_s={duration_s} (they span {t[0]}..{t[-1]})")
    return t_s, v_s, t_l, v_l


def pack_knots(knots: list[tuple[np.ndarray, np.ndarray]]):
    """Pad per-experiment knot lists into (n, K) arrays; padding repeats the last knot (never reached)."""
    k_max = max(len(t) for t, _ in knots)
    n = len(knots)
    tt = np.empty((n, k_max))
    vv = np.empty((n, k_max))
    for i, (t, v) in enumerate(knots):
        tt[i, : len(t)] = t
        tt[i, len(t):] = t[-1] + 1e9  # past any duration
        vv[i, : len(v)] = v
        vv[i, len(v):] = v[-1]
    return tt, vv


def evaluate(t_knots: np.ndarray, v_knots: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The piecewise-linear reference at times `t` (for tests and plots)."""
    return np.interp(t, t_knots, v_knots)
