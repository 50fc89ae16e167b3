"""Simulator configuration: a dataclass tree whose defaults are the values of docs/reference.md §2.

`sim_config(overrides)` merges a plain mapping onto the defaults with OmegaConf structured configs, so a
misspelt key or a wrong type fails at once, and then checks value ranges. Every failure is a ValueError
that names the dotted key and the offending value. `dataclasses.asdict(cfg)` is what datasets hash.

Units: SI throughout (ohm, henry, kg*m^2, volt, ampere, N*m, second, Wb). Speeds in rad/s; "electrical"
means pole pairs x mechanical. Frequencies given in Hz say so in their name.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException


@dataclass
class MotorParams:
    """The paper's 4 kW squirrel-cage induction motor (plant parameters and ratings)."""

    Rs: float = 1.5  # stator resistance, ohm
    Rr: float = 0.9  # rotor resistance (referred to the stator), ohm
    L_sigma_s: float = 0.007  # stator leakage inductance, H
    L_sigma_r: float = 0.007  # rotor leakage inductance, H
    Lm: float = 0.153  # magnetising inductance, H
    pole_pairs: int = 2
    J: float = 0.045  # rotor + load inertia, kg*m^2
    friction_viscous: float = 0.0  # N*m per (mechanical rad/s)
    friction_coulomb: float = 0.0  # N*m, applied with the same smoothed sign as the load
    I_nom: float = 9.1  # rated current, A rms
    U_nom: float = 400.0  # rated line voltage, V rms
    T_nom: float = 25.0  # rated torque, N*m
    f_nom: float = 50.0  # rated frequency, Hz
    psi_nom: float = 1.0  # rated rotor flux, Wb
    # Main-flux saturation (plant only, for the sensor surrogate; curve in plant.py): linear with
    # Lm_unsat below the low knee, through (psi_nom, psi_nom/Lm), stiffer above the high knee.
    saturation: bool = False
    Lm_unsat: float = 0.210  # H
    psi_knee_low: float = 0.7  # Wb, |main flux|
    psi_knee_high: float = 1.5  # Wb

    @property
    def Ls(self) -> float:
        return self.Lm + self.L_sigma_s

    @property
    def Lr(self) -> float:
        return self.Lm + self.L_sigma_r

    @property
    def V_dc(self) -> float:
        """DC-link voltage, V (rectified rated line voltage)."""
        return self.U_nom * math.sqrt(2.0)

    @property
    def U_max(self) -> float:
        """Largest stator-voltage vector the inverter makes, V (Vdc/sqrt(3) = 326.6 V)."""
        return self.V_dc / math.sqrt(3.0)

    @property
    def I_max(self) -> float:
        """Current-vector limit, A peak (1.5 x sqrt(2) x I_nom = 19.3 A)."""
        return 1.5 * math.sqrt(2.0) * self.I_nom


@dataclass
class PlantEffects:
    """Optional effects of a real drive on the plant, per experiment (for the sensor surrogate).

    Not part of SimConfig (the plain simulator never has them, and its configs hash as before); passed
    to simulate(..., effects=[...]). Everything off by default. Kernel details in kernel.py.
    """

    dead_time_v: float = 0.0  # inverter dead-time voltage error per phase, V (0: off); ~ t_dead f_pwm V_dc
    dead_time_band_a: float = 0.2  # phase current, A, over which the error's sign is smoothed (tanh)
    thermal: bool = False  # lumped winding temperature drives Rs and Rr
    temp_start_c: float = 20.0  # winding temperature at t = 0, degC
    temp_ambient_c: float = 20.0  # degC
    thermal_tau_s: float = 900.0  # thermal time constant, s
    thermal_r_k_per_w: float = 0.15  # steady-state rise per watt of copper loss, K/W
    alpha_per_k: float = 0.0039  # copper's resistance coefficient, 1/K
    temp_ref_c: float = 20.0  # temperature at which the motor's Rs, Rr are given, degC


def validate_effects(e: PlantEffects, prefix: str = "effects") -> None:
    """Range checks of one PlantEffects; ValueError naming `prefix.key` and the value."""
    for k in ("dead_time_v", "thermal_r_k_per_w", "alpha_per_k"):
        v = getattr(e, k)
        if not (math.isfinite(v) and v >= 0):
            _fail(f"{prefix}.{k}", v, "must be a finite number >= 0")
    for k in ("dead_time_band_a", "thermal_tau_s"):
        v = getattr(e, k)
        if not (math.isfinite(v) and v > 0):
            _fail(f"{prefix}.{k}", v, "must be a finite number > 0")
    for k in ("temp_start_c", "temp_ambient_c", "temp_ref_c"):
        v = getattr(e, k)
        if not (math.isfinite(v) and -60.0 < v < 250.0):
            _fail(f"{prefix}.{k}", v, "must be a temperature in degC between -60 and 250")


