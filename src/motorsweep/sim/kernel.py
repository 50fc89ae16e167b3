"""The numba kernel: indirect rotor-flux-oriented controller + load + 250 Hz logger around the plant.

Everything per experiment is scalar float64 locals; nothing is allocated inside the time loop. One call
runs a batch of experiments in parallel (`prange`); each experiment is independent and its arithmetic
does not depend on the thread that runs it, so results are bit-identical for any thread count or batch.
fastmath stays off for the same reason. Works unchanged under NUMBA_DISABLE_JIT=1 (prange is range).

Time structure, per control period Ts (4 kHz), at t_k:
  1. the controller samples i_d, i_q (in its own frame) and W, and computes the frame speed omega_s used
     now and the voltage u_k, applied during the *next* period (one-sample computation delay);
  2. the plant (plant.py) is integrated over [t_k, t_k+1] with `substeps` RK4 steps, the voltage computed
     one period earlier and omega_s held; load and Coulomb friction are sampled at t_k and held over the
     period as well (their smoothed sign, a sqrt + division, would otherwise sit on every RK4 step's
     dependency chain; the speed moves < 0.5 mechanical rad/s in one period);
  3. every `per_log` periods one row of the output is written (average or sample, see simulate.py).

Parameter vectors (built by simulate.py; the index constants are the contract):
    plant (n, N_PLANT): per experiment, the motor that is simulated (layout in plant.py).
    ctrl  (N_CTRL,):    controller constants, derived from the nominal motor the drive is tuned for.
"""

from __future__ import annotations

import math

import numba

from .plant import (
    P_BV,
    P_C2,
    P_C3,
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
    P_SAT,
    P_TC,
    mag_current,
    magnetic_energy,
    rk4_linear,
    rk4_sat,
    sat_currents,
)

# controller vector layout
(C_TS, C_SPEED_EVERY, C_KP_W, C_KI_W, C_ALPHA_W, C_KP_I, C_KI_I, C_PSI_REF, C_PSI_MIN, C_KFORCE,
 C_UMAX, C_IMAX, C_U_FW, C_FW_GAIN, C_W_BASE, C_LM, C_LR, C_A_FLUX, C_SIGLS, C_KT, C_INV_TAUR,
 C_LOAD_EPS, C_LOAD_CLIP, C_SUBSTEPS, C_PER_LOG, C_LOG_AVG, C_ID_NEG, C_SLIP_MAX) = range(28)
N_CTRL = 28

