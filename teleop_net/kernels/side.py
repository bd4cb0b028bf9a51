"""One control tick of one side (master or slave): the kernel both runtimes call.

``side_tick`` takes the packets that arrived since the last tick, runs the side's
controller (one of the ``CTRL_*`` of :mod:`layout`), applies the torque to the plant for
one period (zero-order hold), updates the force observer, and fills the packet to send and
one recording row. The lockstep simulator calls it for both sides inside one jitted loop;
the real-time node calls it once per 1 kHz tick. Nothing here knows which runtime it is in.

Laws (docs/model.md of the project, sections 4-10):

* master (59): tau_m = beta (r_s(t-T2) - r_m) - beta G_cm r_m + d dR R - beta G_m r_m - f^_m
* slave (60):  tau_s = beta (r_m(t-T1) - r_s) + beta G_cs r_s + d dR R + beta G_s r_s - f^_s

(the printed Gamma_m, Gamma_s are beta G_m, beta G_s here). Controller outputs are in
controller units; ``CP_TORQUE_UNIT`` (1e-3: mN m) turns them into N m.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from ..jit import model_helper, model_kernel
from .fuzzy import fuzzy_output_and_update
from .layout import (
    CP_A0, CP_AINF, CP_B_IMP, CP_B_WAVE, CP_BETA, CP_CHAN_PC_ON, CP_CONTROLLER, CP_D_PPC,
    CP_DAMP, CP_DELTA, CP_DT, CP_EPS, CP_EXT_KIND, CP_FO_GAIN, CP_FUZZY_ON, CP_GAIN_CAP,
    CP_GRAV_COMP, CP_H_PPC, CP_IDEAL_SENSOR, CP_K_SELF, CP_KD, CP_KP, CP_L_PPC, CP_LAMBDA,
    CP_LEAK, CP_M_IMP, CP_MU, CP_N_SUB, CP_NORM_FLOOR, CP_OBSERVER, CP_PPC_GMAX, CP_PPC_ON, CP_Q_RANGE,
    CP_QD_RANGE, CP_ROLE, CP_SAFE_DAMP, CP_SIDE_PC_ON, CP_THETA_MAX, CP_TORQUE_UNIT,
    CP_WAVE_RATE_GAIN, CP_X_CLIP, CS_E_CHAN, CS_E_SIDE, CS_HAVE_RX, CS_N_CAP, CS_N_CHAN_ACT,
    CS_N_REJECT, CS_N_SAT, CS_N_SIDE_ACT, CS_N_VIOL, CS_PPC_HIST, CS_PPC_SIGN,
    CS_PPC_YHI, CS_PPC_YLO, CS_RATE_EST, CS_RX_Q,
    CS_RX_QD, CS_RX_SEQ, CS_RX_TAU, CS_RX_TSEND, CS_RX_WAVE, CS_SAFE, CS_SEQ_TX,
    CS_TAU_EXT, CS_TAU_PREV, CS_TICK, CTRL_PD_D, CTRL_WAVE, N_CS, PPC_OFF, PPC_SAMPLED, N_RULES, OBS_EXACT,
    PK_Q, PK_QD, PK_SEQ, PK_TAU, PK_TSEND, PK_WAVE, PK_WIDTH, R_A, R_COUT, R_CIN, R_E,
    R_E_CHAN, R_E_SIDE, R_F, R_G_CHAN, R_G_SIDE, R_NRX, R_NSAT, R_NVIOL, R_P_CHAN, R_P_CHAN_PAPER, R_P_CHAN_STAR, R_P_CHAN_EXACT, R_PPC,
    R_P_SIDE, R_P_SIDE_STAR, R_Q, R_QD, R_QR, R_R, R_RR, R_RXAGE, R_RXSEQ, R_SAFE, R_T, R_TAU, R_TEST,
    R_TEXT, R_TR, R_VI, ROLE_MASTER,
)
from .observers import (
    passivity_gain_channel_master, passivity_gain_channel_slave, passivity_gain_master,
    passivity_gain_slave, power_observer_channel_master0, power_observer_channel_slave0,
)
from .force_observer import force_observer_step_sc
from .plant import (
    PLANT_WORK_SIZE, PS_END_TRIG, PS_FRIC, PS_FRIC_GIVEN, PS_FRIC_V, gravity, plant_step,
    same_friction, saturate_torque,
)
from .ppc import (
    performance_bound, ppc_output, ppc_sampled_applied, ppc_sampled_tick, ppc_slope_limit,
)
from .wave import decode_master, decode_slave, wave_backward, wave_forward

SideState = namedtuple("SideState", "x fo fo_est cs theta work vec")
"""Mutable state of one side: plant x=[q, qd] (6), force observer, controller state
(``CS_*``), fuzzy weights (3, N_RULES), scratch arrays."""

SideParams = namedtuple("SideParams", "cp pp pp_nominal ext_p")
"""Parameters of one side: controller (``CP_*``), plant (true), plant as the controller
and force observer know it (nominal), external model (human or wall)."""

# rows of the (N_VEC, 3) scratch array ``vec``
V_R, V_RR, V_E, V_TAU, V_TAU_NM, V_TEXT, V_TEST, V_F, V_PPC, V_SEND, V_ACC2, V_G, V_TMP = range(13)
N_VEC = 13
RATE_EST_TAU = 0.05  # s, smoothing of the received stream's (1 - T') estimate


def make_side_state(x0, fo0, n_work: int = 0) -> SideState:
    """Allocate a side's state (once, before any loop)."""
    cs = np.zeros(N_CS)
    cs[CS_RATE_EST] = 1.0
    cs[CS_RX_SEQ] = -1.0
    return SideState(
        x=np.array(x0, dtype=np.float64),
        fo=np.array(fo0, dtype=np.float64),
        fo_est=np.zeros(3),
        cs=cs,
        theta=np.zeros((3, N_RULES)),
        work=np.zeros(max(PLANT_WORK_SIZE, n_work) + 64),
        vec=np.zeros((N_VEC, 3)),
    )


