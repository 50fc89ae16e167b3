"""The drive: indirect rotor-flux-oriented speed control with voltage-feedback field weakening.

docs/reference.md §2. Sampled at 4 kHz (Ts = 250 us); the voltage computed at t_k is applied during the next
period (one-sample computation delay, handled by the kernel). The drive is tuned on the *nominal* motor
(cfg.motor) even when the simulated plant differs (simulate(..., motors=...)).

One step at t_k, from the measured i_d, i_q (A, in the drive's own frame) and electrical speed (rad/s):
  1. speed filter (first order, 2 pi 500 rad/s) and rotor-flux model psi_est (nominal tau_r, measured i_d);
  2. field weakening: psi* = 1 Wb, a 1/omega feed-forward above fw_ff_base_hz, corrected by an integral
     loop that holds the commanded |u| at fw_voltage_frac x 326.6 V; psi* in [psi_min, psi_ref];
  3. i_d* = (psi* + k (psi* - psi_est)) / Lm (flux forcing, so the flux keeps up with fast speed ramps;
     i_d* >= -id_neg_frac x Imax); torque limit 1.5 np (Lm/Lr) psi_est sqrt(Imax^2 - i_d*^2), i.e. what
     Imax allows at the present flux;
  4. speed PI every `speed_every` periods on the filtered electrical speed, Kp = (J/np) 2 xi w0,
     Ki = (J/np) w0^2, conditional integration as anti-windup; i_q* = T* / (1.5 np (Lm/Lr) psi_est),
     |i*| <= Imax;
  5. slip = (Lm/tau_r) i_q* / psi_est (bounded by slip_max), omega_s = omega_measured + slip;
  6. dq current PIs, Kp = sigma Ls w_c, Ki = R' w_c (w_c = current_bw, R' = Rs + Rr (Lm/Lr)^2), with
     decoupling feed-forward (-omega_s sigma Ls i_q - (Lm/Lr) psi/tau_r, omega_s sigma Ls i_d +
     (Lm/Lr) omega_r psi); the voltage vector is scaled to 326.6 V, integrators frozen while limited.
psi_est is used where reference §2 writes psi_r*: equal in steady state, and orientation holds during flux
transients.
"""

from __future__ import annotations

import math

import numba
import numpy as np

# constants vector (controller_constants), one per simulate() call
(C_TS, C_SPEED_EVERY, C_KP_W, C_KI_W_TS, C_ALPHA_W, C_KP_I, C_KI_I_TS, C_PSI_REF, C_PSI_MIN, C_KFORCE,
 C_ID_NEG, C_SLIP_MAX, C_UMAX, C_IMAX, C_U_FW, C_FW_GAIN_TS, C_W_BASE, C_LM, C_KR, C_A_FLUX, C_SIGLS,
 C_KT, C_INV_TAUR) = range(23)
N_CTRL = 23

# state vector, one per experiment
S_W_F, S_PSI_EST, S_INTEG_W, S_T_REF, S_INTEG_D, S_INTEG_Q, S_DPSI, S_U_MAG = range(8)
N_STATE = 8


def controller_constants(cfg) -> np.ndarray:
    """float64 (N_CTRL,) gains and limits of the drive, from cfg.controller and the nominal cfg.motor."""
    m, c = cfg.motor, cfg.controller
    ts = 1.0 / c.control_hz
    j_el = m.J / m.pole_pairs  # inertia seen by electrical speed: (J/np) d(omega_r)/dt = T
    sls = m.Ls - m.Lm**2 / m.Lr
    r_eq = m.Rs + m.Rr * (m.Lm / m.Lr) ** 2  # resistance the current loop sees after decoupling
    tau_r = m.Lr / m.Rr
    v = np.empty(N_CTRL)
    v[C_TS] = ts
    v[C_SPEED_EVERY] = c.speed_every
    v[C_KP_W] = j_el * 2.0 * c.speed_xi * c.speed_omega0
    v[C_KI_W_TS] = j_el * c.speed_omega0**2 * ts * c.speed_every
    v[C_ALPHA_W] = 1.0 - math.exp(-c.speed_filter_bw * ts)
    # PI zero cancels the R/L pole: closed current loop ~ first order at current_bw
    v[C_KP_I] = sls * c.current_bw
    v[C_KI_I_TS] = r_eq * c.current_bw * ts
    v[C_PSI_REF] = c.psi_ref
    v[C_PSI_MIN] = c.psi_min
    v[C_KFORCE] = c.flux_forcing
    v[C_ID_NEG] = c.id_neg_frac * m.I_max
    v[C_SLIP_MAX] = c.slip_max
    v[C_UMAX] = m.U_max
    v[C_IMAX] = m.I_max
    v[C_U_FW] = c.fw_voltage_frac * m.U_max
    v[C_FW_GAIN_TS] = c.fw_bw * ts
    v[C_W_BASE] = 2.0 * math.pi * c.fw_ff_base_hz
    v[C_LM] = m.Lm
    v[C_KR] = m.Lm / m.Lr
    v[C_A_FLUX] = 1.0 - math.exp(-ts / tau_r)
    v[C_SIGLS] = sls
    v[C_KT] = 1.5 * m.pole_pairs * m.Lm / m.Lr
    v[C_INV_TAUR] = 1.0 / tau_r
    return v