# channel columns of the output (motorsweep.signals.CHANNELS order)
U_D, U_Q, I_D, I_Q, OMEGA_R, OMEGA_S, TORQUE, SPEED_REF, LOAD_REF = range(9)
N_CH = 9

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
def simulate_one(plant, ctrl, ts_k, vs_k, tl_k, vl_k, out, diag, with_diag):
    """One experiment: fill `out` (n_log, N_CH) float32 and, if with_diag, `diag` (N_DIAG,) float64."""
    # --- plant constants (the simulated motor) ---
    rs = plant[P_RS]
    rr = plant[P_RR]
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
    # --- controller constants (the nominal motor the drive is tuned for) ---
    ts = ctrl[C_TS]
    speed_every = int(ctrl[C_SPEED_EVERY])
    kp_w = ctrl[C_KP_W]
    ki_w_ts = ctrl[C_KI_W] * ts * speed_every
    alpha_w = ctrl[C_ALPHA_W]
    kp_i = ctrl[C_KP_I]
    ki_i_ts = ctrl[C_KI_I] * ts
    psi_ref = ctrl[C_PSI_REF]
    psi_min = ctrl[C_PSI_MIN]
    kforce = ctrl[C_KFORCE]
    id_neg_max = ctrl[C_ID_NEG]
    slip_max = ctrl[C_SLIP_MAX]
    umax = ctrl[C_UMAX]
    imax = ctrl[C_IMAX]
    u_fw = ctrl[C_U_FW]
    fw_gain_ts = ctrl[C_FW_GAIN] * ts
    w_base = ctrl[C_W_BASE]
    lm_c = ctrl[C_LM]
    kr_c = lm_c / ctrl[C_LR]
    a_flux = ctrl[C_A_FLUX]
    sls_c = ctrl[C_SIGLS]
    kt_c = ctrl[C_KT]
    inv_taur_c = ctrl[C_INV_TAUR]
    eps = ctrl[C_LOAD_EPS]
    eps2 = eps * eps
    load_clip = ctrl[C_LOAD_CLIP]  # fraction of the drive's torque limit; 0: no clipping
    n_sub = int(ctrl[C_SUBSTEPS])
    per_log = int(ctrl[C_PER_LOG])
    log_avg = ctrl[C_LOG_AVG] > 0.5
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
    w_f = 0.0
    psi_est = psi_ref
    integ_w = 0.0
    t_ref = 0.0
    # the d integrator holds the standstill voltage Rs i_d beyond the decoupling feed-forward
    integ_d = rs * i_d + kr_c * inv_taur_c * psi_ref
    integ_q = 0.0
    dpsi = 0.0
    u_mag = 0.0
    u_d_app = rs * i_d  # voltage applied during the present period (computed one period earlier)
    u_q_app = 0.0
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
            # ===== controller at t_k: sample, compute frame speed now and voltage for the next period =====
            w_m = w_e  # measured electrical speed (ideal encoder)
            w_f += alpha_w * (w_m - w_f)
            psi_est += a_flux * (lm_c * i_d - psi_est)  # rotor-flux model (nominal tau_r)
            psi_e = psi_est if psi_est > 0.05 else 0.05
            speed_ref, ps = _knot_value(ts_k, vs_k, ps, t)
            load_ref, pl = _knot_value(tl_k, vl_k, pl, t)

            # field weakening: 1/omega feed-forward plus an integral loop on the commanded |u|
            aw = abs(w_f)
            psi_ff = psi_ref if aw <= w_base else psi_ref * w_base / aw
            dpsi += fw_gain_ts * (u_fw - u_mag) / (kr_c * (aw if aw > w_base else w_base))
            psi_star = psi_ff + dpsi
            if psi_star > psi_ref:
                dpsi = psi_ref - psi_ff
                psi_star = psi_ref
            elif psi_star < psi_min:
                dpsi = psi_min - psi_ff
                psi_star = psi_min
            # flux-forcing d current: the flux follows psi* with time constant tau_r / (1 + kforce)
            id_ref = (psi_star + kforce * (psi_star - psi_e)) / lm_c
            if id_ref < -id_neg_max:
                id_ref = -id_neg_max
            elif id_ref > 0.95 * imax:
                id_ref = 0.95 * imax
            iq_max = math.sqrt(imax * imax - id_ref * id_ref)
            t_lim = kt_c * psi_e * iq_max  # torque Imax allows at the present flux

            # speed PI (every speed_every periods), conditional integration as anti-windup
            if k % speed_every == 0:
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
            iq_ref = t_ref / (kt_c * psi_e)
            if iq_ref > iq_max:
                iq_ref = iq_max
            elif iq_ref < -iq_max:
                iq_ref = -iq_max
            # indirect FOC: frame = rotor + slip; the slip is bounded (below the breakdown slip) so that a
            # flux estimate that has collapsed in a transient cannot throw the frame away
            slip = lm_c * inv_taur_c * iq_ref / psi_e
            if slip > slip_max:
                slip = slip_max
            elif slip < -slip_max:
                slip = -slip_max
            w_s = w_m + slip

            # dq current PIs with decoupling feed-forward; vector limit; integrators frozen when limited
            e_d = id_ref - i_d
            e_q = iq_ref - i_q
            ff_d = -w_s * sls_c * i_q - kr_c * inv_taur_c * psi_e
            ff_q = w_s * sls_c * i_d + kr_c * w_m * psi_e
            n_id = integ_d + ki_i_ts * e_d
            n_iq = integ_q + ki_i_ts * e_q
            u_d_un = ff_d + kp_i * e_d + n_id
            u_q_un = ff_q + kp_i * e_q + n_iq
            u_mag = math.sqrt(u_d_un * u_d_un + u_q_un * u_q_un)
            if u_mag > umax:
                sc = umax / u_mag
                u_d_next = u_d_un * sc
                u_q_next = u_q_un * sc
            else:
                u_d_next = u_d_un
                u_q_next = u_q_un
                integ_d = n_id
                integ_q = n_iq

            t_clip = load_clip * t_lim if load_clip > 0.0 else 1e300

            # ===== plant over [t_k, t_k+1]: RK4 with the held voltage u_app and frame speed w_s =====
            if with_diag:
                # u and the load change at t_k: the trapezoid's left end uses this period's values
                p_in_prev = 1.5 * (u_d_app * i_d + u_q_app * i_q)
                u_abs = math.sqrt(u_d_app * u_d_app + u_q_app * u_q_app)
                if u_abs > diag[D_UPEAK]:
                    diag[D_UPEAK] = u_abs
            ud_s = u_d_app * inv_sls
            uq_s = u_q_app * inv_sls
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
                        x_d, x_q, p_d, p_q, w_e, h, u_d_app, u_q_app, w_s, tl_e, rs, rr, inv_lss, inv_lsr,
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
                    p_in = 1.5 * (u_d_app * i_d + u_q_app * i_q)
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
            a_ud += u_d_app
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
        i_d0 = i_d
        i_q0 = i_q
        w0 = w_e
        tq0 = torque

    if with_diag:
        diag[D_WMAG1] = magnetic_energy(
            i_d, i_q, ir_d, ir_q, psi_m, lm, lss, lsr, sat, lu_inv, k1, k2, c2, c3)
        diag[D_K1] = 0.5 * plant[P_J] * (w_e * inv_np) ** 2


@numba.njit(cache=True, parallel=True)
def simulate_batch(plant, ctrl, ts_k, vs_k, tl_k, vl_k, out, diag, with_diag):
    """All experiments of a chunk, in parallel.

    plant (n, N_PLANT) f64; ctrl (N_CTRL,) f64; ts_k/vs_k and tl_k/vl_k (n, K) f64 speed and load knots
    (time s, value rad/s or N*m); out (n, n_log, N_CH) f32, filled; diag (n, N_DIAG) f64, filled if
    with_diag.
    """
    for e in numba.prange(out.shape[0]):
        simulate_one(plant[e], ctrl, ts_k[e], vs_k[e], tl_k[e], vl_k[e], out[e], diag[e], with_diag)
