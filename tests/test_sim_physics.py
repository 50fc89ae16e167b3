"""Physics checks of the simulator (docs/reference.md §2, last paragraph), on short runs.

Steady-state torque balance and speed tracking; voltage and current limits over whole profiles, braking
above base speed included; power balance of the plant; determinism; compiled vs pure-Python kernel.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from motorsweep.signals import CHANNELS
from motorsweep.sim import kernel as K
from motorsweep.sim import sim_config, simulate
from motorsweep.sim.simulate import run_chunk

C = {name: i for i, name in enumerate(CHANNELS)}
CFG = sim_config()
U_MAX = CFG.motor.U_max
I_MAX = CFG.motor.I_max
W_BASE = 2 * math.pi * CFG.motor.f_nom  # base speed, electrical rad/s


def step_knots(speed_points, load_points):
    """Knots from [(time_s, value), ...] lists for speed (electrical rad/s) and load (N*m)."""
    ts, vs = map(np.array, zip(*speed_points, strict=True))
    tl, vl = map(np.array, zip(*load_points, strict=True))
    return ts.astype(float), vs.astype(float), tl.astype(float), vl.astype(float)


# (speed rad/s electrical, load_ref N*m): motoring, generating, field weakening, overhauling
STEADY_CASES = [(200.0, 15.0), (-300.0, 20.0), (420.0, 10.0), (100.0, -25.0), (-420.0, -20.0)]


@pytest.mark.parametrize("saturation", [False, True])
def test_steady_state_torque_equals_load_plus_friction_and_speed_tracks(saturation):
    friction = {"friction_viscous": 0.004, "friction_coulomb": 0.4}
    cfg = sim_config({"motor": {**friction, "saturation": saturation}})
    m = cfg.motor
    knots = [step_knots([(0, 0), (0.5, w), (100, w)], [(0, 0), (1.0, 0), (1.001, tl), (100, tl)])
             for w, tl in STEADY_CASES]
    out, _ = run_chunk(cfg, list(range(len(knots))), 3.0, knots=knots)
    for (w_ref, tl_ref), x in zip(STEADY_CASES, out, strict=True):
        last = x[-125:]  # the final 0.5 s, long after the load step at 1 s
        w_r = last[:, C["omega_r"]].mean()
        w_mech = w_r / m.pole_pairs
        sgn = w_mech / math.hypot(w_mech, cfg.load.speed_eps)
        expected = tl_ref * sgn + m.friction_viscous * w_mech + m.friction_coulomb * sgn
        torque = last[:, C["torque"]].mean()
        assert abs(torque - expected) <= 0.01 * abs(expected), (w_ref, tl_ref, torque, expected)
        assert abs(w_r - w_ref) <= 0.01 * abs(w_ref), (w_ref, tl_ref, w_r)
        # rated flux below base speed: i_d = psi_ref / Lm; weakened above it
        i_d = last[:, C["i_d"]].mean()
        if abs(w_ref) < 0.8 * W_BASE:
            assert i_d == pytest.approx(CFG.controller.psi_ref / m.Lm, rel=0.01)
        else:
            assert i_d < 0.9 * CFG.controller.psi_ref / m.Lm


def _hard_profile():
    """Full-speed reversals with braking above base speed, under braking and overhauling loads."""
    w = 2 * math.pi * 70
    speed = [(0, 0), (0.01, w), (1.5, w), (1.5005, -w), (3.5, -w), (3.6, w), (5.5, w), (5.5003, 0), (7, 0)]
    load = [(0, 0), (0.5, 0), (0.5003, 10), (2.5, 10), (2.5003, -25), (4.5, -25), (4.5003, 30), (7, 30)]
    return step_knots(speed, load)


def test_steady_state_matches_the_rotor_flux_oriented_equivalent_circuit():
    """Independent of the simulator's formulas: in steady state with the frame on the rotor flux,
    u_d = Rs i_d - w_s sigma Ls i_q, u_q = Rs i_q + w_s Ls i_d, slip = i_q / (tau_r i_d),
    T = 1.5 np (Lm^2 / Lr) i_d i_q."""
    m = CFG.motor
    sls = m.Ls - m.Lm**2 / m.Lr
    tau_r = m.Lr / m.Rr
    knots = [step_knots([(0, 0), (0.5, w), (100, w)], [(0, 0), (1.0, 0), (1.001, tl), (100, tl)])
             for w, tl in STEADY_CASES]
    out, _ = run_chunk(CFG, list(range(len(knots))), 3.0, knots=knots)
    for x in out:
        v = x[-125:].astype(np.float64).mean(axis=0)
        u_d, u_q, i_d, i_q, w_r, w_s, torque = (v[C[k]] for k in
                                                 ("u_d", "u_q", "i_d", "i_q", "omega_r", "omega_s", "torque"))
        u_abs = math.hypot(u_d, u_q)
        assert abs(u_d - (m.Rs * i_d - w_s * sls * i_q)) < 5e-4 * u_abs
        assert abs(u_q - (m.Rs * i_q + w_s * m.Ls * i_d)) < 5e-4 * u_abs
        assert w_s - w_r == pytest.approx(i_q / (tau_r * i_d), rel=5e-4)
        assert torque == pytest.approx(1.5 * m.pole_pairs * m.Lm**2 / m.Lr * i_d * i_q, rel=5e-4)


def test_saturated_motor_magnetises_like_the_linear_one_at_rated_flux_only():
    """Same drive, same references: equal i_d at rated flux (the curve passes the rated point), a
    different operating point in field weakening (there the saturated motor's Lm is larger)."""
    knots = [step_knots([(0, 0), (0.3, w), (100, w)], [(0, 0), (100, 0)]) for w in (150.0, 430.0)]
    lin, _ = run_chunk(CFG, [0, 1], 2.0, knots=knots)
    sat, _ = run_chunk(sim_config({"motor": {"saturation": True}}), [0, 1], 2.0, knots=knots)
    i_d = C["i_d"]
    assert sat[0, -50:, i_d].mean() == pytest.approx(lin[0, -50:, i_d].mean(), rel=1e-3)
    assert abs(sat[1, -50:, i_d].mean() - lin[1, -50:, i_d].mean()) > 0.05 * lin[1, -50:, i_d].mean()


def test_voltage_and_current_limits_hold_over_whole_profiles():
    out_hard, diag_hard = run_chunk(CFG, [0], 7.0, with_diag=True, knots=[_hard_profile()])
    out_rand, diag_rand = run_chunk(CFG, [11, 12], 30.0, with_diag=True)
    out = np.concatenate([out_hard.reshape(-1, len(CHANNELS)), out_rand.reshape(-1, len(CHANNELS))])
    diag = np.concatenate([diag_hard, diag_rand])
    # full-rate peaks (every control period / every RK4 step) and the logged averages
    assert diag[:, K.D_UPEAK].max() <= U_MAX * (1 + 1e-9)
    assert np.hypot(out[:, C["u_d"]], out[:, C["u_q"]]).max() <= U_MAX * (1 + 1e-6)
    assert diag[:, K.D_IPEAK].max() <= 1.03 * I_MAX, diag[:, K.D_IPEAK]
    # the hard profile really braked above base speed at large torque (regenerating: T * w < 0)
    x = out_hard[0]
    brake = (np.abs(x[:, C["omega_r"]]) > 1.2 * W_BASE) & (x[:, C["torque"]] * x[:, C["omega_r"]] < 0)
    assert brake.sum() > 10 and np.abs(x[brake, C["torque"]]).max() > 20.0
    # and it reached the reference in between (control was not lost)
    assert abs(x[int(1.4 * 250), C["omega_r"]] - 2 * math.pi * 70) < 0.01 * 2 * math.pi * 70
    assert abs(x[int(3.4 * 250), C["omega_r"]] + 2 * math.pi * 70) < 0.01 * 2 * math.pi * 70


def test_drive_copes_with_a_plant_that_differs_from_its_model():
    """The sensor surrogate's corner: every parameter off in the bad direction, saturation on; the drive
    (tuned on the nominal motor) keeps voltage, current and speed under control over random profiles."""
    import dataclasses

    m = CFG.motor
    odd = dataclasses.replace(m, Rs=1.2 * m.Rs, Rr=1.3 * m.Rr, Lm=0.9 * m.Lm, J=0.5 * m.J, saturation=True,
                              friction_viscous=0.002)
    out, diag = run_chunk(CFG, [1, 5], 32.0, motors=[odd, odd], with_diag=True)
    assert diag[:, K.D_UPEAK].max() <= U_MAX * (1 + 1e-9)
    assert diag[:, K.D_IPEAK].max() <= 1.1 * I_MAX, diag[:, K.D_IPEAK]
    err = np.abs(out[..., C["omega_r"]] - out[..., C["speed_ref"]])
    assert np.median(err) < 1.0  # rad/s: on the set-points most of the time


def _energy_residuals(substeps, saturation=False):
    cfg = sim_config({"integration": {"substeps": substeps}, "motor": {"saturation": saturation}})
    _, d = run_chunk(cfg, [0], 7.0, with_diag=True, knots=[_hard_profile()])
    d = d[0]
    electric = d[K.D_EIN] - d[K.D_ECU] - d[K.D_EMECH] - (d[K.D_WMAG1] - d[K.D_WMAG0])
    mechanic = d[K.D_EMECH] - d[K.D_ELOAD] - (d[K.D_K1] - d[K.D_K0])
    scale = abs(d[K.D_EIN]) + d[K.D_ECU] + abs(d[K.D_EMECH])
    return electric, mechanic, scale, d


@pytest.mark.parametrize("saturation", [False, True])
def test_power_balance_within_integration_error(saturation):
    """1.5 (u_d i_d + u_q i_q) = copper loss + T W + dW_mag/dt, integrated over a hard profile.

    Also J dW/dt balance: electromagnetic work = load + friction work + kinetic energy change.
    """
    e3, m3, scale, d = _energy_residuals(3, saturation)
    assert d[K.D_ECU] > 1e3 and d[K.D_EIN] > 1e3  # a real energy flow, not an idle motor
    assert abs(e3) < 1e-6 * scale and abs(m3) < 1e-6 * scale
    # the residual is the trapezoid rule's error, not a modelling error: it shrinks as h^2
    e6, m6, _, _ = _energy_residuals(6, saturation)
    assert 0.15 < e6 / e3 < 0.35 and 0.15 < m6 / m3 < 0.35


def test_integration_step_is_converged():
    """The default 83 us RK4 step against a 4x finer one over random profiles: same data to < 0.1 %."""
    coarse = simulate(CFG, [7, 8], 10.0)
    fine = simulate(sim_config({"integration": {"substeps": 12}}), [7, 8], 10.0)
    scale = np.abs(fine).max(axis=(0, 1)) + 1e-9
    assert (np.abs(coarse - fine).max(axis=(0, 1)) / scale).max() < 1e-3


def test_same_seed_identical_bytes_and_seeds_differ():
    a = simulate(CFG, [3, 5, 7], 2.0)
    b = simulate(CFG, [3, 5, 7], 2.0)
    assert a.tobytes() == b.tobytes()
    # an experiment's data does not depend on the chunk or the batch it was simulated in
    alone = simulate(CFG, [5], 2.0)
    assert alone[0].tobytes() == a[1].tobytes()
    assert not np.array_equal(a[0], a[1])
    assert not np.array_equal(a[0, :, C["speed_ref"]], a[2, :, C["speed_ref"]])


def test_thread_count_does_not_change_bytes():
    import numba

    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = simulate(CFG, [21, 22, 23], 1.0)
        numba.set_num_threads(before)
        many = simulate(CFG, [21, 22, 23], 1.0)
    finally:
        numba.set_num_threads(before)
    assert one.tobytes() == many.tobytes()


def test_sample_and_average_logging_agree_in_steady_state():
    knots = [step_knots([(0, 0), (0.3, 250.0), (100, 250.0)], [(0, 0), (0.5, 0), (0.6, 12.0), (100, 12.0)])]
    avg, _ = run_chunk(CFG, [0], 2.0, knots=knots)
    smp, _ = run_chunk(sim_config({"logging": {"mode": "sample"}}), [0], 2.0, knots=knots)
    np.testing.assert_allclose(smp[0, -100:], avg[0, -100:], rtol=2e-3, atol=2e-2)
    # during the start-up ramp the sample lags the interval's mean by about half an interval
    assert not np.allclose(smp[0, 10:60, C["omega_r"]], avg[0, 10:60, C["omega_r"]], rtol=1e-3)


def test_compiled_matches_pure_python(tmp_path):
    path = tmp_path / "nojit.npy"
    code = ("import numpy as np, sys; from motorsweep.sim import sim_config, simulate; "
            "np.save(sys.argv[1], simulate(sim_config(), [3, 4], 0.2))")
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    subprocess.run([sys.executable, "-c", code, str(path)], check=True, env=env, timeout=120)
    pure = np.load(path)
    compiled = simulate(CFG, [3, 4], 0.2)
    np.testing.assert_allclose(compiled, pure, rtol=1e-6, atol=1e-4)
