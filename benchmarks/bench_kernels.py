"""Per-kernel breakdown of the lockstep tick (isolated jitted micro-loops, ns per call).

Run from the repo root::

    .venv/bin/python -m benchmarks.bench_kernels [--duration 20] [--repeats 7]

Every loop replays the inputs of a recorded closed-loop run (proposed scheme, slow_varying,
free, seed 0), so branches and magnitudes are those of the benchmark: the plant step is
re-run from each recorded state with the recorded torque, the observer along the recorded
states, the PPC slope limits along A(t). ``side_tick rest`` is by difference: the full
``_lockstep`` per tick minus the plant steps, observers and delay lines. Prints one JSON
line (``KERNELS_JSON {...}``); ``bench_sim`` runs it for the before/after table.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np


def _loops():
    from teleop_net.jit import njit
    from teleop_net.kernels import delayline as dlk
    from teleop_net.kernels.force_observer import force_observer_step
    from teleop_net.kernels.plant import plant_step
    from teleop_net.kernels.ppc import performance_bound, ppc_slope_limit

    @njit(_nrt=False)
    def plant_loop(rec, t_col, q_col, qd_col, tau_col, pp, kind, ep, dt, n_sub, x, tau, work, ext):
        s = 0.0
        for k in range(rec.shape[0]):
            for j in range(3):
                x[j] = rec[k, q_col + j]
                x[3 + j] = rec[k, qd_col + j]
                tau[j] = rec[k, tau_col + j]
            plant_step(rec[k, t_col], x, tau, pp, kind, ep, dt, n_sub, work, ext)
            s += x[0]
        return s

    @njit(_nrt=False)
    def observer_loop(rec, q_col, qd_col, tau_col, pp, dt, K_O, fo, x, tau, est, work):
        s = 0.0
        for k in range(1, rec.shape[0]):
            for j in range(3):
                x[j] = rec[k, q_col + j]
                x[3 + j] = rec[k, qd_col + j]
                tau[j] = rec[k - 1, tau_col + j]
            force_observer_step(fo, x, tau, pp, dt, K_O, est, work)
            s += est[0]
        return s

    @njit(_nrt=False)
    def ppc_loop(n, dt, A0, Ainf, L, g_max, d, H, xc, y):
        # as side_tick does it: no solve once even the slope at 0 exceeds the limit
        s = 0.0
        y[0] = 0.0
        y[1] = 0.0
        for k in range(n):
            A = performance_bound(k * dt, A0, Ainf, L)
            c = g_max * A * A / d
            if c <= (1.0 / H + 1.0) ** 2:
                y[0] = 0.0
                y[1] = 0.0
            else:
                y0 = y[0] if y[0] > 0.0 else 0.5
                y[0] = ppc_slope_limit(c, H, y0, -H + xc, 1.0 - xc)
                y0 = y[1] if y[1] < 0.0 else -0.5 * H
                y[1] = ppc_slope_limit(c, H, y0, -H + xc, 1.0 - xc)
            s += y[0]
        return s

    @njit(_nrt=False)
    def delay_loop(n, dt, fwd, bwd, nm, pt, pT1, pT2, rng_f, rng_b, plan_f, plan_b, size, tx,
                   seq_buf, rx, rel_buf, flag_buf):
        s = 0
        for k in range(n):
            t = k * dt
            s += dlk.delay_line_pop(bwd, t + 1e-9, seq_buf, rx, rel_buf, rx.shape[0], flag_buf)
            s += dlk.delay_line_pop(fwd, t + 1e-9, seq_buf, rx, rel_buf, rx.shape[0], flag_buf)
            T1 = dlk.base_delay_at(nm, pt, pT1, t)
            T2 = dlk.base_delay_at(nm, pt, pT2, t)
            tx[0] = k
            dlk.delay_line_push(fwd, t, k, tx, T1, size, nm, rng_f, plan_f)
            dlk.delay_line_push(bwd, t, k, tx, T2, size, nm, rng_b, plan_b)
        return s

    return plant_loop, observer_loop, ppc_loop, delay_loop


CLOCK = time.perf_counter


def _median_ns(fn, n_calls, repeats):
    fn()
    ts = []
    for _ in range(repeats):
        t0 = CLOCK()
        fn()
        ts.append(CLOCK() - t0)
    return statistics.median(ts) / n_calls * 1e9


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--controller", default="proposed")
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                    help="wall: perf_counter; cpu: thread_time (excludes time the core was taken)")
    args = ap.parse_args(argv)
    global CLOCK
    CLOCK = time.perf_counter if args.clock == "wall" else time.thread_time

    from teleop_net import sim
    from teleop_net.kernels import delayline as dlk
    from teleop_net.kernels.layout import (
        CP_A0, CP_AINF, CP_D_PPC, CP_EXT_KIND, CP_FO_GAIN, CP_H_PPC, CP_L_PPC, CP_N_SUB,
        CP_PPC_GMAX, CP_X_CLIP, PK_WIDTH, R_Q, R_QD, R_T, R_TAU,
    )
    from teleop_net.kernels.force_observer import make_force_observer_state
    from teleop_net.kernels.plant import make_plant_work
    from teleop_net.model.profiles import profile_arrays

    plant_loop, observer_loop, ppc_loop, delay_loop = _loops()
    exp = sim.make_experiment(args.controller, "slow_varying", "free", args.duration, 0)
    n = int(round(args.duration / sim.DT))
    inner = sim._lockstep
    timed = []

    def lockstep(*a):
        t0 = CLOCK()
        inner(*a)
        timed.append(CLOCK() - t0)

    sim._lockstep = lockstep
    try:
        sim.run_experiment(sim.make_experiment(args.controller, "slow_varying", "free", 0.01, 0))
        timed.clear()
        for _ in range(args.repeats):
            res = sim.run_experiment(exp)
    finally:
        sim._lockstep = inner
    out = {"lockstep_tick": statistics.median(timed) / n * 1e9}

    sides = sim.make_sides(exp)
    x = np.zeros(6)
    tau = np.zeros(3)
    ext = np.zeros(3)
    work = make_plant_work()
    est = np.zeros(3)
    fwork = np.zeros(64)
    for name, rec, sd in (("master", res.rec_m, sides[0]), ("slave", res.rec_s, sides[1])):
        cp, pp, ep = sd.params.cp, sd.params.pp, sd.params.ext_p
        kind = int(cp[CP_EXT_KIND])
        ns = int(cp[CP_N_SUB])
        out[f"plant_{name}"] = _median_ns(
            lambda: plant_loop(rec, R_T, R_Q, R_QD, R_TAU, pp, kind, ep, sim.DT, ns, x, tau, work, ext),
            n, args.repeats)
        x0 = np.concatenate([rec[0, R_Q:R_Q + 3], rec[0, R_QD:R_QD + 3]])
        fo = make_force_observer_state(x0, sd.params.pp_nominal)
        out[f"observer_{name}"] = _median_ns(
            lambda: observer_loop(rec, R_Q, R_QD, R_TAU, sd.params.pp_nominal, sim.DT,
                                  cp[CP_FO_GAIN], fo, x, tau, est, fwork), n - 1, args.repeats)
        y = np.array([0.5, -0.25])
        out[f"ppc_slope_limit_{name}"] = _median_ns(
            lambda: ppc_loop(n, sim.DT, cp[CP_A0], cp[CP_AINF], cp[CP_L_PPC], cp[CP_PPC_GMAX],
                             cp[CP_D_PPC], cp[CP_H_PPC], cp[CP_X_CLIP], y), n, args.repeats)

    pt, pT1, pT2 = profile_arrays(exp.profile)
    nm = dlk.make_netem_params()
    cap = dlk.queue_capacity(1000.0, float(max(pT1.max(), pT2.max())) + 0.1)
    rx = np.zeros((sim.MAX_RX_PER_TICK, PK_WIDTH))
    bufs = (np.zeros(sim.MAX_RX_PER_TICK, np.int64), rx, np.zeros(sim.MAX_RX_PER_TICK),
            np.zeros(sim.MAX_RX_PER_TICK, np.int64))

    def dl():
        fwd = dlk.make_delay_line(cap, PK_WIDTH)
        bwd = dlk.make_delay_line(cap, PK_WIDTH)
        t0 = CLOCK()
        delay_loop(n, sim.DT, fwd, bwd, nm, pt, pT1, pT2, dlk.make_rng(1), dlk.make_rng(2),
                   dlk.make_plan_state(), dlk.make_plan_state(), float(sim.PACKET_BYTES),
                   np.zeros(PK_WIDTH), *bufs)
        return CLOCK() - t0

    dl()
    out["two_delay_lines"] = statistics.median([dl() for _ in range(args.repeats)]) / n * 1e9
    out["side_tick_rest_both"] = (out["lockstep_tick"] - out["plant_master"] - out["plant_slave"]
                                  - out["observer_master"] - out["observer_slave"]
                                  - out["two_delay_lines"])
    for k, v in out.items():
        print(f"{k:28s} {v:8.1f} ns")
    print("KERNELS_JSON " + json.dumps(out))
    return out


if __name__ == "__main__":
    main()
