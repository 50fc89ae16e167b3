"""The numba kernel: plant (RK4) + indirect rotor-flux-oriented controller + load + logger.

Everything per experiment is scalar float64 locals; nothing is allocated inside the time loop. One call
runs a batch of experiments in parallel (`prange`); each experiment is independent and its arithmetic
does not depend on the thread that runs it, so results are bit-identical for any thread count. fastmath
stays off for the same reason. Works unchanged under NUMBA_DISABLE_JIT=1 (then prange is range).

Plant (SPEC section 2), in the frame rotating at omega_s (the controller's frame), state
x = (i_d, i_q, psi_d, psi_q, W) with W the mechanical speed, rad/s:
    dpsi/dt      = -psi/tau_r + (Lm/tau_r) i - j (omega_s - np W) psi
    sigma Ls di/dt = u - Rs i - j omega_s sigma Ls i - (Lm/Lr)(dpsi/dt + j omega_s psi)
    T            = 1.5 np (Lm/Lr)(psi_d i_q - psi_q i_d)
    J dW/dt      = T - T_load - T_friction
Voltage u and frame speed omega_s are held over each control period (RK4 substeps inside it). The
load torque (and Coulomb friction) is sampled at the start of each RK4 step and held over that step;
viscous friction and everything electrical are evaluated at every RK4 stage.

Parameter vectors (built by simulate.py; the index constants below are the contract):
    plant (n, N_PLANT): per experiment, the motor that is simulated.
    ctrl  (N_CTRL,):    controller constants, derived from the nominal motor the drive is tuned for.
"""

from __future__ import annotations

import math

import numba
import numpy as np

# plant vector layout
P_RS, P_RR, P_LM, P_LSS, P_LSR, P_NP, P_J, P_BV, P_TC = range(9)
N_PLANT = 9

# controller vector layout
(C_TS, C_SPEED_EVERY, C_KP_W, C_KI_W, C_ALPHA_W, C_KP_I, C_KI_I, C_PSI_REF, C_PSI_MIN, C_KFORCE,
 C_UMAX, C_IMAX, C_U_FW, C_FW_GAIN, C_W_BASE, C_LM, C_LR, C_A_FLUX, C_SIGLS, C_KT, C_INV_TAUR,
 C_LOAD_EPS, C_LOAD_CLIP, C_SUBSTEPS, C_PER_LOG, C_LOG_AVG, C_ID_NEG) = range(27)
N_CTRL = 27

# channel columns of the output (motorsweep.signals.CHANNELS order)
U_D, U_Q, I_D, I_Q, OMEGA_R, OMEGA_S, TORQUE, SPEED_REF, LOAD_REF = range(9)
N_CH = 9

# energy diagnostics (J), per experiment: input, copper loss, electromagnetic-to-mechanical,
# magnetic energy at start and end, load + friction work, kinetic energy at start and end.
# Also the largest |i| (A) over all RK4 steps and the largest applied |u| (V), at full rate.
D_EIN, D_ECU, D_EMECH, D_WMAG0, D_WMAG1, D_ELOAD, D_K0, D_K1, D_IPEAK, D_UPEAK = range(10)
N_DIAG = 10


