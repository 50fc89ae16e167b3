"""The sensor-domain surrogate (``kind: sensor``): a stand-in for the paper's 1207 s of recordings of a
real 4 kW motor, made by the simulator with a mismatched plant and a test bench's measurement chain.

The stages, in the fixed order the numbers are made (`STAGES`); each has ``enabled`` and the parameters
of its dataclass below (which types them; their values are in conf/dataset/sensor.yaml):
  in the plant (motorsweep.sim's hooks)        1 motor, 2 thermal, 3 dead_time
  on the drive's 4-kHz samples                 4 current_sensors, 5 current_noise, 6 current_adc,
                                               7 speed_encoder, 8 torque
  on the log (4-ms means, as the simulator's)  9 spikes
The drive's own loops see the true currents and speed: the errors are in the logged data only. What
each stage computes, and the bench's operating conditions, are in docs/reference.md §3. Splits: the
paper's 20 % fine-tune (stored as ``train``, its tail as ``val``) / 80 % test by experiment
(recordings.FinetuneSplit).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from motorsweep.data.recordings import FinetuneSplit, finetune_labels, split_pieces, validate_split
from motorsweep.data.seeds import experiment_seed
from motorsweep.data.store import DatasetConfigError, DatasetError
from motorsweep.signals import CHANNELS, SAMPLE_RATE_HZ

# Bump whenever this module's numbers change for the same config (datasets hash it, like SIM_VERSION).
SENSOR_VERSION = "2.0.0"  # 2: the chain at 4 kHz, logged as 4-ms averages (1: on 250-Hz samples)

I_D, I_Q, OMEGA_R, OMEGA_S, TORQUE = (
    CHANNELS.index(c) for c in ("i_d", "i_q", "omega_r", "omega_s", "torque")
)
U_D, U_Q = CHANNELS.index("u_d"), CHANNELS.index("u_q")


# ---------------------------------------------------------------------------------------------------
# Config


@dataclass
class MotorMismatch:
    """Stage 1: the "real" motor, relative to the nominal one (factor ranges, drawn once)."""

    enabled: bool
    rs: list[float]
    rr: list[float]
    lm: list[float]
    j: list[float]  # log-uniform
    friction_viscous_max: float  # N*m per mechanical rad/s
    friction_coulomb_max: float  # N*m
    saturation: bool  # main-flux saturation of the plant (sim.MotorParams)


@dataclass
class Thermal:
    """Stage 2: lumped winding temperature -> Rs, Rr (given at 20 degC)."""

    enabled: bool
    temp_start_c: float  # the session's first experiment starts here
    temp_ambient_c: float
    tau_s: float  # thermal time constant of the winding, s
    r_k_per_w: float  # steady-state rise per watt of copper loss (rated ~500 W -> ~75 K)
    chain: bool  # each experiment starts at the previous one's final temperature


@dataclass
class DeadTime:
    """Stage 3: inverter dead-time voltage error (in the plant; the log keeps the command)."""

    enabled: bool
    voltage_v: float  # per phase, ~ t_dead x f_pwm x V_dc (1 us x 8 kHz x 566 V = 4.5 V)
    band_a: float  # phase current over which the error's sign is smoothed, A


@dataclass
class Operating:
    """The test bench's operating conditions (speeds electrical Hz, loads fractions of Tn)."""

    speed_min_hz: float
    speed_max_hz: float
    n_sweeps: int  # the last n_sweeps experiments sweep the speed, the others hold one
    sweep_period_s: float  # min -> max -> min
    load_levels: list[float]
    load_ramp_s: float
    start_ramp_s: float  # from standstill to the first speed
    constant_power_above_hz: float  # above it a load plateau is scaled by f_base / f


@dataclass
class CurrentSensors:
    """Stage 4: per-phase gain error and offset (drawn once unless given)."""

    enabled: bool
    gain_error_max: float  # g_x ~ U(-max, max)
    offset_max_a: float  # o_x ~ U(-max, max), A
    gains: list[float] | None  # explicit (g_a, g_b, g_c) instead of drawn
    offsets_a: list[float] | None  # explicit (o_a, o_b, o_c), A


@dataclass
class CurrentNoise:
    """Stage 5: white noise per phase."""

    enabled: bool
    sigma_a: float


@dataclass
class CurrentAdc:
    """Stage 6: quantisation over +-range_a."""

    enabled: bool
    bits: int
    range_a: float