@dataclass
class ControllerParams:
    """Indirect rotor-flux-oriented speed control, tuned on the nominal motor (cfg.motor)."""

    control_hz: float = 4000.0  # sampling rate of the current loop; one-sample computation delay
    speed_every: int = 2  # speed PI runs every `speed_every` control periods (500 us)
    speed_omega0: float = 2.0 * math.pi * 2.5  # speed-loop natural frequency, rad/s
    speed_xi: float = 1.0  # speed-loop damping
    speed_filter_bw: float = 2.0 * math.pi * 500.0  # measured-speed first-order filter, rad/s
    current_bw: float = 2.0 * math.pi * 100.0  # dq current PI bandwidth, rad/s
    psi_ref: float = 1.0  # rotor-flux reference below base speed, Wb
    psi_min: float = 0.15  # floor of the field-weakening flux reference, Wb
    flux_forcing: float = 10.0  # i_d* = (psi* + k (psi* - psi_est)) / Lm: flux loop (1+k)/tau_r
    id_neg_frac: float = 0.5  # flux forcing may drive i_d* down to -this x I_max (fast field weakening)
    slip_max: float = 50.0  # |omega_slip| bound, rad/s (the nominal motor's breakdown slip is ~66 rad/s)
    fw_voltage_frac: float = 0.85  # field weakening holds the commanded |u| at this fraction of U_max: the
    # rest is headroom for the current loops (also when the plant differs from the nominal motor)
    fw_bw: float = 2.0 * math.pi * 4.0  # voltage-feedback field-weakening loop bandwidth, rad/s
    fw_ff_base_hz: float = 40.0  # feed-forward psi_ref * f_base / |f| above this electrical frequency


@dataclass
class LoadParams:
    """Load torque T_load = load_ref * W / sqrt(W^2 + eps^2), W mechanical speed, clipped to the drive."""

    speed_eps: float = 0.2 * math.pi  # smoothing of sign(W), mechanical rad/s
    clip_to_drive: bool = True  # clip |T_load| to the torque the drive can give at that instant
    # ... times this: the drive's limit comes from its nominal model, so a plant that differs from it
    # (motors=...) may need a margin (< 1) to keep an overhauling load from taking control.
    clip_fraction: float = 1.0


@dataclass
class ProfileParams:
    """Random speed and load reference profiles (independent, seeded per experiment)."""

    n_setpoints_min: int = 5
    n_setpoints_max: int = 15
    speed_max_hz: float = 70.0  # set-points uniform in +-this, electrical Hz (x 2 pi -> rad/s)
    load_max_frac: float = 1.2  # load set-points uniform in +- this x T_nom
    hold_min_s: float = 1.0
    hold_max_s: float = 5.0
    ramp_min_s: float = 0.25e-3
    ramp_max_s: float = 1.0  # ramp durations log-uniform in [min, max]: skewed towards short


@dataclass
class IntegrationParams:
    substeps: int = 3  # RK4 steps per control period (3 -> 12 kHz at 4 kHz control)


@dataclass
class LoggingParams:
    rate_hz: float = 250.0
    # "average": mean of each channel over each 1/rate_hz interval (trapezoid over the RK4 steps);
    # "sample": the instantaneous value at the end of each interval.
    mode: str = "average"