@model_helper
def _accept_packets(cs, rx, n_rx, acc2, dt):
    """Keep the newest sample by sequence number; sum the squared waves of the accepted
    samples (the discrete (1 - T') w(t-T)^2 of the exact observers). Returns n accepted."""
    for j in range(3):
        acc2[j] = 0.0
    n_acc = 0
    t_prev = cs[CS_RX_TSEND]
    for i in range(n_rx):
        ok = True
        for k in range(PK_WIDTH):
            if not math.isfinite(rx[i, k]):
                ok = False
        seq = rx[i, PK_SEQ]
        if not ok or (cs[CS_HAVE_RX] > 0.0 and seq <= cs[CS_RX_SEQ]):
            cs[CS_N_REJECT] += 1.0
            continue
        cs[CS_HAVE_RX] = 1.0
        cs[CS_RX_SEQ] = seq
        cs[CS_RX_TSEND] = rx[i, PK_TSEND]
        for j in range(3):
            w = rx[i, PK_WAVE + j]
            acc2[j] += w * w
            cs[CS_RX_WAVE + j] = w
            cs[CS_RX_Q + j] = rx[i, PK_Q + j]
            cs[CS_RX_QD + j] = rx[i, PK_QD + j]
            cs[CS_RX_TAU + j] = rx[i, PK_TAU + j]
        n_acc += 1
    # (1 - T') of the received stream: advance of the held send time per tick, smoothed
    adv = (cs[CS_RX_TSEND] - t_prev) / dt if n_acc > 0 and t_prev != 0.0 else (
        float(n_acc) if n_acc > 0 else 0.0)
    a = dt / RATE_EST_TAU
    cs[CS_RATE_EST] += a * (adv - cs[CS_RATE_EST])
    return n_acc


