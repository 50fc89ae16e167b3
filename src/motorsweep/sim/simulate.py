"""The batched simulator API: seeds in, (n_experiments, n_samples, len(CHANNELS)) float32 out.

Logging (see LoggingParams.mode): by default every channel is the **average over each 4 ms interval**
(u_d, u_q, omega_s, speed_ref, load_ref are piecewise constant per control period, so their mean is
exact; i_d, i_q, omega_r and torque use the trapezoid rule over the RK4 steps). mode="sample" stores the
instantaneous value at the end of each interval instead. u_d/u_q are the drive's command, applied to the
motor one control period after it was computed; with the optional dead-time effect (PlantEffects) the
motor gets the command plus the inverter's dead-time error, and the log still holds the command.

Memory is per call: the output array plus a few knot arrays, so the data pipeline can stream chunks.

The drive is described in controller.py, the motor model in plant.py, the time stepping in kernel.py.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np

from motorsweep.signals import CHANNELS

from . import kernel as K
from . import plant as P
from .controller import controller_constants
from .params import MotorParams, PlantEffects, SimConfig, validate, validate_effects, validate_motor
from .profiles import check_knots, draw_profiles, pack_knots

# Bump whenever the simulator's numbers change (datasets hash it).
SIM_VERSION = "1.2.0"


def plant_vector(m: MotorParams, effects: PlantEffects | None = None) -> np.ndarray:
    """The kernel's per-experiment plant parameters, float64 (N_PLANT,) (layout in plant.py)."""
    v = np.zeros(P.N_PLANT)
    if effects is not None:
        e = effects
        v[P.P_DT_U], v[P.P_DT_I] = e.dead_time_v, e.dead_time_band_a
        v[P.P_TH] = 1.0 if e.thermal else 0.0
        v[P.P_T0], v[P.P_TAMB], v[P.P_TREF] = e.temp_start_c, e.temp_ambient_c, e.temp_ref_c
        v[P.P_TAU_TH], v[P.P_RTH], v[P.P_ALPHA] = e.thermal_tau_s, e.thermal_r_k_per_w, e.alpha_per_k
    else:
        v[P.P_DT_I] = v[P.P_TAU_TH] = 1.0  # never used while off; kept non-zero
    v[P.P_RS], v[P.P_RR], v[P.P_LM] = m.Rs, m.Rr, m.Lm
    v[P.P_LSS], v[P.P_LSR] = m.L_sigma_s, m.L_sigma_r
    v[P.P_NP], v[P.P_J] = m.pole_pairs, m.J
    v[P.P_BV], v[P.P_TC] = m.friction_viscous, m.friction_coulomb
    if m.saturation:
        v[P.P_SAT] = 1.0
        k1, k2 = m.psi_knee_low, m.psi_knee_high
        # curve through the rated point (psi_nom, psi_nom/Lm), see plant.py
        c2 = (m.psi_nom / m.Lm - m.psi_nom / m.Lm_unsat) / (m.psi_nom - k1) ** 2
        v[P.P_LU_INV], v[P.P_K1], v[P.P_K2] = 1.0 / m.Lm_unsat, k1, k2
        v[P.P_C2], v[P.P_C3] = c2, 4.0 * c2 / (k2 - k1)
    return v


def run_vector(cfg: SimConfig) -> np.ndarray:
    """The kernel's load, integration and logging settings, float64 (N_RUN,)."""
    v = np.empty(K.N_RUN)
    v[K.R_LOAD_EPS] = cfg.load.speed_eps
    v[K.R_LOAD_CLIP] = cfg.load.clip_fraction if cfg.load.clip_to_drive else 0.0
    v[K.R_SUBSTEPS] = cfg.integration.substeps
    v[K.R_PER_LOG] = round(cfg.controller.control_hz / cfg.logging.rate_hz)
    v[K.R_LOG_AVG] = 1.0 if cfg.logging.mode == "average" else 0.0
    return v


def n_samples(cfg: SimConfig, duration_s: float) -> int:
    """Logged samples for `duration_s` seconds (rounded to whole log intervals)."""
    return int(round(duration_s * cfg.logging.rate_hz))


def _check_effects(effects, n):
    if effects is None:
        return
    if len(effects) != n:
        raise ValueError(f"simulate: effects has {len(effects)} entries for {n} seeds")
    for i, e in enumerate(effects):
        if not isinstance(e, PlantEffects):
            raise ValueError(f"simulate: effects[{i}] is a {type(e).__name__}, expected PlantEffects")
        validate_effects(e, prefix=f"effects[{i}]")


def _check_args(cfg, seeds, duration_s, motors):
    if not isinstance(duration_s, (int, float)) or not math.isfinite(duration_s) or duration_s <= 0:
        raise ValueError(f"simulate: duration_s={duration_s!r} is invalid: must be a finite number > 0")
    if n_samples(cfg, duration_s) < 1:
        raise ValueError(f"simulate: duration_s={duration_s!r} is shorter than one log interval "
                         f"(1/{cfg.logging.rate_hz} s)")
    for s in seeds:
        if not isinstance(s, (int, np.integer)) or s < 0:
            raise ValueError(f"simulate: seed {s!r} is invalid: seeds are non-negative integers")
    if motors is not None:
        if len(motors) != len(seeds):
            raise ValueError(f"simulate: motors has {len(motors)} entries for {len(seeds)} seeds")
        for i, m in enumerate(motors):
            if not isinstance(m, MotorParams):
                raise ValueError(f"simulate: motors[{i}] is a {type(m).__name__}, expected MotorParams")
            validate_motor(m, prefix=f"motors[{i}]")