@numba.njit(cache=True, inline="always")
def init_state(st, c, u_d0):
    """Drive at standstill, magnetised at psi_ref, applying u_d0 (V) to hold the magnetising current."""
    psi_ref = c[C_PSI_REF]
    st[S_W_F] = 0.0
    st[S_PSI_EST] = psi_ref
    st[S_INTEG_W] = 0.0
    st[S_T_REF] = 0.0
    # the d integrator holds u_d0 beyond the decoupling feed-forward
    st[S_INTEG_D] = u_d0 + c[C_KR] * c[C_INV_TAUR] * psi_ref
    st[S_INTEG_Q] = 0.0
    st[S_DPSI] = 0.0
    st[S_U_MAG] = 0.0


@numba.njit(cache=True, inline="always")
def control_step(st, c, k, i_d, i_q, w_m, speed_ref):
    """One control period k; updates `st`, returns (omega_s, u_d, u_q, t_lim).

    omega_s (rad/s) is the frame speed from now on; u_d, u_q (V) the voltage for the next period;
    t_lim (N*m) the torque the drive can give now (the kernel clips the load to it).
    """
    psi_ref = c[C_PSI_REF]
    psi_min = c[C_PSI_MIN]
    imax = c[C_IMAX]
    kr = c[C_KR]
    inv_taur = c[C_INV_TAUR]
    lm = c[C_LM]
    kt = c[C_KT]
    kp_w = c[C_KP_W]
    ki_w_ts = c[C_KI_W_TS]

    # 1. measurements: filtered speed, rotor-flux model
    w_f = st[S_W_F] + c[C_ALPHA_W] * (w_m - st[S_W_F])
    psi_est = st[S_PSI_EST] + c[C_A_FLUX] * (lm * i_d - st[S_PSI_EST])
    psi_e = psi_est if psi_est > 0.05 else 0.05

    # 2. field weakening: 1/omega feed-forward plus an integral loop on the commanded |u|
    aw = abs(w_f)
    w_base = c[C_W_BASE]
    psi_ff = psi_ref if aw <= w_base else psi_ref * w_base / aw
    dpsi = st[S_DPSI] + c[C_FW_GAIN_TS] * (c[C_U_FW] - st[S_U_MAG]) / (kr * (aw if aw > w_base else w_base))
    psi_star = psi_ff + dpsi
    if psi_star > psi_ref:
        dpsi = psi_ref - psi_ff
        psi_star = psi_ref
    elif psi_star < psi_min:
        dpsi = psi_min - psi_ff
        psi_star = psi_min

    # 3. d current with flux forcing; the torque Imax allows at the present flux
    id_ref = (psi_star + c[C_KFORCE] * (psi_star - psi_e)) / lm
    if id_ref < -c[C_ID_NEG]:
        id_ref = -c[C_ID_NEG]
    elif id_ref > 0.95 * imax:
        id_ref = 0.95 * imax
    iq_max = math.sqrt(imax * imax - id_ref * id_ref)
    t_lim = kt * psi_e * iq_max

    # 4. speed PI (every speed_every periods), conditional integration as anti-windup
    integ_w = st[S_INTEG_W]
    t_ref = st[S_T_REF]
    if k % int(c[C_SPEED_EVERY]) == 0:
        e_w = speed_ref - w_f
        t_un = kp_w * e_w + integ_w
        if t_un > t_lim:
            if e_w < 0.0:
                integ_w += ki_w_ts * e_w
        elif t_un < -t_lim:
            if e_w > 0.0:
                integ_w += ki_w_ts * e_w
        else:
            integ_w += ki_w_ts * e_w
        if integ_w > t_lim:
            integ_w = t_lim
        elif integ_w < -t_lim:
            integ_w = -t_lim
        t_ref = kp_w * e_w + integ_w
    if t_ref > t_lim:
        t_ref = t_lim
    elif t_ref < -t_lim:
        t_ref = -t_lim
    iq_ref = t_ref / (kt * psi_e)
    if iq_ref > iq_max:
        iq_ref = iq_max
    elif iq_ref < -iq_max:
        iq_ref = -iq_max

    # 5. indirect FOC: frame = rotor + slip; the slip is bounded (below the breakdown slip) so that a
    # flux estimate that has collapsed in a transient cannot throw the frame away
    slip = lm * inv_taur * iq_ref / psi_e
    slip_max = c[C_SLIP_MAX]
    if slip > slip_max:
        slip = slip_max
    elif slip < -slip_max:
        slip = -slip_max
    w_s = w_m + slip

    # 6. dq current PIs with decoupling feed-forward; vector limit; integrators frozen when limited
    e_d = id_ref - i_d
    e_q = iq_ref - i_q
    sls = c[C_SIGLS]
    kp_i = c[C_KP_I]
    ff_d = -w_s * sls * i_q - kr * inv_taur * psi_e
    ff_q = w_s * sls * i_d + kr * w_m * psi_e
    n_id = st[S_INTEG_D] + c[C_KI_I_TS] * e_d
    n_iq = st[S_INTEG_Q] + c[C_KI_I_TS] * e_q
    u_d = ff_d + kp_i * e_d + n_id
    u_q = ff_q + kp_i * e_q + n_iq
    u_mag = math.sqrt(u_d * u_d + u_q * u_q)
    umax = c[C_UMAX]
    if u_mag > umax:
        sc = umax / u_mag
        u_d *= sc
        u_q *= sc
    else:
        st[S_INTEG_D] = n_id
        st[S_INTEG_Q] = n_iq

    st[S_W_F] = w_f
    st[S_PSI_EST] = psi_est
    st[S_INTEG_W] = integ_w
    st[S_T_REF] = t_ref
    st[S_DPSI] = dpsi
    st[S_U_MAG] = u_mag  # unlimited magnitude: the field-weakening loop's measurement
    return w_s, u_d, u_q, t_lim