@model_kernel
def side_tick(t, st, prm, rx, n_rx, tx, rec):
    """Run one control period of one side.

    Parameters
    ----------
    t : float
        Time of this tick [s] (the side's own clock).
    st : SideState
        Mutated in place.
    prm : SideParams
        Read only.
    rx : ndarray (n, PK_WIDTH)
        Packets arrived since the last tick, in arrival order; rows ``0..n_rx-1`` used.
    n_rx : int
    tx : ndarray (PK_WIDTH,)
        Filled with the packet to send this tick.
    rec : ndarray (REC_WIDTH,)
        Filled with this tick's recording row (:data:`layout.REC_COLUMNS`).

    Returns
    -------
    int
        Number of packets accepted this tick.
    """
    cp = prm.cp
    cs = st.cs
    x = st.x
    vec = st.vec
    dt = cp[CP_DT]
    master = cp[CP_ROLE] == ROLE_MASTER
    ctrl = int(cp[CP_CONTROLLER])
    unit = cp[CP_TORQUE_UNIT]
    b = cp[CP_B_WAVE]
    Bi = cp[CP_B_IMP]
    Mi = cp[CP_M_IMP]
    beta = cp[CP_BETA]
    floor = cp[CP_NORM_FLOOR]
    cap = cp[CP_GAIN_CAP]
    delta = cp[CP_DELTA]
    ksel = cp[CP_K_SELF]

    r = vec[V_R]
    rr = vec[V_RR]
    e = vec[V_E]
    tau = vec[V_TAU]
    tau_nm = vec[V_TAU_NM]
    text = vec[V_TEXT]
    test = vec[V_TEST]
    fz = vec[V_F]
    ppc = vec[V_PPC]
    send = vec[V_SEND]
    acc2 = vec[V_ACC2]
    grav = vec[V_G]

    n_acc = _accept_packets(cs, rx, n_rx, acc2, dt)

    # measured external torque: tau_h* (master) / tau_e* (slave), as the force observer
    # (or an ideal sensor) gives it; the observer estimates the torque entering the right
    # side of (1)-(2): +tau_h on the master, -tau_e on the slave.
    sgn_ext = 1.0 if master else -1.0
    for j in range(3):
        if cp[CP_IDEAL_SENSOR] > 0.0:
            test[j] = cs[CS_TAU_EXT + j]
        else:
            test[j] = sgn_ext * st.fo_est[j]
    # synchronisation variable (6)-(7): r = qd + delta q - k tau* (sign convention: a held
    # contact, tau_h = tau_e, gives zero torque error; docs/model.md section 3)
    for j in range(3):
        r[j] = x[3 + j] + delta * x[j] - ksel * test[j]

    A = performance_bound(t, cp[CP_A0], cp[CP_AINF], cp[CP_L_PPC])
    P_chan = 0.0
    P_chan_star = 0.0
    P_chan_exact = 0.0
    P_chan_paper = 0.0
    G_chan = 0.0
    P_side = math.nan       # no side observer (pd-d, wave): undefined
    P_side_star = math.nan  # no side passivity controller: undefined (docs/metrics.md)
    G_side = 0.0
    VI = 0.0
    ch_in = 0.0
    ch_out = 0.0
    n_viol = 0
    for j in range(3):
        fz[j] = 0.0
        ppc[j] = 0.0

    if cs[CS_SAFE] > 0.0:
        # safe state: no coupling torque, damping only; nothing sent into the channel
        for j in range(3):
            tau[j] = -cp[CP_SAFE_DAMP] * x[3 + j]
            send[j] = 0.0
            rr[j] = r[j]
            e[j] = 0.0
        cs[CS_PPC_HIST] = 0.0   # the sampled PPC restarts its prediction afterwards
    elif ctrl == CTRL_PD_D:
        # PD+d (ref [17]): tau = -K (q - q_r(t-T)) - K_d (qd - s qd_r(t-T)) - B qd,
        # s = sqrt(1 - mu) (0 when mu >= 1); remote values held as received
        mu = cp[CP_MU]
        s = math.sqrt(1.0 - mu) if mu < 1.0 else 0.0
        for j in range(3):
            qr = cs[CS_RX_Q + j] if cs[CS_HAVE_RX] > 0.0 else x[j]
            qdr = cs[CS_RX_QD + j] if cs[CS_HAVE_RX] > 0.0 else 0.0
            tau[j] = (-cp[CP_KP] * (x[j] - qr) - cp[CP_KD] * (x[3 + j] - s * qdr)
                      - cp[CP_DAMP] * x[3 + j])
            send[j] = 0.0
            rr[j] = qdr + delta * qr
            e[j] = rr[j] - (x[3 + j] + delta * x[j])
    elif ctrl == CTRL_WAVE:
        # Niemeyer-Slotine waves on the flow xdot = qd + delta q: master sends
        # u_m = v_m + sqrt(2b) xdot_m and feels F_m = b xdot_m + sqrt(2b) v_m; the slave
        # gets F_s = sqrt(2b) u_s - b xdot_s and returns v_s = u_s - sqrt(2b) xdot_s.
        gain = 1.0
        if cp[CP_WAVE_RATE_GAIN] > 0.0:
            gain = math.sqrt(min(max(cs[CS_RATE_EST], 0.0), 1.0))
        c = math.sqrt(2.0 * b)
        for j in range(3):
            xd = x[3 + j] + delta * x[j]
            w_in = gain * cs[CS_RX_WAVE + j]
            if master:
                send[j] = w_in + c * xd
                tau[j] = -(b * xd + c * w_in)
                ch_in += 0.5 * send[j] * send[j]
                ch_out += 0.5 * acc2[j] * gain * gain
                VI += -tau[j] * xd
            else:
                send[j] = w_in - c * xd
                tau[j] = c * w_in - b * xd
                ch_in += 0.5 * send[j] * send[j]
                ch_out += 0.5 * acc2[j] * gain * gain
                VI += tau[j] * xd
            # for the metrics only: the remote flow as carried in the packet
            if cs[CS_HAVE_RX] > 0.0:
                rr[j] = cs[CS_RX_QD + j] + delta * cs[CS_RX_Q + j]
            else:
                rr[j] = xd
            e[j] = rr[j] - xd
    else:
        # ---- wave-based TDPA (proposed / wave-tdpa): wave channel (33)-(36) ----------------
        exact = cp[CP_OBSERVER] == OBS_EXACT
        eps = cp[CP_EPS]
        if eps < 0.0:  # ref [20]: eps = estimated T' if <= 1 else 1
            eps = min(1.0 - cs[CS_RATE_EST], 1.0)
        kB = 1.0 + Bi
        VV = 0.0  # V_m^T V_m (master) / I_s^T I_s (slave)
        P0 = 0.0
        sq = 0.0  # v_m^T v_m (master) / u_s^T u_s (slave)
        acc = 0.0
        for j in range(3):
            wr = cs[CS_RX_WAVE + j]
            if master:
                V_m = r[j]
                u_m = wave_forward(V_m, b)
                v_m, I_m = decode_master(u_m, wr, b, Bi)
                send[j] = u_m
                rr[j] = -I_m                      # I_m = I_s(t-T2) = -r_s(t-T2)
                P0 += power_observer_channel_master0(u_m, v_m, Bi, Mi)
                sq += v_m * v_m
                VV += V_m * V_m
                VI += V_m * I_m
                ch_in += Mi / kB * u_m * u_m
                ch_out += acc2[j] / (Mi * kB)
            else:
                I_s = -r[j]
                v_s = wave_backward(I_s, b, Bi)
                u_s, V_s = decode_slave(wr, v_s, b, Bi)
                send[j] = v_s
                rr[j] = V_s                       # V_s = V_m(t-T1) = r_m(t-T1)
                P0 += power_observer_channel_slave0(u_s, v_s, Bi, Mi)
                sq += u_s * u_s
                VV += I_s * I_s
                VI += V_s * I_s
                ch_in += v_s * v_s / (Mi * kB)
                ch_out += Mi / kB * acc2[j]
            acc += acc2[j]
            e[j] = rr[j] - r[j]
        if master:
            P_chan_exact = P0 - (sq - acc) / (Mi * kB)          # exact, docs/model.md section 5
            P_chan_paper = P0 - eps * sq / (Mi * kB)            # (41)
        else:
            P_chan_exact = P0 - Mi * (sq - acc) / kB
            P_chan_paper = P0 - Mi * eps * sq / kB              # (42)
        P_chan = P_chan_exact if exact else P_chan_paper
        capped = False
        if cp[CP_CHAN_PC_ON] > 0.0:
            if master:
                G_chan, capped = passivity_gain_channel_master(P_chan, VV, floor, cap)   # (47)
                P_chan_star = P_chan + G_chan * VV
            else:
                G_chan, capped = passivity_gain_channel_slave(P_chan, VV, floor, cap)    # (48)
                P_chan_star = P_chan - G_chan * VV
        else:
            P_chan_star = P_chan
        if capped:
            cs[CS_N_CAP] += 1.0
        if G_chan != 0.0:
            cs[CS_N_CHAN_ACT] += 1.0

        # ---- PPC (55)-(56) and fuzzy (57), (61)-(62) ---------------------------------------
        # law: PPC_SAMPLED (default), PPC_SLOPE_LIMITED, PPC_PRINTED (the slope-limited
        # code with g_max = inf, set by controllers.resolve_plant_dependent) or PPC_OFF;
        # docs/model.md section 7
        law = int(cp[CP_PPC_ON])
        g_max = cp[CP_PPC_GMAX]        # inf for PPC_PRINTED (set at the edge)
        H = cp[CP_H_PPC]
        if law != PPC_OFF and law != PPC_SAMPLED and not math.isinf(g_max):
            c = g_max * A * A / cp[CP_D_PPC]
            if c <= (1.0 / H + 1.0) ** 2:      # even the slope at e = 0 is too steep
                cs[CS_PPC_YLO] = 0.0
                cs[CS_PPC_YHI] = 0.0
            else:
                xc = cp[CP_X_CLIP]
                y0 = cs[CS_PPC_YHI] if cs[CS_PPC_YHI] > 0.0 else 0.5
                cs[CS_PPC_YHI] = ppc_slope_limit(c, H, y0, -H + xc, 1.0 - xc)
                y0 = cs[CS_PPC_YLO] if cs[CS_PPC_YLO] < 0.0 else -0.5 * H
                cs[CS_PPC_YLO] = ppc_slope_limit(c, H, y0, -H + xc, 1.0 - xc)
        for j in range(3):
            if cs[CS_TICK] == 0.0:
                cs[CS_PPC_SIGN + j] = 1.0 if e[j] >= 0.0 else -1.0
            if law != PPC_OFF and law != PPC_SAMPLED:
                out, viol = ppc_output(e[j], A, H, cs[CS_PPC_SIGN + j], cp[CP_D_PPC],
                                       cp[CP_X_CLIP], g_max, cs[CS_PPC_YLO], cs[CS_PPC_YHI])
                ppc[j] = out
            if cp[CP_FUZZY_ON] > 0.0:
                fz[j] = fuzzy_output_and_update(
                    st.theta[j], x[3 + j], x[j], cp[CP_QD_RANGE], cp[CP_Q_RANGE], -e[j],
                    cp[CP_LAMBDA], cp[CP_LEAK], cp[CP_THETA_MAX], dt)
        if law == PPC_SAMPLED:
            gcb = -beta * G_chan if master else beta * G_chan
            # (its own count of e outside the envelope is not added: the exceedance
            # block below counts every controller once)
            ppc_sampled_tick(e, rr, r, fz, gcb, t + dt, A, cp, cs, ppc)

        # ---- control law before the side's own passivity controller -----------------------
        # master: tau_pre = beta(r_s(t-T2) - r_m) - beta G_cm r_m + ppc - f^   (59)
        # slave:  tau_pre = beta(r_m(t-T1) - r_s) + beta G_cs r_s + ppc - f^   (60)
        # side observers (49)-(50) with I_in = tau_pre/beta (master) and
        # V_in = tau_pre/beta - 2 V_s (slave): the bare beta-coupling is then passive on
        # both sides and P_side (the paper's P_m on the master, P_s on the slave) watches
        # what PPC + fuzzy inject (docs/model.md).
        RR = 0.0
        P_side_sum = 0.0
        for j in range(3):
            if master:
                tau[j] = beta * (rr[j] - r[j]) - beta * G_chan * r[j] + ppc[j] - fz[j]
                I_in = tau[j] / beta
                P_side_sum += (-r[j]) * I_in - r[j] * (-rr[j])      # V_ou I_in - V_m I_m
            else:
                tau[j] = beta * (rr[j] - r[j]) + beta * G_chan * r[j] + ppc[j] - fz[j]
                V_in = tau[j] / beta - 2.0 * rr[j]
                P_side_sum += rr[j] * (-r[j]) - V_in * r[j]         # V_s I_s - V_in I_ou
            RR += r[j] * r[j]
        P_side = P_side_sum
        if cp[CP_SIDE_PC_ON] > 0.0:
            if master:
                P_net = P_side - G_chan * VV
                G_side, capped = passivity_gain_master(P_net, RR, floor, cap)          # (53)
                P_side_star = P_net + G_side * RR
            else:
                P_net = P_side + G_chan * VV
                G_side, capped = passivity_gain_slave(P_net, RR, floor, cap)           # (54)
                P_side_star = P_net - G_side * RR
            if capped:
                cs[CS_N_CAP] += 1.0
            if G_side != 0.0:
                cs[CS_N_SIDE_ACT] += 1.0
            for j in range(3):
                if master:
                    tau[j] -= beta * G_side * r[j]
                else:
                    tau[j] += beta * G_side * r[j]

    # ---- envelope exceedance (26), every controller, against the same A(t) (27) ------------
    # whether or not a PPC term acts on e: the sign of e(0) picks the asymmetric side
    H = cp[CP_H_PPC]
    for j in range(3):
        if cs[CS_TICK] == 0.0:
            cs[CS_PPC_SIGN + j] = 1.0 if e[j] >= 0.0 else -1.0
        y = e[j] / A * cs[CS_PPC_SIGN + j]
        if not (-H < y < 1.0):
            n_viol += 1

    # ---- torque to the plant ---------------------------------------------------------------
    pp = prm.pp
    if cp[CP_GRAV_COMP] > 0.0:
        gravity(x[:3], prm.pp_nominal, grav)
    else:
        for j in range(3):
            grav[j] = 0.0
    for j in range(3):
        tau_nm[j] = unit * tau[j] + grav[j]
    n_sat = saturate_torque(tau_nm, pp, tau_nm)
    if cp[CP_PPC_ON] == PPC_SAMPLED:
        ppc_sampled_applied(cs, tau_nm, grav, unit)
    cs[CS_N_SAT] += n_sat
    cs[CS_N_VIOL] += n_viol
    cs[CS_E_CHAN] += P_chan_star * dt
    if P_side_star == P_side_star:  # a side passivity controller acted on the port this tick
        cs[CS_E_SIDE] += P_side_star * dt

    # recording row: the state at the start of the tick and what the controller did
    rec[R_T] = t
    for j in range(3):
        rec[R_Q + j] = x[j]
        rec[R_QD + j] = x[3 + j]
        rec[R_TAU + j] = tau_nm[j]
        rec[R_TEST + j] = test[j]
        rec[R_R + j] = r[j]
        rec[R_RR + j] = rr[j]
        rec[R_E + j] = e[j]
        rec[R_QR + j] = cs[CS_RX_Q + j] if cs[CS_HAVE_RX] > 0.0 else math.nan
        rec[R_TR + j] = cs[CS_RX_TAU + j] if cs[CS_HAVE_RX] > 0.0 else math.nan
        rec[R_F + j] = fz[j]
        rec[R_PPC + j] = ppc[j]
    rec[R_A] = A
    rec[R_P_CHAN] = P_chan
    rec[R_P_CHAN_STAR] = P_chan_star
    rec[R_G_CHAN] = G_chan
    rec[R_P_CHAN_EXACT] = P_chan_exact
    rec[R_P_CHAN_PAPER] = P_chan_paper
    rec[R_P_SIDE] = P_side
    rec[R_P_SIDE_STAR] = P_side_star
    rec[R_G_SIDE] = G_side
    rec[R_E_CHAN] = cs[CS_E_CHAN]
    rec[R_E_SIDE] = cs[CS_E_SIDE] if P_side_star == P_side_star else math.nan
    rec[R_VI] = VI
    rec[R_CIN] = ch_in
    rec[R_COUT] = ch_out
    rec[R_NRX] = n_acc
    rec[R_RXSEQ] = cs[CS_RX_SEQ]
    rec[R_RXAGE] = t - cs[CS_RX_TSEND] if cs[CS_HAVE_RX] > 0.0 else math.nan
    rec[R_NSAT] = n_sat
    rec[R_NVIOL] = n_viol
    rec[R_SAFE] = cs[CS_SAFE]

    # packet to send
    tx[PK_SEQ] = cs[CS_SEQ_TX]
    tx[PK_TSEND] = t
    for j in range(3):
        tx[PK_WAVE + j] = send[j]
        tx[PK_Q + j] = x[j]
        tx[PK_QD + j] = x[3 + j]
        tx[PK_TAU + j] = test[j]
    cs[CS_SEQ_TX] += 1.0

    # plant over [t, t + dt] with the torque held; true external torque as it enters (1)-(2).
    # The observer evaluated the friction at this state last tick; with the nominal friction
    # equal to the true one, the plant's first RK4 stage takes it instead of three tanh.
    w = st.work
    w[PS_FRIC_GIVEN] = 1.0 if (w[PS_FRIC_V] == x[3] and w[PS_FRIC_V + 1] == x[4]
                               and w[PS_FRIC_V + 2] == x[5]
                               and same_friction(pp, prm.pp_nominal)) else 0.0
    plant_step(t, x, tau_nm, pp, int(cp[CP_EXT_KIND]), prm.ext_p, dt, int(cp[CP_N_SUB]),
               st.work, text)
    for j in range(3):
        cs[CS_TAU_EXT + j] = sgn_ext * text[j]          # tau_h (master), tau_e (slave)
        rec[R_TEXT + j] = sgn_ext * text[j]
        cs[CS_TAU_PREV + j] = tau_nm[j]
    # the observer samples the end state, whose sin/cos the plant step left in its scratch
    fric = force_observer_step_sc(st.fo, x, w[PS_END_TRIG], w[PS_END_TRIG + 1],
                                  w[PS_END_TRIG + 2], w[PS_END_TRIG + 3], tau_nm,
                                  prm.pp_nominal, dt, cp[CP_FO_GAIN], st.fo_est)
    for j in range(3):
        w[PS_FRIC + j] = fric[j]
        w[PS_FRIC_V + j] = x[3 + j]
    cs[CS_TICK] += 1.0
    return n_acc