@dataclass
class SpeedEncoder:
    """Stage 7: incremental encoder + noise (electrical rad/s)."""

    enabled: bool
    counts_per_rev: int  # 1024 lines x 4 edges
    noise_rad_s: float


@dataclass
class TorqueSignal:
    """Stage 8: where the logged torque comes from."""

    enabled: bool
    source: str  # "estimate" (drive, nominal model) or "meter"
    meter_bandwidth_hz: float
    meter_offset_nm: float
    meter_noise_nm: float


@dataclass
class Spikes:
    """Stage 9: sparse bounded outliers on the listed channels."""

    enabled: bool
    probability: float  # per sample and channel
    amplitude: dict[str, float]  # per channel, in its units


@dataclass
class SensorStages:
    current_sensors: CurrentSensors
    current_noise: CurrentNoise
    current_adc: CurrentAdc
    speed_encoder: SpeedEncoder
    torque: TorqueSignal
    spikes: Spikes


STAGES = (
    "motor",
    "thermal",
    "dead_time",
    "current_sensors",
    "current_noise",
    "current_adc",
    "speed_encoder",
    "torque",
    "spikes",
)  # the fixed order (module docstring)


@dataclass
class SensorDatasetConfig:
    name: str
    kind: str  # sensor
    seed: int  # the motor, the sensors, the load orders, the noise and the split derive from it
    n_experiments: int
    duration_s: float
    split: FinetuneSplit
    motor: MotorMismatch
    thermal: Thermal
    dead_time: DeadTime
    operating: Operating
    sensors: SensorStages
    sim: dict[str, Any]  # overrides of motorsweep.sim's SimConfig


def _sim():
    from motorsweep import sim

    return sim


def sim_config(cfg: SensorDatasetConfig):
    """The simulator config as the dataset states it (its logging: the stored rate and mode)."""
    try:
        return _sim().sim_config(cfg.sim or None)
    except ValueError as e:
        raise DatasetConfigError(f"dataset.sim: {str(e).splitlines()[0]}") from None


def chain_sim_config(cfg: SensorDatasetConfig):
    """The simulator config the plant runs with: instantaneous samples at the control rate (4 kHz),
    where the measurement chain acts; to_log() then makes the stored rate of sim_config(cfg)."""
    sc = sim_config(cfg)
    fast = dataclasses.replace(sc.logging, rate_hz=float(sc.controller.control_hz), mode="sample")
    return dataclasses.replace(sc, logging=fast)


def per_log(cfg: SensorDatasetConfig) -> int:
    """Control periods (measured samples) per logged row: 16 at 4 kHz and 250 Hz."""
    sc = sim_config(cfg)
    return round(sc.controller.control_hz / sc.logging.rate_hz)


def log_duration_s(cfg: SensorDatasetConfig) -> float:
    """The experiment's length as logged: duration_s rounded to whole log intervals, s."""
    sc = sim_config(cfg)
    return _sim().n_samples(sc, float(cfg.duration_s)) / sc.logging.rate_hz


