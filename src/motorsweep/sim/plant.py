"""The motor: fifth-order induction-machine model in the rotating frame, and one RK4 step of it.

Two forms of the same machine, both in the frame rotating at omega_s (rad/s), j = rotation by +90 deg:

* linear magnetics (default), state (i_d, i_q, psi_rd, psi_rq, W), docs/reference.md §2:
      dpsi_r/dt      = -psi_r/tau_r + (Lm/tau_r) i - j (omega_s - np W) psi_r
      sigma Ls di/dt = u - Rs i - j omega_s sigma Ls i - (Lm/Lr)(dpsi_r/dt + j omega_s psi_r)
* main-flux saturation (MotorParams.saturation), state (psi_sd, psi_sq, psi_rd, psi_rq, W):
      dpsi_s/dt = u - Rs i_s - j omega_s psi_s
      dpsi_r/dt = -Rr i_r - j (omega_s - np W) psi_r
      psi_s = L_sigma_s i_s + psi_m,  psi_r = L_sigma_r i_r + psi_m,  psi_m parallel to i_m = i_s + i_r,
      |i_m| = I(|psi_m|) the magnetising curve below.
Both: torque T = 1.5 np (psi_s x i_s) = 1.5 np (Lm/Lr)(psi_rd i_q - psi_rq i_d) for linear magnetics,
and J dW/dt = T - T_held - B W (T_held: load + Coulomb friction, held over the control period; W
mechanical).
The code integrates the electrical speed w_e = np W (rad/s): dw_e/dt = kj T' - tl_e - bj w_e with the
constants folded (kj = np 1.5 np (Lm/Lr) / J for T' = psi_rd i_q - psi_rq i_d, tl_e = np T_held / J,
bj = B / J), which shortens the torque -> speed -> current dependency chain that bounds RK4's speed.

Magnetising curve (saturation): linear with Lm_unsat up to the low knee psi_1; above it the current grows
with an extra c2 (psi - psi_1)^2, above the high knee psi_2 also c3 (psi - psi_2)^3 (iron fully saturated).
c2 is chosen so that the curve passes through the rated point (psi_nom, psi_nom / Lm): at rated flux the
saturated motor magnetises like the linear one; below it its Lm is larger (up to Lm_unsat), above smaller.
c3 = 4 c2 / (psi_2 - psi_1). The stored field energy is W_m = integral of I(psi) dpsi (closed form below),
so the power balance holds for both forms.
"""

from __future__ import annotations

import math

import numba

# plant vector layout (one row per experiment)
P_RS, P_RR, P_LM, P_LSS, P_LSR, P_NP, P_J, P_BV, P_TC, P_SAT, P_LU_INV, P_K1, P_K2, P_C2, P_C3 = range(15)
# optional plant effects (params.PlantEffects; all zero = off): inverter dead-time voltage (V) and the
# current (A) over which its sign is smoothed; lumped winding thermal model: on flag, start and ambient
# temperature (degC), time constant (s), thermal resistance (K/W), resistance coefficient (1/K) and the
# temperature (degC) at which Rs, Rr are given.
P_DT_U, P_DT_I, P_TH, P_T0, P_TAMB, P_TAU_TH, P_RTH, P_ALPHA, P_TREF = range(15, 24)
N_PLANT = 24

NEWTON_ITERS = 3  # from the linear-curve upper bound: error ~1e-2 -> 1e-4 -> 1e-8 -> 1e-16


@numba.njit(cache=True, inline="always")
def deriv_linear(i_d, i_q, p_d, p_q, w_e, ud_s, uq_s, w_s, tl_e, g, hr, mr, a_r, b_r, kj, bj):
    """Derivatives of the linear model, the current equations with dpsi_r/dt substituted:
        di_d/dt = u_d/sLs - g i_d + w_s i_q + hr psi_d + mr w_e psi_q
        di_q/dt = u_q/sLs - g i_q - w_s i_d + hr psi_q - mr w_e psi_d
    g = (Rs + (Lm/Lr) Lm/tau_r)/sLs, hr = (Lm/Lr)/(tau_r sLs), mr = (Lm/Lr)/sLs, w_e = np W (rad/s);
    ud_s, uq_s = u/sLs. The terms that depend on the previous stage's speed are added last.
    """
    w_sl = w_s - w_e  # slip pulsation, rad/s
    dp_d = (b_r * i_d - a_r * p_d) + w_sl * p_q
    dp_q = (b_r * i_q - a_r * p_q) - w_sl * p_d
    mw = mr * w_e
    di_d = (ud_s - g * i_d + w_s * i_q + hr * p_d) + mw * p_q
    di_q = (uq_s - g * i_q - w_s * i_d + hr * p_q) - mw * p_d
    dw_e = kj * (p_d * i_q - p_q * i_d) - (tl_e + bj * w_e)
    return di_d, di_q, dp_d, dp_q, dw_e


