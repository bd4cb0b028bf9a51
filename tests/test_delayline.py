"""The shared delivery policy: plan (pure) and delay line (heap), vs a plain-Python reference."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from teleop_net.kernels import delayline as D
from teleop_net.model.profiles import load_profile, profile_arrays, steps


def buffers(n=4096, w=1):
    return np.zeros(n, np.int64), np.zeros((n, w)), np.zeros(n), np.zeros(n, np.int64)


def run(nm, sends, seed=1, capacity=10000, width=1, t_end=None, pop_dt=None):
    """Push (t, seq, base_delay, size) in order, popping at each send time; drain at t_end."""
    dl = D.make_delay_line(capacity, width)
    rng, ps = D.make_rng(seed), D.make_plan_state()
    oseq, opay, orel, ofl = buffers(len(sends) * 2 + 8, width)
    got = []  # (seq, release, flags, t_pop)
    row = np.zeros(width)

    def pop(t):
        n = D.delay_line_pop(dl, t, oseq, opay, orel, oseq.shape[0], ofl)
        for i in range(n):
            assert opay[i, 0] == oseq[i] * 10.0
            got.append((int(oseq[i]), float(orel[i]), int(ofl[i]), t))

    for t, seq, base, size in sends:
        pop(t)
        row[0] = seq * 10.0
        D.delay_line_push(dl, t, seq, row, base, size, nm, rng, ps)
    pop(np.inf if t_end is None else t_end)
    return dl, got


def stream(T_of_t, n=2000, dt=1e-3, size=100.0):
    return [(k * dt, k, T_of_t(k * dt), size) for k in range(n)]


def falling_profile():
    # 1.0 s -> 0.2 s in 0.4 s: dT/dt = -2 (< -1): later packets due earlier
    return steps(T1=(1.0, 0.2), hold=1.0, ramp=0.4, duration=3.0)


# ---------------------------------------------------------------- basic semantics

def test_zero_jitter_release_is_send_plus_delay():
    p = load_profile("slow_varying")
    t, T1, _ = profile_arrays(p)
    nm = D.make_netem_params()
    sends = stream(lambda s: float(np.interp(s, t, T1)), n=3000)
    dl, got = run(nm, sends)
    rel = {s: r for s, r, _, _ in got}
    expect = np.maximum.accumulate(np.array([s + d for s, _, d, _ in sends]))
    np.testing.assert_allclose([rel[k] for k in range(len(sends))], expect, rtol=0, atol=1e-12)
    # slow profile (|T'| < 1): fifo max() never binds, release == s + T(s) exactly
    assert all(rel[k] == sends[k][0] + sends[k][2] for k in range(len(sends)))
    # popped at or after release, never before
    assert all(tp >= r for _, r, _, tp in got)


def test_fifo_never_reorders_when_delay_falls_fast():
    p = falling_profile()
    nm = D.make_netem_params(order="fifo")
    dl, got = run(nm, stream(lambda s: float(np.interp(s, p.t, p.T1)), n=3000))
    seqs = [g[0] for g in got]
    rels = [g[1] for g in got]
    assert seqs == sorted(seqs) and len(seqs) == 3000
    assert np.all(np.diff(rels) >= 0)
    assert dl.counters[D.DL_REORDERED] == 0


def test_reorder_policy_overtakes_and_counts():
    p = falling_profile()
    nm = D.make_netem_params(order="reorder")
    sends = stream(lambda s: float(np.interp(s, p.t, p.T1)), n=3000)
    dl, got = run(nm, sends)
    seqs = [g[0] for g in got]
    assert sorted(seqs) == list(range(3000))  # each exactly once
    assert seqs != sorted(seqs)
    # releases are the due times, popped in release order
    rels = np.array([g[1] for g in got])
    assert np.all(np.diff(rels) >= 0)
    due = {k: s + d for s, k, d, _ in sends}
    assert all(r == due[s] for s, r, _, _ in got)
    running_max = np.maximum.accumulate(seqs)
    expected_reordered = int(np.sum(np.array(seqs)[1:] < running_max[:-1]))
    assert dl.counters[D.DL_REORDERED] == expected_reordered > 0


def test_pop_respects_t_now_and_max_n():
    nm = D.make_netem_params()
    dl = D.make_delay_line(16, 2)
    rng, ps = D.make_rng(0), D.make_plan_state()
    for k in range(5):
        D.delay_line_push(dl, 0.0, k, np.array([k, -k], float), 1.0, 10.0, nm, rng, ps)
    assert D.delay_line_len(dl) == 5 and D.delay_line_next_release(dl) == 1.0
    oseq, opay, orel, ofl = buffers(8, 2)
    assert D.delay_line_pop(dl, 0.999, oseq, opay, orel, 8, ofl) == 0
    assert D.delay_line_pop(dl, 1.0, oseq, opay, orel, 2, ofl) == 2
    assert list(oseq[:2]) == [0, 1] and list(opay[1]) == [1.0, -1.0]
    assert D.delay_line_pop(dl, 5.0, oseq, opay, orel, 8, ofl) == 3
    assert list(oseq[:3]) == [2, 3, 4]
    assert D.delay_line_next_release(dl) == math.inf
    # slots are reused: capacity 16 holds 16 more
    for k in range(16):
        assert D.delay_line_push(dl, 2.0, k, np.zeros(2), 0.5, 1.0, nm, rng, ps) == 1
    assert D.delay_line_push(dl, 2.0, 99, np.zeros(2), 0.5, 1.0, nm, rng, ps) == 0
    assert dl.counters[D.DL_OVERFLOW] == 1


def counters_add_up(dl):
    c = dl.counters
    return c[D.DL_SENT] + c[D.DL_DUPLICATED] == (c[D.DL_DELIVERED] + c[D.DL_LOST] + c[D.DL_OVERFLOW]
                                                   + D.delay_line_len(dl))


def test_counters_add_up_and_no_double_delivery_without_dup():
    nm = D.make_netem_params(jitter=0.05, dist="normal", loss=0.05, corrupt=0.01, limit=150, order="reorder")
    dl, got = run(nm, stream(lambda s: 0.2, n=5000), t_end=3.0)
    assert counters_add_up(dl)
    seqs = [g[0] for g in got]
    assert len(seqs) == len(set(seqs))
    assert dl.counters[D.DL_OVERFLOW] > 0 and dl.counters[D.DL_LOST] > 0
    assert sum(1 for g in got if g[2] & D.FLAG_CORRUPT) <= dl.counters[D.DL_CORRUPTED]


def test_duplicates_are_extra_copies_with_same_seq():
    nm = D.make_netem_params(dup=0.2, jitter=0.01)
    dl, got = run(nm, stream(lambda s: 0.1, n=5000))
    assert counters_add_up(dl) and D.delay_line_len(dl) == 0
    from collections import Counter
    cnt = Counter(g[0] for g in got)
    assert max(cnt.values()) == 2 and set(cnt) == set(range(5000))
    n_dup = sum(1 for g in got if g[2] & D.FLAG_DUPLICATE)
    assert n_dup == dl.counters[D.DL_DUPLICATED] == sum(1 for v in cnt.values() if v == 2)
    assert abs(n_dup / 5000 - 0.2) < 0.03


def test_loss_rate_within_binomial_ci():
    n, p = 100_000, 0.1
    nm = D.make_netem_params(loss=p)
    dl = D.make_delay_line(8, 1)
    rng, ps = D.make_rng(7), D.make_plan_state()
    out = np.zeros((2, D.PL_SIZE))
    lost = 0
    for k in range(n):
        D.plan_packet(k * 1e-3, 0.0, 100.0, nm, rng, ps, out)
        lost += int(out[0, D.PL_FLAGS]) & D.FLAG_LOST != 0
        ps[D.PS_QLEN] = 0
    sd = math.sqrt(n * p * (1 - p))
    assert abs(lost - n * p) < 4 * sd


def test_gilbert_elliott_stationary_loss():
    p, r, h1, k1 = 0.01, 0.1, 0.7, 0.001
    nm = D.make_netem_params(gemodel=True, ge_p=p, ge_r=r, ge_1h=h1, ge_1k=k1)
    rng, ps = D.make_rng(11), D.make_plan_state()
    n = 200_000
    lost = np.zeros(n, bool)
    for k in range(n):
        lost[k] = D.loss_event(nm, rng, ps)
    expect = D.ge_stationary_loss(p, r, h1, k1)  # ~0.064
    assert abs(lost.mean() - expect) < 0.15 * expect
    # bursty: P(loss | previous loss) much larger than the average
    cond = lost[1:][lost[:-1]].mean()
    assert cond > 3 * expect


def test_seeded_runs_reproducible_and_differ_across_seeds():
    nm = D.make_netem_params(jitter=0.02, jitter_corr=0.25, dist="pareto", loss=0.02, dup=0.01,
                             reorder=0.05, delay=0.1, corrupt=0.01, order="reorder")
    s = stream(lambda t: 0.1, n=2000)
    _, a = run(nm, s, seed=5)
    _, b = run(nm, s, seed=5)
    _, c = run(nm, s, seed=6)
    assert a == b and a != c


def test_rate_limiting_spaces_releases():
    rate = 10_000.0  # bytes/s; 100-byte packets -> 10 ms each, sent every 1 ms: queue builds
    nm = D.make_netem_params(rate_Bps=rate)
    dl, got = run(nm, stream(lambda t: 0.05, n=300, size=100.0))
    rels = np.array([g[1] for g in got])
    np.testing.assert_allclose(np.diff(rels), 0.01, atol=1e-12)
    assert rels[0] == pytest.approx(0.05 + 0.01)
    # idle link: release = due + size/rate
    dl, got = run(nm, [(k * 1.0, k, 0.05, 100.0) for k in range(5)])
    np.testing.assert_allclose([g[1] for g in got], [k + 0.06 for k in range(5)], atol=1e-12)


def test_limit_overflow_counted():
    nm = D.make_netem_params(limit=100)
    dl, got = run(nm, stream(lambda t: 1.0, n=500), t_end=0.9)
    assert dl.counters[D.DL_OVERFLOW] == 400 and D.delay_line_len(dl) == 100 and counters_add_up(dl)


def test_netem_reorder_sends_some_at_once():
    nm = D.make_netem_params(delay=0.1, reorder=0.25)
    dl, got = run(nm, stream(lambda t: 0.1, n=4000))
    imm = [g for g in got if g[2] & D.FLAG_IMMEDIATE]
    assert abs(len(imm) / 4000 - 0.25) < 0.03 and dl.counters[D.DL_IMMEDIATE] == len(imm)
    assert all(g[1] == g[0] * 1e-3 for g in imm)  # released at the send instant
    assert dl.counters[D.DL_REORDERED] > 0


def test_reorder_gap():
    nm = D.make_netem_params(delay=0.1, reorder=1.0, reorder_gap=5)
    dl, got = run(nm, stream(lambda t: 0.1, n=100))
    imm = sorted(g[0] for g in got if g[2] & D.FLAG_IMMEDIATE)
    assert imm == list(range(4, 100, 5))  # every 5th packet, like netem's gap


@pytest.mark.parametrize("dist", ["uniform", "normal", "pareto", "paretonormal"])
def test_jitter_distributions(dist):
    rng, ps = D.make_rng(3), D.make_plan_state()
    code = D.DIST_NAMES.index(dist)
    x = np.array([D.jitter_delay(1.0, 0.1, code, 0.0, rng, ps) for _ in range(50_000)])
    assert x.min() >= 1.0 - 0.4 - 1e-12 and x.max() <= 1.0 + 0.4 + 1e-12
    if dist == "uniform":
        assert abs(x.mean() - 1.0) < 0.002 and x.min() >= 0.9 and x.max() <= 1.1
        assert abs(x.std() - 0.1 / math.sqrt(3)) < 0.002
    if dist == "normal":
        assert abs(x.mean() - 1.0) < 0.002 and abs(x.std() - 0.1) < 0.002
    if dist == "pareto":  # heavy right tail, netem's (4/3)(u^-1/3 - 1.5)
        assert np.median(x) < x.mean() and (x - 1.0).min() >= -0.1 * (4 / 3) * 0.5 - 1e-9


def test_correlated_jitter_is_correlated():
    rng, ps = D.make_rng(3), D.make_plan_state()
    x = np.array([D.jitter_delay(0.0, 1.0, D.DIST_UNIFORM, 0.75, rng, ps) for _ in range(20_000)])
    c = np.corrcoef(x[1:], x[:-1])[0, 1]
    assert c > 0.6


def test_rng_uniform_and_normal():
    s = D.make_rng(123)
    u = np.array([D.rng_uniform(s) for _ in range(100_000)])
    assert u.min() >= 0 and u.max() < 1 and abs(u.mean() - 0.5) < 0.005
    z = np.array([D.rng_normal(s) for _ in range(100_000)])
    assert abs(z.mean()) < 0.02 and abs(z.std() - 1) < 0.02
    assert D.make_rng(1)[0] != D.make_rng(2)[0] != D.make_rng(1, 1)[0]
    assert D.make_rng(5).dtype == np.uint64


def test_ndtri_against_erf():
    for p in (1e-6, 0.01, 0.02425, 0.3, 0.5, 0.9, 0.999):
        x = D.ndtri(p)
        assert abs(0.5 * math.erfc(-x / math.sqrt(2)) - p) < 1e-12 * p


def test_queue_capacity():
    assert D.queue_capacity(1000, 2.0) >= 2000
    assert D.queue_capacity(1000, 3.0, dup_p=0.1) > D.queue_capacity(1000, 3.0)


# ---------------------------------------------------------------- reference model

def reference(nm, sends, seed, capacity, pop_times):
    """Plain-Python re-statement of the documented policy with a sorted list as the queue."""
    rng = D.make_rng(seed)
    u = lambda: D.rng_uniform(rng)  # noqa: E731  (same generator, same draw order)
    mem = {"jit": 0.0, "loss": 0.0, "dup": 0.0, "ro": 0.0, "cor": 0.0}
    last, counter = -math.inf, 0
    queue, out, stamp = [], [], 0
    limit = nm[D.NM_LIMIT]

    def cr(corr, k):
        x = u()
        if corr > 0:
            x = (1 - corr) * x + corr * mem[k]
            mem[k] = x
        return x

    def lost():
        return nm[D.NM_LOSS_P] > 0 and cr(nm[D.NM_LOSS_CORR], "loss") < nm[D.NM_LOSS_P]

    def copy(s, base, size, flags):
        nonlocal last, counter
        if nm[D.NM_CORRUPT_P] > 0 and cr(nm[D.NM_CORRUPT_CORR], "cor") < nm[D.NM_CORRUPT_P]:
            flags |= D.FLAG_CORRUPT
        if (limit > 0 and len(queue) >= limit) or len(queue) >= capacity:
            return None
        gap = nm[D.NM_REORDER_GAP]
        if gap > 0 and counter >= gap - 1 and cr(nm[D.NM_REORDER_CORR], "ro") < nm[D.NM_REORDER_P]:
            counter = 0
            return s, flags | D.FLAG_IMMEDIATE
        d = base
        if nm[D.NM_JITTER] > 0:
            d = base + nm[D.NM_JITTER] * (2 * cr(nm[D.NM_JITTER_CORR], "jit") - 1)
        rel = s + max(d, 0.0)
        if nm[D.NM_RATE] > 0:
            rel = max(rel, last) + size / nm[D.NM_RATE]
        elif nm[D.NM_ORDER] == D.ORDER_FIFO:
            rel = max(rel, last)
        last = max(last, rel)
        counter += 1
        return rel, flags

    pops = iter(sorted(pop_times) + [math.inf])
    next_pop = next(pops)

    for s, seq, base, size in sends:
        while next_pop <= s:
            while queue and queue[0][0] <= next_pop:
                r, q, _, f = queue.pop(0)
                out.append((q, r, f))
            next_pop = next(pops)
        count = 1
        if nm[D.NM_DUP_P] > 0 and cr(nm[D.NM_DUP_CORR], "dup") < nm[D.NM_DUP_P]:
            count += 1
        if lost():
            count -= 1
        def enqueue(p):
            nonlocal stamp
            if p is not None:
                queue.append((p[0], seq, stamp, p[1]))
                stamp += 1
                queue.sort()

        if count >= 1:
            enqueue(copy(s, base, size, 0))
            if count == 2:
                enqueue(None if lost() else copy(s, base, size, D.FLAG_DUPLICATE))
    for r, q, _, f in queue:
        out.append((q, r, f))
    return out


@settings(max_examples=50, deadline=None)
@given(
    n=st.integers(1, 300),
    seed=st.integers(0, 2**32),
    jitter=st.sampled_from([0.0, 0.005, 0.05]),
    jcorr=st.sampled_from([0.0, 0.5]),
    loss=st.sampled_from([0.0, 0.1]),
    dup=st.sampled_from([0.0, 0.2]),
    reorder=st.sampled_from([0.0, 0.3]),
    corrupt=st.sampled_from([0.0, 0.1]),
    rate=st.sampled_from([0.0, 50_000.0]),
    limit=st.sampled_from([0, 20]),
    order=st.sampled_from(["fifo", "reorder"]),
    capacity=st.sampled_from([30, 5000]),
    slope=st.floats(-3.0, 1.0),
)
def test_matches_plain_python_reference(n, seed, jitter, jcorr, loss, dup, reorder, corrupt, rate, limit,
                                        order, capacity, slope):
    nm = D.make_netem_params(delay=0.01, jitter=jitter, jitter_corr=jcorr if jitter else 0.0, loss=loss,
                             dup=dup, reorder=reorder, corrupt=corrupt, rate_Bps=rate, limit=limit,
                             order=order)
    gen = np.random.default_rng(seed)
    t = np.cumsum(gen.uniform(0, 2e-3, n))
    base = np.clip(0.3 + slope * t, 0.0, None)
    sizes = gen.integers(20, 200, n).astype(float)
    sends = [(float(t[i]), i, float(base[i]), float(sizes[i])) for i in range(n)]
    pop_times = sorted(gen.uniform(0, t[-1], max(1, n // 10)).tolist())

    dl = D.make_delay_line(capacity, 1)
    rng, ps = D.make_rng(seed), D.make_plan_state()
    oseq, opay, orel, ofl = buffers(4 * n + 8)
    got = []
    pi = 0
    row = np.zeros(1)

    def pop(tn):
        k = D.delay_line_pop(dl, tn, oseq, opay, orel, oseq.shape[0], ofl)
        got.extend((int(oseq[i]), float(orel[i]), int(ofl[i])) for i in range(k))

    for s, seq, b, size in sends:
        while pi < len(pop_times) and pop_times[pi] <= s:
            pop(pop_times[pi])
            pi += 1
        row[0] = seq
        D.delay_line_push(dl, s, seq, row, b, size, nm, rng, ps)
    pop(math.inf)
    ref = reference(nm, sends, seed, capacity, pop_times)
    assert got == ref
    assert counters_add_up(dl)
    if dup == 0:
        assert len({g[0] for g in got}) == len(got)


@settings(max_examples=40, deadline=None)
@given(ops=st.lists(st.tuples(st.booleans(), st.floats(0.0, 0.05), st.integers(0, 30)), min_size=1, max_size=300))
def test_two_lane_container_pops_in_key_order(ops):
    """Ring lane + heap lane give exactly the key order (release, seq, insertion) of a
    sorted reference, whatever mix of monotone and overtaking copies is pushed."""
    dl = D.make_delay_line(400, 1)
    nm = D.make_netem_params()
    rng, ps = D.make_rng(3), D.make_plan_state()
    oseq, opay, orel, ofl = buffers(512, 1)
    ref = []  # (release, seq, stamp)
    stamp = 0
    t = 0.0
    row = np.zeros(1)
    for push, x, seq in ops:
        if push and D.delay_line_len(dl) < 400:
            # order=reorder so releases are not made monotone by the policy: overtaking copies
            ps[D.PS_LAST_RELEASE] = -np.inf
            nm[D.NM_ORDER] = D.ORDER_REORDER
            row[0] = stamp
            D.delay_line_push(dl, t, seq, row, x, 0.0, nm, rng, ps)
            ref.append((t + x, seq, stamp))
            stamp += 1
        else:
            t_now = t + x
            n = D.delay_line_pop(dl, t_now, oseq, opay, orel, 512, ofl)
            ref.sort()
            due = [r for r in ref if r[0] <= t_now]
            assert n == len(due)
            assert [(orel[i], oseq[i], opay[i, 0]) for i in range(n)] == [(r, s, float(k)) for r, s, k in due]
            ref = ref[n:]
        t += 0.001
        nxt = D.delay_line_next_release(dl)
        assert nxt == (min(ref)[0] if ref else math.inf)


def test_fifo_without_netem_stays_in_the_ring_lane():
    """The common case (fifo, no jitter/reorder/dup) never touches the heap: O(1) push/pop."""
    p = load_profile("sharp_varying")
    t, T1, _ = profile_arrays(p)
    nm = D.make_netem_params()
    dl = D.make_delay_line(D.queue_capacity(1000.0, float(T1.max()) + 0.1), 1)
    rng, ps = D.make_rng(1), D.make_plan_state()
    oseq, opay, orel, ofl = buffers(4096, 1)
    row = np.zeros(1)
    for k in range(8000):
        s = k * 1e-3
        D.delay_line_pop(dl, s, oseq, opay, orel, 4096, ofl)
        D.delay_line_push(dl, s, k, row, float(np.interp(s, t, T1)), 0.0, nm, rng, ps)
        assert dl.meta[D.DLM_HEAP_N] == 0
    assert dl.meta[D.DLM_RING_N] == D.delay_line_len(dl) > 0


def test_base_delay_at_cursor_is_bit_identical():
    """The cursor look-up the lockstep loop uses returns exactly base_delay_at, for a tick
    sequence (the loop's case), random times, and grids with repeated times (steps)."""
    rng = np.random.default_rng(5)
    nm = D.make_netem_params(delay=0.01)
    grids = [profile_arrays(load_profile("slow_varying"))[:2],
             (np.array([0.0, 1.0, 1.0, 2.0, 2.0, 2.0, 5.0]), np.array([0.1, 0.2, 0.5, 0.3, 0.0, 0.7, 0.2])),
             (np.array([0.0, 60.0]), np.array([0.2, 0.2]))]
    for t_arr, d_arr in grids:
        cur = np.zeros(1, dtype=np.int64)
        ts = np.concatenate([np.arange(0, 62000) * 1e-3, rng.uniform(-1, 62, 3000),
                             t_arr, np.arange(0, 6000) * 1e-3])
        for t in ts:
            assert D.base_delay_at_cursor(nm, t_arr, d_arr, t, cur) == D.base_delay_at(nm, t_arr, d_arr, t)