@dataclass
class SimConfig:
    motor: MotorParams = field(default_factory=MotorParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    load: LoadParams = field(default_factory=LoadParams)
    profile: ProfileParams = field(default_factory=ProfileParams)
    integration: IntegrationParams = field(default_factory=IntegrationParams)
    logging: LoggingParams = field(default_factory=LoggingParams)


# Keys that must be > 0 (everything physical except friction, which must be >= 0).
_POSITIVE = {
    "motor": ("Rs", "Rr", "L_sigma_s", "L_sigma_r", "Lm", "pole_pairs", "J", "I_nom", "U_nom", "T_nom",
              "f_nom", "psi_nom", "Lm_unsat", "psi_knee_low", "psi_knee_high"),
    "controller": ("control_hz", "speed_every", "speed_omega0", "speed_xi", "speed_filter_bw", "current_bw",
                   "slip_max", "psi_ref", "psi_min", "fw_voltage_frac", "fw_bw", "fw_ff_base_hz"),
    "load": ("speed_eps", "clip_fraction"),
    "profile": ("n_setpoints_min", "n_setpoints_max", "hold_min_s", "hold_max_s", "ramp_min_s",
                "ramp_max_s"),
    "integration": ("substeps",),
    "logging": ("rate_hz",),
}


def _fail(key: str, value: Any, why: str) -> None:
    raise ValueError(f"sim config: {key}={value!r} is invalid: {why}")


def validate_motor(m: MotorParams, prefix: str = "motor") -> None:
    """Range checks of one MotorParams; ValueError naming `prefix.key` and the value."""
    for k in _POSITIVE["motor"]:
        v = getattr(m, k)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            _fail(f"{prefix}.{k}", v, "must be a finite number > 0")
    for k in ("friction_viscous", "friction_coulomb"):
        v = getattr(m, k)
        if not (math.isfinite(v) and v >= 0):
            _fail(f"{prefix}.{k}", v, "must be >= 0")
    if m.saturation and m.Lm_unsat <= m.Lm:
        _fail(f"{prefix}.Lm_unsat", m.Lm_unsat, f"must exceed {prefix}.Lm={m.Lm} (saturation lowers Lm)")
    if m.saturation and not m.psi_knee_low < m.psi_nom < m.psi_knee_high:
        _fail(f"{prefix}.psi_knee_low/high", (m.psi_knee_low, m.psi_knee_high),
              f"must bracket {prefix}.psi_nom={m.psi_nom}")


def validate(cfg: SimConfig) -> None:
    """Range and consistency checks beyond types; ValueError naming the dotted key and the value."""
    validate_motor(cfg.motor)
    for group, keys in _POSITIVE.items():
        if group == "motor":
            continue
        sub = getattr(cfg, group)
        for k in keys:
            v = getattr(sub, k)
            if not (math.isfinite(v) and v > 0):
                _fail(f"{group}.{k}", v, "must be a finite number > 0")
    c, p, lg = cfg.controller, cfg.profile, cfg.logging
    if not 0 <= c.id_neg_frac < 1:
        _fail("controller.id_neg_frac", c.id_neg_frac, "must be in [0, 1)")
    if c.flux_forcing < 0:
        _fail("controller.flux_forcing", c.flux_forcing, "must be >= 0")
    if c.fw_voltage_frac > 1:
        _fail("controller.fw_voltage_frac", c.fw_voltage_frac, "must be <= 1")
    if c.psi_min >= c.psi_ref:
        _fail("controller.psi_min", c.psi_min, f"must be below controller.psi_ref={c.psi_ref}")
    if p.n_setpoints_max < p.n_setpoints_min:
        _fail("profile.n_setpoints_max", p.n_setpoints_max, "must be >= profile.n_setpoints_min")
    if p.hold_max_s < p.hold_min_s:
        _fail("profile.hold_max_s", p.hold_max_s, "must be >= profile.hold_min_s")
    if p.ramp_max_s < p.ramp_min_s:
        _fail("profile.ramp_max_s", p.ramp_max_s, "must be >= profile.ramp_min_s")
    if p.speed_max_hz < 0 or p.load_max_frac < 0:
        _fail("profile.speed_max_hz/load_max_frac", (p.speed_max_hz, p.load_max_frac), "must be >= 0")
    if lg.mode not in ("average", "sample"):
        _fail("logging.mode", lg.mode, "must be 'average' or 'sample'")
    per_log = c.control_hz / lg.rate_hz
    if abs(per_log - round(per_log)) > 1e-9:
        _fail("logging.rate_hz", lg.rate_hz, f"controller.control_hz={c.control_hz} must be a multiple of it")


def _spelling(base, key: str) -> str:
    """'; did you mean motor.J?' for a misspelt key of the config (empty when nothing is close)."""
    parent, _, leaf = key.rpartition(".")
    node = OmegaConf.select(base, parent) if parent else base
    if not isinstance(node, DictConfig) or leaf in node:
        return ""
    close = difflib.get_close_matches(leaf, [str(k) for k in node.keys()], n=1)
    return f"; did you mean {parent + '.' if parent else ''}{close[0]}?" if close else ""


def sim_config(overrides: Mapping | None = None) -> SimConfig:
    """Reference §2 defaults + `overrides` (a nested mapping, e.g. {"motor": {"J": 0.09}}) merged on top.

    Raises ValueError naming the key for an unknown key, a wrong type or an out-of-range value.
    """
    base = OmegaConf.structured(SimConfig)
    try:
        merged = OmegaConf.merge(base, OmegaConf.create(dict(overrides or {})))
        cfg = OmegaConf.to_object(merged)
    except OmegaConfBaseException as e:
        key = getattr(e, "full_key", None) or "<top level>"
        first_line = str(e).splitlines()[0] if str(e) else type(e).__name__
        hint = _spelling(base, key)
        raise ValueError(f"sim config: bad key or value at {key!r}: {first_line}{hint}") from e
    assert isinstance(cfg, SimConfig)
    validate(cfg)
    return cfg


def as_dict(cfg: SimConfig) -> dict:
    """Plain nested dict of the config (what datasets hash)."""
    return dataclasses.asdict(cfg)