@numba.njit(cache=True, inline="always")
def _deriv(i_d, i_q, p_d, p_q, w, ud_s, uq_s, w_s, t_held, g, hr, mr, a_r, b_r, kt, npp, inv_j, bv):
    """Time derivatives of the plant state and the electromagnetic torque (N*m).

    The current equations are the plant's with dpsi/dt substituted (same model, fewer operations):
        di_d/dt = u_d/sLs - g i_d + w_s i_q + hr psi_d + mr w_e psi_q
        di_q/dt = u_q/sLs - g i_q - w_s i_d + hr psi_q - mr w_e psi_d
    with g = (Rs + (Lm/Lr) Lm/tau_r)/sLs, hr = (Lm/Lr)/(tau_r sLs), mr = (Lm/Lr)/sLs, w_e = np W;
    ud_s, uq_s are u/sLs; t_held is the load + Coulomb-friction torque held over the RK4 step, N*m.
    """
    w_e = npp * w
    w_sl = w_s - w_e  # slip pulsation, rad/s
    dp_d = -a_r * p_d + b_r * i_d + w_sl * p_q
    dp_q = -a_r * p_q + b_r * i_q - w_sl * p_d
    mw = mr * w_e
    di_d = ud_s - g * i_d + w_s * i_q + hr * p_d + mw * p_q
    di_q = uq_s - g * i_q - w_s * i_d + hr * p_q - mw * p_d
    torque = kt * (p_d * i_q - p_q * i_d)
    dw = inv_j * (torque - t_held - bv * w)
    return di_d, di_q, dp_d, dp_q, dw, torque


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
def _magnetic_energy(i_d, i_q, p_d, p_q, lm, lss, lsr):
    """Energy stored in the windings' fields, J (1.5 x the dq-frame value, amplitude-invariant frame)."""
    lr = lm + lsr
    ir_d = (p_d - lm * i_d) / lr
    ir_q = (p_q - lm * i_q) / lr
    im_d = i_d + ir_d
    im_q = i_q + ir_q
    return 0.75 * (lss * (i_d * i_d + i_q * i_q) + lsr * (ir_d * ir_d + ir_q * ir_q)
                   + lm * (im_d * im_d + im_q * im_q))