def to_log(cfg: SensorDatasetConfig, y: np.ndarray) -> np.ndarray:
    """Control-rate values (per_log(cfg) * T, C) -> the stored rate (T, C), float64: the mean of each
    interval's samples (logging.mode average) or its last sample (sample)."""
    k = per_log(cfg)
    y = np.asarray(y, dtype=np.float64)
    if sim_config(cfg).logging.mode == "sample":
        return y[k - 1 :: k].copy()
    return y.reshape(len(y) // k, k, y.shape[1]).mean(axis=1)


def validate(cfg: SensorDatasetConfig) -> None:
    if not cfg.name or any(c in cfg.name for c in "/\\ ") or cfg.name.startswith("."):
        raise DatasetConfigError(f"dataset.name={cfg.name!r}: use a plain name (letters, digits, - or _)")
    if cfg.n_experiments < 1:
        raise DatasetConfigError(f"dataset.n_experiments={cfg.n_experiments}: must be at least 1")
    if not cfg.duration_s * SAMPLE_RATE_HZ >= 2:
        raise DatasetConfigError(f"dataset.duration_s={cfg.duration_s}: must be at least 2 samples")
    validate_split(cfg.split)
    m, op = cfg.motor, cfg.operating
    for k in ("rs", "rr", "lm", "j"):
        lo_hi = getattr(m, k)
        if len(lo_hi) != 2 or not 0 < lo_hi[0] <= lo_hi[1]:
            raise DatasetConfigError(
                f"dataset.motor.{k}={lo_hi}: a [low, high] factor range, 0 < low <= high"
            )
    if not 0 <= op.n_sweeps <= cfg.n_experiments:
        raise DatasetConfigError(f"dataset.operating.n_sweeps={op.n_sweeps}: 0 .. n_experiments")
    if not 0 < op.speed_min_hz <= op.speed_max_hz or not op.load_levels:
        raise DatasetConfigError("dataset.operating: need 0 < speed_min_hz <= speed_max_hz and load_levels")
    if cfg.sensors.torque.source not in ("estimate", "meter"):
        raise DatasetConfigError(
            f"dataset.sensors.torque.source={cfg.sensors.torque.source!r}: 'estimate' or 'meter'"
        )
    unknown = sorted(set(cfg.sensors.spikes.amplitude) - set(CHANNELS))
    if unknown:
        raise DatasetConfigError(
            f"dataset.sensors.spikes.amplitude has {unknown}; channels are {', '.join(CHANNELS)}"
        )
    adc = cfg.sensors.current_adc
    if not (1 <= adc.bits <= 24 and adc.range_a > 0):
        raise DatasetConfigError(
            f"dataset.sensors.current_adc: bits in 1..24 and range_a > 0 (got {adc.bits}, {adc.range_a})"
        )
    for k in ("gains", "offsets_a"):
        v = getattr(cfg.sensors.current_sensors, k)
        if v is not None and len(v) != 3:
            raise DatasetConfigError(f"dataset.sensors.current_sensors.{k}={v}: three values (a, b, c)")
    sim_config(cfg)
    try:
        _sim().params.validate_effects(_effects(cfg, cfg.thermal.temp_start_c), prefix="dataset.thermal")
    except ValueError as e:
        raise DatasetConfigError(str(e)) from None


# ---------------------------------------------------------------------------------------------------
# The plant: real motor, references, effects


def _rng(cfg: SensorDatasetConfig, *what: int) -> np.random.Generator:
    return np.random.default_rng([int(cfg.seed), 0x5E45, *what])


def real_motor(cfg: SensorDatasetConfig):
    """The fixed "real" motor (sim.MotorParams) of this dataset's seed (the nominal one if disabled)."""
    nominal = sim_config(cfg).motor
    m = cfg.motor
    if not m.enabled:
        return dataclasses.replace(nominal, saturation=m.saturation)
    r = _rng(cfg, 1)
    f_rs, f_rr, f_lm = (r.uniform(*getattr(m, k)) for k in ("rs", "rr", "lm"))
    f_j = math.exp(r.uniform(math.log(m.j[0]), math.log(m.j[1])))
    return dataclasses.replace(
        nominal,
        Rs=nominal.Rs * f_rs,
        Rr=nominal.Rr * f_rr,
        Lm=nominal.Lm * f_lm,
        J=nominal.J * f_j,
        friction_viscous=r.uniform(0, m.friction_viscous_max),
        friction_coulomb=r.uniform(0, m.friction_coulomb_max),
        saturation=m.saturation,
    )


def _effects(cfg: SensorDatasetConfig, temp_start_c: float):
    th, dt = cfg.thermal, cfg.dead_time
    return _sim().PlantEffects(
        dead_time_v=dt.voltage_v if dt.enabled else 0.0,
        dead_time_band_a=dt.band_a,
        thermal=th.enabled,
        temp_start_c=temp_start_c,
        temp_ambient_c=th.temp_ambient_c,
        thermal_tau_s=th.tau_s,
        thermal_r_k_per_w=th.r_k_per_w,
    )


def references(cfg: SensorDatasetConfig, index: int):
    """Knots (t_speed, speed, t_load, load) of experiment `index` (s, electrical rad/s, s, N*m)."""
    op, dur = cfg.operating, log_duration_s(cfg)
    t_nom = sim_config(cfg).motor.T_nom
    r = _rng(cfg, 2, index)
    n_hold = cfg.n_experiments - op.n_sweeps
    two_pi = 2.0 * math.pi
    t0 = min(op.start_ramp_s, 0.25 * dur)
    if index < n_hold:  # one speed, evenly spread over the range across the fixed-speed experiments
        f = (
            op.speed_min_hz
            if n_hold == 1
            else (op.speed_min_hz + (op.speed_max_hz - op.speed_min_hz) * index / (n_hold - 1))
        )
        t_s, v_s = [0.0, t0, dur], [0.0, two_pi * f, two_pi * f]
    else:  # triangle sweeps min -> max -> min after the start ramp
        half = 0.5 * op.sweep_period_s
        t_s, v_s = [0.0, t0], [0.0, two_pi * op.speed_min_hz]
        up = True
        while t_s[-1] < dur:
            t_s.append(t_s[-1] + half)
            v_s.append(two_pi * (op.speed_max_hz if up else op.speed_min_hz))
            up = not up
    # load plateaus: the levels in a seeded order, repeated to fill the experiment, first after the ramp
    levels = np.asarray(op.load_levels, dtype=float)
    n_plat = len(levels)
    order = r.permutation(n_plat)
    hold = max((dur - t0) / n_plat, 2.0 * op.load_ramp_s)
    t_l, v_l = [0.0, t0], [0.0, 0.0]
    k = 0
    while t_l[-1] < dur:
        frac = levels[order[k % n_plat]]
        t_mid = t_l[-1] + 0.5 * hold
        f_here = abs(float(np.interp(t_mid, t_s, v_s))) / two_pi
        if f_here > op.constant_power_above_hz:  # a bench respects the motor's power rating
            frac *= op.constant_power_above_hz / f_here
        t_l += [t_l[-1] + op.load_ramp_s, t_l[-1] + hold]
        v_l += [frac * t_nom, frac * t_nom]
        k += 1
    return np.array(t_s), np.array(v_s), np.array(t_l), np.array(v_l)


def simulate_plant(cfg: SensorDatasetConfig, indices: list[int] | None = None):
    """The real motor with its plant effects: instantaneous values at the control rate (4 kHz).

    Returns (out float32 (n, T4, len(CHANNELS)), aux float64 (n, T4, N_AUX): frame angle rad, winding
    temperature degC, Rs, Rr ohm), T4 = per_log(cfg) x the logged rows. With thermal chaining the
    experiments run one after the other.
    """
    sim = _sim()
    from motorsweep.sim import kernel

    indices = list(range(cfg.n_experiments)) if indices is None else list(indices)
    sim_cfg = chain_sim_config(cfg)
    duration = log_duration_s(cfg)
    motor = real_motor(cfg)
    refs = [references(cfg, i) for i in indices]
    seeds = [_seed(cfg, i) for i in indices]
    n, t = len(indices), sim.n_samples(sim_cfg, duration)
    out = np.empty((n, t, len(CHANNELS)), dtype=np.float32)
    aux = np.empty((n, t, kernel.N_AUX))
    if cfg.thermal.enabled and cfg.thermal.chain:
        temp = cfg.thermal.temp_start_c
        for j in range(n):
            out[j] = sim.simulate(
                sim_cfg,
                seeds[j : j + 1],
                duration,
                motors=[motor],
                references=refs[j : j + 1],
                effects=[_effects(cfg, temp)],
                aux_out=aux[j : j + 1],
            )[0]
            temp = float(aux[j, -1, kernel.A_TEMP])
    else:
        out[:] = sim.simulate(
            sim_cfg,
            seeds,
            duration,
            motors=[motor] * n,
            references=refs,
            effects=[_effects(cfg, cfg.thermal.temp_start_c)] * n,
            aux_out=aux,
        )
    return out, aux


def _seed(cfg: SensorDatasetConfig, index: int) -> int:
    return experiment_seed(cfg.seed, index)


# ---------------------------------------------------------------------------------------------------
# The measurement chain


def dq_to_abc(i_d: np.ndarray, i_q: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Phase currents (T, 3) from dq currents (T,) at frame angles theta (T,) rad (amplitude-invariant)."""
    c, s = np.cos(theta), np.sin(theta)
    i_al = i_d * c - i_q * s
    i_be = i_d * s + i_q * c
    h = 0.5 * math.sqrt(3.0)
    return np.stack([i_al, -0.5 * i_al + h * i_be, -0.5 * i_al - h * i_be], axis=1)


def abc_to_dq(i_abc: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """dq currents (T,), (T,) from phase currents (T, 3) at frame angles theta (T,) rad."""
    a, b, c_ = i_abc[:, 0], i_abc[:, 1], i_abc[:, 2]
    i_al = (2.0 / 3.0) * (a - 0.5 * (b + c_))
    i_be = (b - c_) / math.sqrt(3.0)
    c, s = np.cos(theta), np.sin(theta)
    return i_al * c + i_be * s, -i_al * s + i_be * c


def sensor_errors(cfg: SensorDatasetConfig) -> tuple[np.ndarray, np.ndarray]:
    """The bench's current sensors: gain errors (3,) and offsets (3,) A, phases a, b, c."""
    cs = cfg.sensors.current_sensors
    r = _rng(cfg, 3)
    gains = r.uniform(-cs.gain_error_max, cs.gain_error_max, 3)
    offsets = r.uniform(-cs.offset_max_a, cs.offset_max_a, 3)
    if cs.gains is not None:
        gains = np.asarray(cs.gains, dtype=float)
    if cs.offsets_a is not None:
        offsets = np.asarray(cs.offsets_a, dtype=float)
    return gains, offsets


def _noise(cfg: SensorDatasetConfig, index: int, stage: int) -> np.random.Generator:
    # one stream per stage and experiment: switching a stage off leaves the others' draws as they were
    return np.random.default_rng([int(cfg.seed), 0x5E45, 4, index, stage])


def apply_sensors(
    cfg: SensorDatasetConfig, x: np.ndarray, aux: np.ndarray, index: int, phase_currents: dict | None = None
) -> np.ndarray:
    """The measurement chain and the log of one experiment: measure() at the control rate, to_log(),
    then the spikes (stage 9) on the logged rows.

    x: float32 (T4, len(CHANNELS)), aux: float64 (T4, N_AUX), as simulate_plant gives them. Returns
    float32 (T4 / per_log(cfg), len(CHANNELS)); every stage off -> to_log(cfg, x).
    """
    return add_spikes(cfg, to_log(cfg, measure(cfg, x, aux, index, phase_currents)), index).astype(np.float32)


def measure(
    cfg: SensorDatasetConfig, x: np.ndarray, aux: np.ndarray, index: int, phase_currents: dict | None = None
) -> np.ndarray:
    """Stages 4 to 8 on one experiment's instantaneous control-rate values.

    x: (T4, len(CHANNELS)) as simulated; aux: float64 (T4, N_AUX). Returns float64 (T4, len(CHANNELS));
    every stage off -> x unchanged. `phase_currents`, if a dict, receives "abc" (T4, 3): the phase
    currents after the ADC (for tests and plots).
    """
    from scipy.signal import lfilter  # (scipy.signal is slow to import: only when data is made)

    from motorsweep.sim import kernel

    st = cfg.sensors
    sc = chain_sim_config(cfg)
    dt = 1.0 / sc.logging.rate_hz

    def noise(stage: int) -> np.random.Generator:
        return _noise(cfg, index, stage)

    y = np.array(x, dtype=np.float64)
    theta = aux[:, kernel.A_THETA]

    if st.current_sensors.enabled or st.current_noise.enabled or st.current_adc.enabled:
        i_abc = dq_to_abc(y[:, I_D], y[:, I_Q], theta)
        if st.current_sensors.enabled:  # 4
            g, o = sensor_errors(cfg)
            i_abc = i_abc * (1.0 + g) + o
        if st.current_noise.enabled:  # 5
            i_abc = i_abc + noise(5).normal(0.0, st.current_noise.sigma_a, i_abc.shape)
        if st.current_adc.enabled:  # 6: round to the nearest code, clipped to the converter's codes
            adc = st.current_adc
            q = 2.0 * adc.range_a / 2**adc.bits
            i_abc = np.clip(np.round(i_abc / q), -(2 ** (adc.bits - 1)), 2 ** (adc.bits - 1) - 1) * q
        if phase_currents is not None:
            phase_currents["abc"] = i_abc
        y[:, I_D], y[:, I_Q] = abc_to_dq(i_abc, theta)

    if st.speed_encoder.enabled:  # 7
        enc, rng = st.speed_encoder, noise(7)
        n_p = sc.motor.pole_pairs
        w = y[:, OMEGA_R]
        pos = np.concatenate(([0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * dt))) / n_p  # mechanical rad
        step = 2.0 * math.pi / enc.counts_per_rev
        counts = np.floor(pos / step + rng.uniform())  # the encoder's phase at t = 0 is arbitrary
        w_step = step / dt * n_p  # one count per sample, electrical rad/s
        w_meas = np.empty_like(w)
        w_meas[1:] = np.diff(counts) * w_step
        w_meas[0] = np.round(w[0] / w_step) * w_step
        y[:, OMEGA_R] = w_meas + rng.normal(0.0, enc.noise_rad_s, len(w))

    if st.torque.enabled:  # 8
        tq = st.torque
        if tq.source == "estimate":
            y[:, TORQUE] = torque_estimate(sc.motor, sc.controller.psi_ref, y[:, I_D], y[:, I_Q], dt)
        else:
            a = 1.0 - math.exp(-2.0 * math.pi * tq.meter_bandwidth_hz * dt)
            t_f = lfilter([a], [1.0, a - 1.0], y[:, TORQUE], zi=[(1.0 - a) * y[0, TORQUE]])[0]
            y[:, TORQUE] = t_f + tq.meter_offset_nm + noise(8).normal(0.0, tq.meter_noise_nm, len(y))
    return y


def add_spikes(cfg: SensorDatasetConfig, log: np.ndarray, index: int) -> np.ndarray:
    """Stage 9 on the logged rows (T, len(CHANNELS)), float64 in and out (a copy if any hit)."""
    sp = cfg.sensors.spikes
    if not sp.enabled:
        return log
    y, rng = log.copy(), _noise(cfg, index, 9)
    for ch, amp in sorted(sp.amplitude.items()):
        hit = rng.random(len(y)) < sp.probability
        y[hit, CHANNELS.index(ch)] += rng.uniform(-amp, amp, int(hit.sum()))
    return y


def torque_estimate(motor, psi_ref: float, i_d: np.ndarray, i_q: np.ndarray, dt: float) -> np.ndarray:
    """The drive's torque estimate with the nominal `motor`, N*m (T,): 1.5 np (Lm/Lr) psi_est i_q, with
    psi_est the rotor-flux model tau_r psi' = Lm i_d - psi run on the measured i_d (A, (T,)) every
    dt seconds (the control period, as in the drive), from psi_ref (Wb; the drive starts magnetised)."""
    from scipy.signal import lfilter

    a = 1.0 - math.exp(-dt * motor.Rr / motor.Lr)
    psi = lfilter([a * motor.Lm], [1.0, a - 1.0], i_d, zi=[(1.0 - a) * psi_ref])[0]
    return 1.5 * motor.pole_pairs * (motor.Lm / motor.Lr) * psi * i_q


# ---------------------------------------------------------------------------------------------------
# The kind's hooks (generate.KINDS)


def describe(cfg: SensorDatasetConfig) -> dict[str, Any]:
    sim = _sim()
    conf = dataclasses.asdict(cfg)
    conf.pop("name")
    g, o = sensor_errors(cfg)
    return {
        "kind": "sensor",
        "sample_rate_hz": float(sim_config(cfg).logging.rate_hz),
        "n_experiments": cfg.n_experiments,
        "duration_s": float(cfg.duration_s),
        "seed": cfg.seed,
        "split": dataclasses.asdict(cfg.split),
        "sim_version": sim.SIM_VERSION,
        "sensor_version": SENSOR_VERSION,
        "sim_config": dataclasses.asdict(sim_config(cfg)),
        "stages": list(STAGES),
        "config": conf,
        "real_motor": dataclasses.asdict(real_motor(cfg)),
        "current_sensors": {"gain_errors": g.tolist(), "offsets_a": o.tolist()},
    }


def size(cfg: SensorDatasetConfig) -> tuple[int, float]:
    return cfg.n_experiments, float(cfg.duration_s)


def produce(cfg: SensorDatasetConfig, on_experiments: Callable[[int], None]) -> Iterator[tuple]:
    """Yield (index, seed, array, split, meta) per stored experiment (fine-tune ones in two pieces)."""
    from motorsweep.sim import kernel

    out, aux = simulate_plant(cfg)
    on_experiments(cfg.n_experiments)
    if not np.isfinite(out).all():
        raise DatasetError(
            f"the simulator produced non-finite values for dataset {cfg.name}; check "
            f"dataset.motor / dataset.sim"
        )
    labels = finetune_labels(cfg.n_experiments, cfg.split, cfg.seed)
    i = 0
    for k in range(cfg.n_experiments):
        arr = apply_sensors(cfg, out[k], aux[k], k)
        meta = {
            "condition": k,
            "temp_c": [round(float(aux[k, 0, kernel.A_TEMP]), 3), round(float(aux[k, -1, kernel.A_TEMP]), 3)],
        }
        for split, row, piece in split_pieces(arr, labels[k], cfg.split.val_tail):
            yield i, _seed(cfg, k), piece, split, {**meta, "t0_s": row / SAMPLE_RATE_HZ}
            i += 1