@numba.njit(cache=True, inline="always")
def rk4_linear(i_d, i_q, p_d, p_q, w, h, ud_s, uq_s, w_s, tl_e, g, hr, mr, a_r, b_r, kj, bj):
    """One classical RK4 step of length h (s) of the linear model; returns the new state."""
    hh = 0.5 * h
    k1d, k1q, k1pd, k1pq, k1w = deriv_linear(
        i_d, i_q, p_d, p_q, w, ud_s, uq_s, w_s, tl_e, g, hr, mr, a_r, b_r, kj, bj)
    k2d, k2q, k2pd, k2pq, k2w = deriv_linear(
        i_d + hh * k1d, i_q + hh * k1q, p_d + hh * k1pd, p_q + hh * k1pq, w + hh * k1w,
        ud_s, uq_s, w_s, tl_e, g, hr, mr, a_r, b_r, kj, bj)
    k3d, k3q, k3pd, k3pq, k3w = deriv_linear(
        i_d + hh * k2d, i_q + hh * k2q, p_d + hh * k2pd, p_q + hh * k2pq, w + hh * k2w,
        ud_s, uq_s, w_s, tl_e, g, hr, mr, a_r, b_r, kj, bj)
    k4d, k4q, k4pd, k4pq, k4w = deriv_linear(
        i_d + h * k3d, i_q + h * k3q, p_d + h * k3pd, p_q + h * k3pq, w + h * k3w,
        ud_s, uq_s, w_s, tl_e, g, hr, mr, a_r, b_r, kj, bj)
    h6 = h / 6.0
    return (i_d + h6 * (k1d + 2.0 * (k2d + k3d) + k4d),
            i_q + h6 * (k1q + 2.0 * (k2q + k3q) + k4q),
            p_d + h6 * (k1pd + 2.0 * (k2pd + k3pd) + k4pd),
            p_q + h6 * (k1pq + 2.0 * (k2pq + k3pq) + k4pq),
            w + h6 * (k1w + 2.0 * (k2w + k3w) + k4w))


@numba.njit(cache=True, inline="always")
def mag_current(psi, lu_inv, k1, k2, c2, c3):
    """Magnetising curve: |i_m| (A) at |psi_m| = psi (Wb), and its slope d|i_m|/dpsi (A/Wb)."""
    i = psi * lu_inv
    di = lu_inv
    if psi > k1:
        x = psi - k1
        i += c2 * x * x
        di += 2.0 * c2 * x
        if psi > k2:
            y = psi - k2
            i += c3 * y * y * y
            di += 3.0 * c3 * y * y
    return i, di


@numba.njit(cache=True)
def mag_energy_density(psi, lu_inv, k1, k2, c2, c3):
    """Integral of the magnetising curve from 0 to psi, J per (A*Wb) of the dq model (x1.5 for the motor)."""
    e = 0.5 * psi * psi * lu_inv
    if psi > k1:
        x = psi - k1
        e += c2 * x * x * x / 3.0
        if psi > k2:
            y = psi - k2
            e += 0.25 * c3 * y * y * y * y
    return e


@numba.njit(cache=True, inline="always")
def sat_currents(fs_d, fs_q, fr_d, fr_q, inv_lss, inv_lsr, lu_inv, k1, k2, c2, c3):
    """Stator and rotor currents (A) and |psi_m| (Wb) from the fluxes, with the saturated main flux.

    i_m = A - G psi_m with A = psi_s/Lss + psi_r/Lsr, G = 1/Lss + 1/Lsr; psi_m is parallel to i_m, hence
    to A, so one scalar equation remains: I(|psi_m|) + G |psi_m| = |A|, solved by Newton from the
    linear-curve solution (an upper bound, the curve is convex: monotone convergence).
    """
    a_d = fs_d * inv_lss + fr_d * inv_lsr
    a_q = fs_q * inv_lss + fr_q * inv_lsr
    a = math.sqrt(a_d * a_d + a_q * a_q)
    gs = inv_lss + inv_lsr
    psi = a / (gs + lu_inv)
    for _ in range(NEWTON_ITERS):
        i, di = mag_current(psi, lu_inv, k1, k2, c2, c3)
        psi -= (i + gs * psi - a) / (di + gs)
    s = psi / a if a > 0.0 else 0.0
    pm_d = s * a_d
    pm_q = s * a_q
    return ((fs_d - pm_d) * inv_lss, (fs_q - pm_q) * inv_lss,
            (fr_d - pm_d) * inv_lsr, (fr_q - pm_q) * inv_lsr, psi)


