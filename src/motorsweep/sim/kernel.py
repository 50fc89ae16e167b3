"""The numba kernel: indirect rotor-flux-oriented controller + load + 250 Hz logger around the plant.

Everything per experiment is scalar float64 locals; nothing is allocated inside the time loop. One call
runs a batch of experiments in parallel (`prange`); each experiment is independent and its arithmetic
does not depend on the thread that runs it, so results are bit-identical for any thread count or batch.
fastmath stays off for the same reason. Works unchanged under NUMBA_DISABLE_JIT=1 (prange is range).

Time structure, per control period Ts (4 kHz), at t_k:
  1. the drive (controller.py) samples i_d, i_q (in its own frame) and the speed, and computes the frame
     speed omega_s used from now on and the voltage u_k, applied during the *next* period (one-sample
     computation delay);
  2. the plant (plant.py) is integrated over [t_k, t_k+1] with `substeps` RK4 steps, the voltage computed
     one period earlier and omega_s held; load and Coulomb friction are sampled at t_k and held over the
     period as well (their smoothed sign, a sqrt + division, would otherwise sit on every RK4 step's
     dependency chain; the speed moves < 0.5 mechanical rad/s in one period);
  3. every `per_log` periods one row of the output is written (average or sample, see simulate.py).

Parameter vectors (built by simulate.py; the index constants are the contract):
    plant (n, N_PLANT): per experiment, the motor that is simulated (layout in plant.py), with its
                        optional effects (dead-time, thermal drift; all zero = off, see below).
    ctrl  (N_CTRL,):    the drive's gains and limits, from the nominal motor (layout in controller.py).
    run   (N_RUN,):     load smoothing and clipping, RK4 steps per period, logging (below).
    aux   (n, n_log or 0, N_AUX): optional per-row extras (frame angle, winding temperature, Rs, Rr).

Plant effects (params.PlantEffects), both off by default, so the numbers of the plain simulator do not
change when they are off:
  * dead-time: the plant gets the commanded voltage plus, per phase, -U_dt tanh(i_x / I_band) (the
    inverter's dead-time error, a smoothed sign of the phase current), transformed to the drive's dq
    frame with the frame angle at the middle of the period and held over it, like the voltage. The
    currents are those at t_k. The logged u_d, u_q stay the command.
  * thermal drift: one lumped winding temperature T, tau dT/dt = T_amb + R_th P_cu - T (P_cu: stator +
    rotor copper losses at the period's end, explicit Euler per period, tau >> Ts), and
    Rs, Rr = R(T_ref) (1 + alpha (T - T_ref)) updated every period.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .controller import C_PSI_REF, C_TS, N_STATE, control_step, init_state
from .plant import (
    P_ALPHA,
    P_BV,
    P_C2,
    P_C3,
    P_DT_I,
    P_DT_U,
    P_J,
    P_K1,
    P_K2,
    P_LM,
    P_LSR,
    P_LSS,
    P_LU_INV,
    P_NP,
    P_RR,
    P_RS,
    P_RTH,
    P_SAT,
    P_T0,
    P_TAMB,
    P_TAU_TH,
    P_TC,
    P_TH,
    P_TREF,
    mag_current,
    magnetic_energy,
    rk4_linear,
    rk4_sat,
    sat_currents,
)

# run vector layout (load, integration and logging settings)
R_LOAD_EPS, R_LOAD_CLIP, R_SUBSTEPS, R_PER_LOG, R_LOG_AVG = range(5)
N_RUN = 5

# channel columns of the output (motorsweep.signals.CHANNELS order)
U_D, U_Q, I_D, I_Q, OMEGA_R, OMEGA_S, TORQUE, SPEED_REF, LOAD_REF = range(9)
N_CH = 9

# aux columns: drive's frame angle (rad, in [0, 2 pi), integral of omega_s from 0 at t = 0), winding
# temperature (degC), plant Rs and Rr (ohm); instantaneous values at the end of each log interval
A_THETA, A_TEMP, A_RS, A_RR = range(4)
N_AUX = 4

# energy diagnostics (J), per experiment: input, copper loss, electromagnetic-to-mechanical,
# magnetic energy at start and end, load + friction work, kinetic energy at start and end.
# Also the largest |i| (A) over all RK4 steps and the largest applied |u| (V), at full rate.
D_EIN, D_ECU, D_EMECH, D_WMAG0, D_WMAG1, D_ELOAD, D_K0, D_K1, D_IPEAK, D_UPEAK = range(10)
N_DIAG = 10


@numba.njit(cache=True, inline="always")
def _knot_value(tk, vk, ptr, t):
    """Advance the knot pointer to the segment holding `t`; return (value, ptr)."""
    last = tk.shape[0] - 2
    while ptr < last and tk[ptr + 1] <= t:
        ptr += 1
    t0 = tk[ptr]
    t1 = tk[ptr + 1]
    x = (t - t0) / (t1 - t0)
    if x > 1.0:
        x = 1.0
    return vk[ptr] + (vk[ptr + 1] - vk[ptr]) * x, ptr


@numba.njit(cache=True)
def simulate_one(plant, ctrl, run, ts_k, vs_k, tl_k, vl_k, out, diag, with_diag, aux):
    """One experiment: fill `out` (n_log, N_CH) float32, if with_diag `diag` (N_DIAG,) float64, and
    `aux` (n_log, N_AUX) float64 unless it has no rows."""
    # --- plant constants (the simulated motor) ---
    rs = plant[P_RS]
    rr = plant[P_RR]
    # thermal drift (off: rs, rr stay as given); R(T_ref) kept to rescale from
    thermal = plant[P_TH] > 0.5
    rs_ref = rs
    rr_ref = rr
    alpha = plant[P_ALPHA]
    t_ref = plant[P_TREF]
    temp = plant[P_T0]
    t_amb = plant[P_TAMB]
    r_th = plant[P_RTH]
    inv_tau_th = 1.0 / plant[P_TAU_TH] if thermal else 0.0
    if thermal:
        fr = 1.0 + alpha * (temp - t_ref)
        rs = rs_ref * fr
        rr = rr_ref * fr
    dt_u = plant[P_DT_U]  # dead-time voltage, V (0: off)
    dead = dt_u > 0.0
    inv_dt_i = 1.0 / plant[P_DT_I] if dead else 0.0
    has_aux = aux.shape[0] > 0
    theta = 0.0  # the drive's frame angle, rad
    two_pi = 2.0 * math.pi
    sq3_2 = 0.5 * math.sqrt(3.0)
    inv_sq3 = 1.0 / math.sqrt(3.0)
    lm = plant[P_LM]
    lss = plant[P_LSS]
    lsr = plant[P_LSR]
    ls = lm + lss
    lr = lm + lsr
    npp = plant[P_NP]
    inv_j = 1.0 / plant[P_J]
    bv = plant[P_BV]
    tc = plant[P_TC]
    sls = ls - lm * lm / lr  # sigma Ls, H
    inv_sls = 1.0 / sls
    a_r = rr / lr  # 1/tau_r
    b_r = lm * rr / lr  # Lm/tau_r
    kr = lm / lr
    kt = 1.5 * npp * kr
    g = inv_sls * (rs + kr * b_r)
    hr = inv_sls * kr * a_r
    mr = inv_sls * kr
    sat = plant[P_SAT] > 0.5
    inv_lss = 1.0 / lss
    inv_lsr = 1.0 / lsr
    lu_inv = plant[P_LU_INV]
    k1 = plant[P_K1]
    k2 = plant[P_K2]
    c2 = plant[P_C2]
    c3 = plant[P_C3]
    kt_s = 1.5 * npp
    inv_np = 1.0 / npp
    kj = kt * npp * inv_j  # folded constants of the electrical-speed equation (plant.py)
    kj_s = kt_s * npp * inv_j
    bj = bv * inv_j
    np_j = npp * inv_j
    # --- drive and run constants ---
    ts = ctrl[C_TS]
    psi_ref = ctrl[C_PSI_REF]
    eps = run[R_LOAD_EPS]
    eps2 = eps * eps
    load_clip = run[R_LOAD_CLIP]  # fraction of the drive's torque limit; 0: no clipping
    n_sub = int(run[R_SUBSTEPS])
    per_log = int(run[R_PER_LOG])
    log_avg = run[R_LOG_AVG] > 0.5
    h = ts / n_sub
    n_log = out.shape[0]

    # --- initial state: magnetised at the flux reference, at rest, no load (i_r = 0, i_s = i_m) ---
    # x_d, x_q: the first two states, stator current (linear) or stator flux (saturating model)
    if sat:
        i_d = mag_current(psi_ref, lu_inv, k1, k2, c2, c3)[0]
        x_d = lss * i_d + psi_ref
    else:
        i_d = psi_ref / lm
        x_d = i_d
    i_q = 0.0
    x_q = 0.0
    p_d = psi_ref
    p_q = 0.0
    ir_d = 0.0
    ir_q = 0.0
    psi_m = psi_ref
    w_e = 0.0  # electrical rotor speed, rad/s (the plant's fifth state, np x mechanical)
    u_d_app = rs * i_d  # voltage applied during the present period (computed one period earlier)
    u_q_app = 0.0
    st = np.empty(N_STATE)  # the drive's state (controller.py)
    init_state(st, ctrl, u_d_app)
    ps = 0
    pl = 0
    u_d_last = u_d_app
    u_q_last = u_q_app
    w_s = 0.0
    speed_ref = 0.0
    load_ref = 0.0
    torque = kt * (p_d * i_q - p_q * i_d)

    if with_diag:
        diag[:] = 0.0
        diag[D_WMAG0] = magnetic_energy(
            i_d, i_q, ir_d, ir_q, psi_m, lm, lss, lsr, sat, lu_inv, k1, k2, c2, c3)
        diag[D_K0] = 0.5 * plant[P_J] * (w_e * inv_np) ** 2
    p_in_prev = 0.0
    p_l_prev = 0.0
    p_m_prev = torque * w_e * inv_np
    p_cu_prev = 1.5 * rs * (i_d * i_d + i_q * i_q)

    # trapezoid accumulators of one log interval; *_0 = value at the interval's start
    i_d0 = i_d
    i_q0 = i_q
    w0 = w_e
    tq0 = torque
    inv_n_avg = 1.0 / (per_log * n_sub)

    k = 0
    for j in range(n_log):
        a_ud = 0.0
        a_uq = 0.0
        a_id = 0.0
        a_iq = 0.0
        a_w = 0.0
        a_ws = 0.0
        a_tq = 0.0
        a_sr = 0.0
        a_lr = 0.0
        for _m in range(per_log):
            t = k * ts
            speed_ref, ps = _knot_value(ts_k, vs_k, ps, t)
            load_ref, pl = _knot_value(tl_k, vl_k, pl, t)
            # ===== controller at t_k: frame speed from now on, voltage for the next period =====
            w_s, u_d_next, u_q_next, t_lim = control_step(st, ctrl, k, i_d, i_q, w_e, speed_ref)

            t_clip = load_clip * t_lim if load_clip > 0.0 else 1e300

            # the voltage the plant gets: the command, plus the dead-time error when that is on
            u_pd = u_d_app
            u_pq = u_q_app
            if dead:
                th = theta + 0.5 * w_s * ts
                c_th = math.cos(th)
                s_th = math.sin(th)
                i_al = i_d * c_th - i_q * s_th
                i_be = i_d * s_th + i_q * c_th
                e_a = -dt_u * math.tanh(i_al * inv_dt_i)
                e_b = -dt_u * math.tanh((-0.5 * i_al + sq3_2 * i_be) * inv_dt_i)
                e_c = -dt_u * math.tanh((-0.5 * i_al - sq3_2 * i_be) * inv_dt_i)
                e_al = (2.0 / 3.0) * (e_a - 0.5 * (e_b + e_c))  # amplitude-invariant Clarke
                e_be = (e_b - e_c) * inv_sq3
                u_pd += e_al * c_th + e_be * s_th
                u_pq += -e_al * s_th + e_be * c_th

            # ===== plant over [t_k, t_k+1]: RK4 with the held voltage u_app and frame speed w_s =====
            if with_diag:
                # u and the load change at t_k: the trapezoid's left end uses this period's values
                p_in_prev = 1.5 * (u_pd * i_d + u_pq * i_q)
                u_abs = math.sqrt(u_pd * u_pd + u_pq * u_pq)
                if u_abs > diag[D_UPEAK]:
                    diag[D_UPEAK] = u_abs
            ud_s = u_pd * inv_sls
            uq_s = u_pq * inv_sls
            # Load and Coulomb friction are sampled at t_k and held over the period, like the voltage:
            # their smoothed sign (a sqrt and a division) then sits once per period on the speed's
            # dependency chain instead of once per RK4 step.
            w_mech = w_e * inv_np
            sgn = w_mech / math.sqrt(w_mech * w_mech + eps2)
            t_l = load_ref * sgn
            t_l = min(max(t_l, -t_clip), t_clip) + tc * sgn
            tl_e = t_l * np_j
            for _s in range(n_sub):
                if with_diag:
                    w_mech = w_e * inv_np
                    p_l_prev = (t_l + bv * w_mech) * w_mech
                if sat:
                    x_d, x_q, p_d, p_q, w_e = rk4_sat(
                        x_d, x_q, p_d, p_q, w_e, h, u_pd, u_pq, w_s, tl_e, rs, rr, inv_lss, inv_lsr,
                        lu_inv, k1, k2, c2, c3, kj_s, bj)
                    i_d, i_q, ir_d, ir_q, psi_m = sat_currents(
                        x_d, x_q, p_d, p_q, inv_lss, inv_lsr, lu_inv, k1, k2, c2, c3)
                    torque = kt_s * (x_d * i_q - x_q * i_d)
                else:
                    x_d, x_q, p_d, p_q, w_e = rk4_linear(
                        x_d, x_q, p_d, p_q, w_e, h, ud_s, uq_s, w_s, tl_e, g, hr, mr, a_r, b_r, kj, bj)
                    i_d = x_d
                    i_q = x_q
                    torque = kt * (p_d * i_q - p_q * i_d)
                a_id += i_d
                a_iq += i_q
                a_w += w_e
                a_tq += torque
                if with_diag:
                    # power terms at the step's end; trapezoid with the previous end (error O(h^2))
                    if not sat:
                        ir_d = (p_d - lm * i_d) / lr
                        ir_q = (p_q - lm * i_q) / lr
                    p_in = 1.5 * (u_pd * i_d + u_pq * i_q)
                    p_cu = 1.5 * (rs * (i_d * i_d + i_q * i_q) + rr * (ir_d * ir_d + ir_q * ir_q))
                    w_mech = w_e * inv_np
                    p_m = torque * w_mech
                    p_l = (t_l + bv * w_mech) * w_mech
                    diag[D_EIN] += 0.5 * h * (p_in + p_in_prev)
                    diag[D_ECU] += 0.5 * h * (p_cu + p_cu_prev)
                    diag[D_EMECH] += 0.5 * h * (p_m + p_m_prev)
                    diag[D_ELOAD] += 0.5 * h * (p_l + p_l_prev)
                    p_in_prev = p_in
                    p_cu_prev = p_cu
                    p_m_prev = p_m
                    p_l_prev = p_l
                    i_abs = math.sqrt(i_d * i_d + i_q * i_q)
                    if i_abs > diag[D_IPEAK]:
                        diag[D_IPEAK] = i_abs
            if thermal:
                if not sat:
                    ir_d = (p_d - lm * i_d) / lr
                    ir_q = (p_q - lm * i_q) / lr
                p_cu_w = 1.5 * (rs * (i_d * i_d + i_q * i_q) + rr * (ir_d * ir_d + ir_q * ir_q))
                temp += ts * inv_tau_th * (t_amb + r_th * p_cu_w - temp)
                fr = 1.0 + alpha * (temp - t_ref)
                rs = rs_ref * fr
                rr = rr_ref * fr
                a_r = rr / lr
                b_r = lm * rr / lr
                g = inv_sls * (rs + kr * b_r)
                hr = inv_sls * kr * a_r
            theta += w_s * ts
            if theta >= two_pi:
                theta -= two_pi
            elif theta < 0.0:
                theta += two_pi
            a_ud += u_d_app  # logged: the command, not what dead-time made of it
            a_uq += u_q_app
            a_ws += w_s
            a_sr += speed_ref
            a_lr += load_ref
            # the one-sample delay: what was computed at t_k is applied from t_k+1
            u_d_last = u_d_app
            u_q_last = u_q_app
            u_d_app = u_d_next
            u_q_app = u_q_next
            k += 1

        # ===== log one 1/rate interval =====
        row = out[j]
        if log_avg:
            inv_p = 1.0 / per_log
            row[U_D] = a_ud * inv_p
            row[U_Q] = a_uq * inv_p
            row[I_D] = (a_id + 0.5 * (i_d0 - i_d)) * inv_n_avg
            row[I_Q] = (a_iq + 0.5 * (i_q0 - i_q)) * inv_n_avg
            row[OMEGA_R] = (a_w + 0.5 * (w0 - w_e)) * inv_n_avg
            row[OMEGA_S] = a_ws * inv_p
            row[TORQUE] = (a_tq + 0.5 * (tq0 - torque)) * inv_n_avg
            row[SPEED_REF] = a_sr * inv_p
            row[LOAD_REF] = a_lr * inv_p
        else:
            # instantaneous at the interval's end; u and omega_s of the period that just ended
            row[U_D] = u_d_last
            row[U_Q] = u_q_last
            row[I_D] = i_d
            row[I_Q] = i_q
            row[OMEGA_R] = w_e
            row[OMEGA_S] = w_s
            row[TORQUE] = torque
            row[SPEED_REF] = speed_ref
            row[LOAD_REF] = load_ref
        if has_aux:
            arow = aux[j]
            arow[A_THETA] = theta
            arow[A_TEMP] = temp
            arow[A_RS] = rs
            arow[A_RR] = rr
        i_d0 = i_d
        i_q0 = i_q
        w0 = w_e
        tq0 = torque

    if with_diag:
        diag[D_WMAG1] = magnetic_energy(
            i_d, i_q, ir_d, ir_q, psi_m, lm, lss, lsr, sat, lu_inv, k1, k2, c2, c3)
        diag[D_K1] = 0.5 * plant[P_J] * (w_e * inv_np) ** 2


@numba.njit(cache=True, parallel=True)
def simulate_batch(plant, ctrl, run, ts_k, vs_k, tl_k, vl_k, out, diag, with_diag, aux):
    """All experiments of a chunk, in parallel.

    plant (n, N_PLANT) f64; ctrl (N_CTRL,) f64 (controller.py); run (N_RUN,) f64;
    ts_k/vs_k and tl_k/vl_k (n, K) f64 speed and load knots (time s, value rad/s or N*m);
    out (n, n_log, N_CH) f32, filled; diag (n, N_DIAG) f64, filled if with_diag;
    aux (n, n_log, N_AUX) f64 filled, or (n, 0, N_AUX) for none.
    """
    for e in numba.prange(out.shape[0]):
        simulate_one(plant[e], ctrl, run, ts_k[e], vs_k[e], tl_k[e], vl_k[e], out[e], diag[e], with_diag,
                     aux[e])