def run_chunk(cfg: SimConfig, seeds: Sequence[int], duration_s: float,
              motors: Sequence[MotorParams] | None = None, with_diag: bool = False,
              knots: list | None = None, out: np.ndarray | None = None,
              effects: Sequence[PlantEffects] | None = None, aux_out: np.ndarray | None = None):
    """One kernel call for `seeds`; returns (out (n, T, C) float32, diag (n, N_DIAG) float64).

    `knots` replaces the drawn profiles: a list of (t_speed, speed, t_load, load) per seed (checked).
    `out`: optional C-contiguous float32 array of that shape to fill in place (no extra copy).
    `effects`: optional PlantEffects per seed (dead-time, thermal drift; checked).
    `aux_out`: optional C-contiguous float64 (n, T, kernel.N_AUX) filled with the drive's frame angle
    (rad), winding temperature (degC), Rs and Rr (ohm) at the end of each log interval.
    """
    n = len(seeds)
    motors = list(motors) if motors is not None else [cfg.motor] * n
    _check_effects(effects, n)
    effects = list(effects) if effects is not None else [None] * n
    plant = (np.stack([plant_vector(m, e) for m, e in zip(motors, effects, strict=True)]) if n
             else np.zeros((0, P.N_PLANT)))
    if knots is None:
        knots = [draw_profiles(int(s), cfg.profile, cfg.motor, duration_s) for s in seeds]
    else:
        knots = [check_knots(r, duration_s, f"knots[{i}]") for i, r in enumerate(knots)]
    ts_k, vs_k = pack_knots([(k[0], k[1]) for k in knots])
    tl_k, vl_k = pack_knots([(k[2], k[3]) for k in knots])
    shape = (n, n_samples(cfg, duration_s), len(CHANNELS))
    if out is None:
        out = np.empty(shape, dtype=np.float32)
    elif out.shape != shape or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise ValueError(f"run_chunk: out must be C-contiguous float32 {shape}, got {out.dtype} {out.shape}")
    diag = np.zeros((n, K.N_DIAG))
    if aux_out is None:
        aux_out = np.zeros((n, 0, K.N_AUX))
    elif (aux_out.shape != (*shape[:2], K.N_AUX) or aux_out.dtype != np.float64
          or not aux_out.flags.c_contiguous):
        raise ValueError(f"run_chunk: aux_out must be C-contiguous float64 {(*shape[:2], K.N_AUX)}, got "
                         f"{aux_out.dtype} {aux_out.shape}")
    K.simulate_batch(plant, controller_constants(cfg), run_vector(cfg), ts_k, vs_k, tl_k, vl_k, out, diag,
                     with_diag, aux_out)
    return out, diag


def simulate(cfg: SimConfig, seeds: Sequence[int], duration_s: float,
             motors: Sequence[MotorParams] | None = None,
             progress: Callable[[int, int], None] | None = None,
             chunk_size: int = 16, references: Sequence | None = None,
             effects: Sequence[PlantEffects] | None = None, aux_out: np.ndarray | None = None) -> np.ndarray:
    """Simulate one experiment per seed.

    cfg: the SimConfig (controller tuned on cfg.motor); seeds: one non-negative int per experiment (it
    draws that experiment's speed and load references); duration_s: length of every experiment, s;
    motors: optional MotorParams per experiment for the plant (default cfg.motor for all);
    progress: optional callable(done_experiments, total), called after each chunk of `chunk_size`;
    references: optional, per experiment, (t_speed, speed, t_load, load) knots of piecewise-linear
    references (s, electrical rad/s, s, N*m; times from 0, increasing, reaching duration_s) that replace
    the drawn profiles (e.g. the sensor surrogate's operating points);
    effects: optional PlantEffects per experiment (inverter dead-time, thermal drift of Rs and Rr; off by
    default); aux_out: optional float64 (n_experiments, n_samples, kernel.N_AUX) to fill with the drive's
    frame angle (rad), winding temperature (degC), Rs and Rr (ohm) at the end of each log interval.

    Returns float32 (n_experiments, n_samples, len(CHANNELS)), channels in CHANNELS order, 250 Hz.
    """
    if not isinstance(cfg, SimConfig):
        raise ValueError(f"simulate: cfg is a {type(cfg).__name__}; build one with sim_config()")
    validate(cfg)
    seeds = [int(s) if isinstance(s, (int, np.integer)) and not isinstance(s, bool) else s for s in seeds]
    _check_args(cfg, seeds, duration_s, motors)
    n = len(seeds)
    _check_effects(effects, n)
    if references is not None:
        if len(references) != n:
            raise ValueError(f"simulate: references has {len(references)} entries for {n} seeds")
        references = [check_knots(r, duration_s, f"references[{i}]") for i, r in enumerate(references)]
    out = np.empty((n, n_samples(cfg, duration_s), len(CHANNELS)), dtype=np.float32)
    for a in range(0, n, chunk_size):
        b = min(n, a + chunk_size)
        sub = None if motors is None else motors[a:b]
        refs = None if references is None else references[a:b]
        eff = None if effects is None else effects[a:b]
        aux = None if aux_out is None else aux_out[a:b]
        # fills the slices in place
        run_chunk(cfg, seeds[a:b], duration_s, sub, knots=refs, out=out[a:b], effects=eff, aux_out=aux)
        if progress is not None:
            progress(b, n)
    return out


def config_dict(cfg: SimConfig) -> dict:
    """`dataclasses.asdict(cfg)` plus SIM_VERSION: what a dataset hash should cover."""
    return {"sim_version": SIM_VERSION, **dataclasses.asdict(cfg)}