@numba.njit(cache=True, inline="always")
def deriv_sat(fs_d, fs_q, fr_d, fr_q, w_e, u_d, u_q, w_s, tl_e, rs, rr, inv_lss, inv_lsr,
              lu_inv, k1, k2, c2, c3, kj_s, bj):
    """Derivatives of the saturating model (flux state); kj_s = np 1.5 np / J (torque psi_s x i_s)."""
    is_d, is_q, ir_d, ir_q, _ = sat_currents(fs_d, fs_q, fr_d, fr_q, inv_lss, inv_lsr, lu_inv, k1, k2, c2, c3)
    w_sl = w_s - w_e
    dfs_d = u_d - rs * is_d + w_s * fs_q
    dfs_q = u_q - rs * is_q - w_s * fs_d
    dfr_d = -rr * ir_d + w_sl * fr_q
    dfr_q = -rr * ir_q - w_sl * fr_d
    dw_e = kj_s * (fs_d * is_q - fs_q * is_d) - (tl_e + bj * w_e)
    return dfs_d, dfs_q, dfr_d, dfr_q, dw_e


@numba.njit(cache=True)
def rk4_sat(fs_d, fs_q, fr_d, fr_q, w, h, u_d, u_q, w_s, tl_e, rs, rr, inv_lss, inv_lsr,
            lu_inv, k1, k2, c2, c3, kj_s, bj):
    """One classical RK4 step of length h (s) of the saturating model; returns the new state."""
    hh = 0.5 * h
    k1a, k1b, k1c, k1e, k1w = deriv_sat(fs_d, fs_q, fr_d, fr_q, w, u_d, u_q, w_s, tl_e, rs, rr,
                                        inv_lss, inv_lsr, lu_inv, k1, k2, c2, c3, kj_s, bj)
    k2a, k2b, k2c, k2e, k2w = deriv_sat(fs_d + hh * k1a, fs_q + hh * k1b, fr_d + hh * k1c, fr_q + hh * k1e,
                                        w + hh * k1w, u_d, u_q, w_s, tl_e, rs, rr,
                                        inv_lss, inv_lsr, lu_inv, k1, k2, c2, c3, kj_s, bj)
    k3a, k3b, k3c, k3e, k3w = deriv_sat(fs_d + hh * k2a, fs_q + hh * k2b, fr_d + hh * k2c, fr_q + hh * k2e,
                                        w + hh * k2w, u_d, u_q, w_s, tl_e, rs, rr,
                                        inv_lss, inv_lsr, lu_inv, k1, k2, c2, c3, kj_s, bj)
    k4a, k4b, k4c, k4e, k4w = deriv_sat(fs_d + h * k3a, fs_q + h * k3b, fr_d + h * k3c, fr_q + h * k3e,
                                        w + h * k3w, u_d, u_q, w_s, tl_e, rs, rr,
                                        inv_lss, inv_lsr, lu_inv, k1, k2, c2, c3, kj_s, bj)
    h6 = h / 6.0
    return (fs_d + h6 * (k1a + 2.0 * (k2a + k3a) + k4a),
            fs_q + h6 * (k1b + 2.0 * (k2b + k3b) + k4b),
            fr_d + h6 * (k1c + 2.0 * (k2c + k3c) + k4c),
            fr_q + h6 * (k1e + 2.0 * (k2e + k3e) + k4e),
            w + h6 * (k1w + 2.0 * (k2w + k3w) + k4w))


@numba.njit(cache=True)
def magnetic_energy(i_d, i_q, ir_d, ir_q, psi_m, lm, lss, lsr, sat, lu_inv, k1, k2, c2, c3):
    """Energy in the windings' fields, J: 1.5 x (Lss|i_s|^2/2 + Lsr|i_r|^2/2 + main-field energy)."""
    leak = 0.5 * (lss * (i_d * i_d + i_q * i_q) + lsr * (ir_d * ir_d + ir_q * ir_q))
    if sat:
        main = mag_energy_density(psi_m, lu_inv, k1, k2, c2, c3)
    else:
        im_d = i_d + ir_d
        im_q = i_q + ir_q
        main = 0.5 * lm * (im_d * im_d + im_q * im_q)
    return 1.5 * (leak + main)
