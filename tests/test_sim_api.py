"""The simulator's API: config defaults and overrides, clear errors, shapes, progress, profiles."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from motorsweep.signals import CHANNELS
from motorsweep.sim import SIM_VERSION, MotorParams, SimConfig, n_samples, sim_config, simulate
from motorsweep.sim.profiles import draw_profiles, evaluate

C = {name: i for i, name in enumerate(CHANNELS)}


def test_defaults_are_the_spec_motor():
    m = sim_config().motor
    assert (m.Rs, m.Rr, m.Lm, m.pole_pairs, m.J) == (1.5, 0.9, 0.153, 2, 0.045)
    assert m.Ls == pytest.approx(0.160) and m.Lr == pytest.approx(0.160)
    assert m.U_max == pytest.approx(326.6, abs=0.05)
    assert m.I_max == pytest.approx(19.3, abs=0.05)
    assert (m.friction_viscous, m.friction_coulomb, m.saturation) == (0.0, 0.0, False)
    assert isinstance(SIM_VERSION, str) and SIM_VERSION
    assert dataclasses.asdict(sim_config())["controller"]["psi_ref"] == 1.0


def test_magnetising_curve_of_the_saturating_motor():
    from motorsweep.sim import plant
    from motorsweep.sim.simulate import plant_vector

    m = sim_config({"motor": {"saturation": True}}).motor
    v = plant_vector(m)
    args = (v[plant.P_LU_INV], v[plant.P_K1], v[plant.P_K2], v[plant.P_C2], v[plant.P_C3])
    i_rated, _ = plant.mag_current(m.psi_nom, *args)
    assert i_rated == pytest.approx(m.psi_nom / m.Lm)  # through the rated point
    i_low, slope = plant.mag_current(0.5, *args)
    assert i_low == pytest.approx(0.5 / m.Lm_unsat) and slope == pytest.approx(1 / m.Lm_unsat)
    # incremental inductance falls with flux (convex curve), faster above the high knee
    slopes = [plant.mag_current(p, *args)[1] for p in (0.6, 0.9, 1.2, 1.45, 1.6)]
    assert all(a < b for a, b in zip(slopes, slopes[1:], strict=False))
    with pytest.raises(ValueError, match="motor.Lm_unsat"):
        sim_config({"motor": {"saturation": True, "Lm_unsat": 0.1}})
    sim_config({"motor": {"Lm_unsat": 0.1}})  # irrelevant (and accepted) while saturation is off


def test_overrides_merge_onto_defaults():
    cfg = sim_config({"motor": {"J": 0.09}, "logging": {"mode": "sample"}})
    assert isinstance(cfg, SimConfig)
    assert cfg.motor.J == 0.09 and cfg.motor.Rs == 1.5 and cfg.logging.mode == "sample"
    assert sim_config(None) == sim_config({})


@pytest.mark.parametrize(
    "overrides, words",
    [
        ({"motor": {"Jx": 1.0}}, ["Jx"]),
        ({"moter": {"J": 1.0}}, ["moter"]),
        ({"motor": {"J": "heavy"}}, ["motor.J", "heavy"]),
        ({"motor": {"J": -0.045}}, ["motor.J", "-0.045"]),
        ({"motor": {"friction_viscous": -1.0}}, ["motor.friction_viscous", "-1.0"]),
        ({"integration": {"substeps": 0}}, ["integration.substeps", "0"]),
        ({"logging": {"mode": "median"}}, ["logging.mode", "median"]),
        ({"logging": {"rate_hz": 300.0}}, ["logging.rate_hz", "300"]),
    ],
)
def test_bad_config_is_a_clear_error(overrides, words):
    with pytest.raises(ValueError) as e:
        sim_config(overrides)
    for w in words:
        assert w in str(e.value)


def test_bad_arguments_are_clear_errors():
    cfg = sim_config()
    with pytest.raises(ValueError, match=r"duration_s=-1\.0"):
        simulate(cfg, [0], -1.0)
    with pytest.raises(ValueError, match="seed"):
        simulate(cfg, [-3], 1.0)
    with pytest.raises(ValueError, match="2 entries for 1 seeds"):
        simulate(cfg, [0], 1.0, motors=[cfg.motor, cfg.motor])
    with pytest.raises(ValueError, match=r"motors\[0\]\.J=-1\.0"):
        simulate(cfg, [0], 1.0, motors=[MotorParams(J=-1.0)])


def test_shapes_dtypes_progress_and_logged_limits():
    cfg = sim_config()
    calls = []
    x = simulate(cfg, [0, 1, 2], 1.0, progress=lambda done, total: calls.append((done, total)), chunk_size=2)
    assert x.shape == (3, n_samples(cfg, 1.0), len(CHANNELS)) == (3, 250, 9)
    assert x.dtype == np.float32 and np.isfinite(x).all()
    assert calls == [(2, 3), (3, 3)]
    assert simulate(cfg, [], 1.0).shape == (0, 250, 9)


def test_per_experiment_motors():
    cfg = sim_config()
    base = simulate(cfg, [4, 4], 1.5)
    same = simulate(cfg, [4, 4], 1.5, motors=[cfg.motor, cfg.motor])
    heavy = simulate(cfg, [4, 4], 1.5, motors=[cfg.motor, dataclasses.replace(cfg.motor, J=0.135)])
    assert same.tobytes() == base.tobytes()
    assert heavy[0].tobytes() == base[0].tobytes()
    # same references, 3x the inertia: the speed follows them more slowly
    assert np.array_equal(heavy[1, :, C["speed_ref"]], base[1, :, C["speed_ref"]])
    assert not np.array_equal(heavy[1, :, C["omega_r"]], base[1, :, C["omega_r"]])


def test_profiles_follow_the_spec():
    cfg = sim_config()
    p, tn = cfg.profile, cfg.motor.T_nom
    w_max = 2 * math.pi * p.speed_max_hz
    for seed in range(40):
        t_s, v_s, t_l, v_l = draw_profiles(seed, p, cfg.motor, 120.0)
        for t, v, amp in ((t_s, v_s, w_max), (t_l, v_l, p.load_max_frac * tn)):
            assert t[0] == 0.0 and v[0] == 0.0 and t[-1] >= 120.0
            assert np.all(np.abs(v) <= amp)
            # knots alternate end-of-ramp / end-of-hold; set-point count and durations as reference §2
            ramps, holds = np.diff(t)[0::2], np.diff(t)[1::2]
            assert np.all((ramps >= p.ramp_min_s) & (ramps <= p.ramp_max_s))
            assert np.all((holds >= p.hold_min_s) & (holds <= p.hold_max_s))
            setpoints = v[1::2]
            n = len(np.unique(setpoints))
            assert p.n_setpoints_min <= n <= p.n_setpoints_max
            # the cycle repeats: set-point k + n equals set-point k
            assert np.array_equal(setpoints[n:], setpoints[: len(setpoints) - n])
    # ramps are skewed towards short ones (log-uniform: median ~ sqrt(0.25 ms * 1 s) = 16 ms)
    ramps = np.concatenate([np.diff(draw_profiles(s, p, cfg.motor, 60.0)[0])[0::2] for s in range(100)])
    assert np.median(ramps) < 0.1


def test_logged_references_are_the_ones_used():
    """speed_ref/load_ref are averages over each 4 ms of the profile at the 4 kHz control instants."""
    cfg = sim_config()
    x = simulate(cfg, [9], 20.0)[0]
    t_s, v_s, t_l, v_l = draw_profiles(9, cfg.profile, cfg.motor, 20.0)
    t_ctrl = np.arange(20 * 4000) / 4000.0
    for col, (t, v) in (("speed_ref", (t_s, v_s)), ("load_ref", (t_l, v_l))):
        expected = evaluate(t, v, t_ctrl).reshape(-1, 16).mean(axis=1)
        np.testing.assert_allclose(x[:, C[col]], expected, rtol=1e-5, atol=1e-3)


def test_explicit_references_replace_the_drawn_profiles():
    cfg = sim_config()
    ref = ([0.0, 0.5, 3.0], [0.0, 200.0, 200.0], [0.0, 3.0], [5.0, 5.0])
    x = simulate(cfg, [0, 1], 2.0, references=[ref, ref])
    assert x[0].tobytes() == x[1].tobytes()  # the seed no longer matters
    assert x[0, -1, C["speed_ref"]] == pytest.approx(200.0) and x[0, -1, C["load_ref"]] == pytest.approx(5.0)
    for bad, word in [
        (([0.1, 3.0], [0.0, 0.0], [0.0, 3.0], [0.0, 0.0]), "start at 0"),
        (([0.0, 1.0], [0.0, 0.0], [0.0, 3.0], [0.0, 0.0]), "reach duration_s=2.0"),
        (([0.0, 3.0], [0.0], [0.0, 3.0], [0.0, 0.0]), "equal length"),
        (([0.0, 3.0], [0.0, np.nan], [0.0, 3.0], [0.0, 0.0]), "NaN"),
    ]:
        with pytest.raises(ValueError, match=r"references\[0\].*" + word):
            simulate(cfg, [0], 2.0, references=[bad])
    with pytest.raises(ValueError, match="1 entries for 2 seeds"):
        simulate(cfg, [0, 1], 2.0, references=[ref])