@numba.njit(cache=True)
def simulate_one(plant, ctrl, ts_k, vs_k, tl_k, vl_k, out, diag, with_diag):
    """One experiment: fill `out` (n_log, N_CH) float32 and, if with_diag, `diag` (N_DIAG,) float64."""
    # --- plant constants (the simulated motor) ---
    rs = plant[P_RS]
    rr = plant[P_RR]
    lm = plant[P_LM]
    ls = lm + plant[P_LSS]
    lr = lm + plant[P_LSR]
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
    load_clip = ctrl[C_LOAD_CLIP] > 0.5
    n_sub = int(ctrl[C_SUBSTEPS])
    per_log = int(ctrl[C_PER_LOG])
    log_avg = ctrl[C_LOG_AVG] > 0.5
    h = ts / n_sub
    n_log = out.shape[0]

    # --- initial state: magnetised at rated flux, at rest, no load ---
    i_d = psi_ref / lm
    i_q = 0.0
    p_d = psi_ref
    p_q = 0.0
    w = 0.0
    w_f = 0.0
    psi_est = psi_ref
    integ_w = 0.0
    t_ref = 0.0
    integ_d = rs * i_d  # the d voltage that holds the initial current at standstill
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
        diag[D_WMAG0] = _magnetic_energy(i_d, i_q, p_d, p_q, lm, plant[P_LSS], plant[P_LSR])
        diag[D_K0] = 0.5 * plant[P_J] * w * w
    p_in_prev = 0.0
    p_l_prev = 0.0
    p_m_prev = torque * w
    p_cu_prev = 1.5 * (rs * (i_d * i_d + i_q * i_q)
                       + rr * ((p_d - lm * i_d) ** 2 + (p_q - lm * i_q) ** 2) / (lr * lr))

    # trapezoid accumulators of one log interval; *_0 = value at the interval's start
    i_d0 = i_d
    i_q0 = i_q
    w0 = w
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
            w_m = npp * w  # measured electrical speed (ideal encoder)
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
            w_s = w_m + lm_c * inv_taur_c * iq_ref / psi_e  # indirect FOC: frame = rotor + slip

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

            t_clip = t_lim if load_clip else 1e300

            # ===== plant over [t_k, t_k+1]: RK4 with the held voltage u_app and frame speed w_s =====
            if with_diag:
                # u and the load change at t_k: the trapezoid's left end uses this period's values
                p_in_prev = 1.5 * (u_d_app * i_d + u_q_app * i_q)
                u_abs = math.sqrt(u_d_app * u_d_app + u_q_app * u_q_app)
                if u_abs > diag[D_UPEAK]:
                    diag[D_UPEAK] = u_abs
            ud_s = u_d_app * inv_sls
            uq_s = u_q_app * inv_sls
            for _s in range(n_sub):
                # Load and Coulomb friction are sampled at the step's start and held over it (12 kHz):
                # their smoothed sign costs a sqrt and a division, kept off the RK4 stages' critical path.
                sgn = w / math.sqrt(w * w + eps2)
                t_l = load_ref * sgn
                t_l = min(max(t_l, -t_clip), t_clip) + tc * sgn
                if with_diag:
                    p_l_prev = (t_l + bv * w) * w
                k1d, k1q, k1pd, k1pq, k1w, _t1 = _deriv(
                    i_d, i_q, p_d, p_q, w, ud_s, uq_s, w_s, t_l, g, hr, mr, a_r, b_r, kt, npp, inv_j, bv)
                hh = 0.5 * h
                k2d, k2q, k2pd, k2pq, k2w, _t2 = _deriv(
                    i_d + hh * k1d, i_q + hh * k1q, p_d + hh * k1pd, p_q + hh * k1pq, w + hh * k1w,
                    ud_s, uq_s, w_s, t_l, g, hr, mr, a_r, b_r, kt, npp, inv_j, bv)
                k3d, k3q, k3pd, k3pq, k3w, _t3 = _deriv(
                    i_d + hh * k2d, i_q + hh * k2q, p_d + hh * k2pd, p_q + hh * k2pq, w + hh * k2w,
                    ud_s, uq_s, w_s, t_l, g, hr, mr, a_r, b_r, kt, npp, inv_j, bv)
                k4d, k4q, k4pd, k4pq, k4w, _t4 = _deriv(
                    i_d + h * k3d, i_q + h * k3q, p_d + h * k3pd, p_q + h * k3pq, w + h * k3w,
                    ud_s, uq_s, w_s, t_l, g, hr, mr, a_r, b_r, kt, npp, inv_j, bv)
                h6 = h / 6.0
                i_d += h6 * (k1d + 2.0 * (k2d + k3d) + k4d)
                i_q += h6 * (k1q + 2.0 * (k2q + k3q) + k4q)
                p_d += h6 * (k1pd + 2.0 * (k2pd + k3pd) + k4pd)
                p_q += h6 * (k1pq + 2.0 * (k2pq + k3pq) + k4pq)
                w += h6 * (k1w + 2.0 * (k2w + k3w) + k4w)
                torque = kt * (p_d * i_q - p_q * i_d)
                a_id += i_d
                a_iq += i_q
                a_w += w
                a_tq += torque
                if with_diag:
                    # power terms at the step's end; trapezoid with the previous end (error O(h^2))
                    ir_d = (p_d - lm * i_d) / lr
                    ir_q = (p_q - lm * i_q) / lr
                    p_in = 1.5 * (u_d_app * i_d + u_q_app * i_q)
                    p_cu = 1.5 * (rs * (i_d * i_d + i_q * i_q) + rr * (ir_d * ir_d + ir_q * ir_q))
                    p_m = torque * w
                    p_l = (t_l + bv * w) * w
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
            row[OMEGA_R] = npp * (a_w + 0.5 * (w0 - w)) * inv_n_avg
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
            row[OMEGA_R] = npp * w
            row[OMEGA_S] = w_s
            row[TORQUE] = torque
            row[SPEED_REF] = speed_ref
            row[LOAD_REF] = load_ref
        i_d0 = i_d
        i_q0 = i_q
        w0 = w
        tq0 = torque

    if with_diag:
        diag[D_WMAG1] = _magnetic_energy(i_d, i_q, p_d, p_q, lm, plant[P_LSS], plant[P_LSR])
        diag[D_K1] = 0.5 * plant[P_J] * w * w


@numba.njit(cache=True, parallel=True)
def simulate_batch(plant, ctrl, ts_k, vs_k, tl_k, vl_k, out, diag, with_diag):
    """All experiments of a chunk, in parallel.

    plant (n, N_PLANT) f64; ctrl (N_CTRL,) f64; ts_k/vs_k and tl_k/vl_k (n, K) f64 speed and load knots
    (time s, value rad/s or N*m); out (n, n_log, N_CH) f32, filled; diag (n, N_DIAG) f64, filled if
    with_diag.
    """
    for e in numba.prange(out.shape[0]):
        simulate_one(plant[e], ctrl, ts_k[e], vs_k[e], tl_k[e], vl_k[e], out[e], diag[e], with_diag)
