"""The last second of a real-time node, for its 50 Hz telemetry, in one jitted call.

:func:`telemetry_window` reduces the recorded rows ``[lo, hi)`` and the loop's lateness
``[l_lo, l_hi)`` to the few numbers a dashboard shows (the ``*_1s`` and ``late_*`` fields
of :func:`teleop_net.runtime.node._telemetry`). Done with numpy on the loop thread it took
130 us per snapshot on a quiet machine and 0.5-0.9 ms under load (every 20th tick, the
GIL shared with zenoh's callback threads); one call of this kernel takes a few us. Same
values as the numpy expressions it replaced (``tests/test_node_telemetry.py``): a NaN
counts as active (``x != 0``) and makes the maximum NaN (``np.max``), the percentiles are
numpy's linear ones. The order statistics come from a selection on a scratch copy
(:func:`_select`, Hoare's quickselect), not from ``np.percentile``: numba compiles its
library overloads as functions of their own, which a cold machine would compile too.
"""

from __future__ import annotations

from ..jit import helper, kernel
from .layout import R_G_CHAN, R_G_SIDE, R_NVIOL

TW_ACT_CHAN = 0      # fraction of the window's ticks with G_chan != 0
TW_ACT_SIDE = 1      # ... with G_side != 0
TW_G_CHAN_MAX = 2    # max |G_chan| over the window
TW_G_SIDE_MAX = 3    # max |G_side|
TW_VIOL = 4          # sum of n_viol
TW_LATE_P50_US = 5   # the loop's lateness over the last ticks [us]: p50, p99, max
TW_LATE_P99_US = 6
TW_LATE_MAX_US = 7
TW_WIDTH = 8
TW_WINDOW = 1000     # ticks in the window: 1 s at 1 kHz


@helper
def _select(a, n, k):
    """The ``k``-th smallest of ``a[:n]`` (0-based), moving ``a[:n]`` so that ``a[k]``
    holds it, every ``a[:k]`` <= it and every ``a[k+1:n]`` >= it."""
    lo = 0
    hi = n - 1
    while lo < hi:
        pivot = a[(lo + hi) // 2]
        i = lo
        j = hi
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                t = a[i]
                a[i] = a[j]
                a[j] = t
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break
    return a[k]


@helper
def _percentile(a, n, q):
    """numpy's default (linear) ``np.percentile(a[:n], q)``; reorders ``a[:n]``."""
    idx = q / 100.0 * (n - 1)
    k = int(idx)
    lo = _select(a, n, k)
    if k + 1 >= n:
        return float(lo)
    hi = a[k + 1]
    for i in range(k + 2, n):   # after the selection, the next order statistic is the
        if a[i] < hi:           # smallest of what lies above k
            hi = a[i]
    t = idx - k
    d = float(hi) - float(lo)
    # numpy's _lerp: a + d * t, from the upper end when t >= 0.5
    return float(hi) - d * (1.0 - t) if t >= 0.5 else float(lo) + d * t


@kernel
def telemetry_window(rec, lo, hi, lateness_ns, l_lo, l_hi, scratch, out):
    """Fill ``out`` (``TW_WIDTH``) from ``rec[lo:hi]`` and ``lateness_ns[l_lo:l_hi]``
    (lateness fields 0 when that range is empty); ``scratch``: int64, at least
    ``l_hi - l_lo`` long."""
    n = hi - lo
    a_c = 0
    a_s = 0
    g_c = 0.0
    g_s = 0.0
    viol = 0.0
    for i in range(lo, hi):
        gc = rec[i, R_G_CHAN]
        gs = rec[i, R_G_SIDE]
        if gc != 0.0:
            a_c += 1
        if gs != 0.0:
            a_s += 1
        ac = abs(gc)
        as_ = abs(gs)
        if ac > g_c or ac != ac:
            g_c = ac if g_c == g_c else g_c
        if as_ > g_s or as_ != as_:
            g_s = as_ if g_s == g_s else g_s
        viol += rec[i, R_NVIOL]
    out[TW_ACT_CHAN] = a_c / n if n > 0 else 0.0
    out[TW_ACT_SIDE] = a_s / n if n > 0 else 0.0
    out[TW_G_CHAN_MAX] = g_c
    out[TW_G_SIDE_MAX] = g_s
    out[TW_VIOL] = viol
    m = l_hi - l_lo
    if m > 0:
        mx = lateness_ns[l_lo]
        for j in range(m):
            v = lateness_ns[l_lo + j]
            scratch[j] = v
            if v > mx:
                mx = v
        out[TW_LATE_MAX_US] = mx / 1e3
        out[TW_LATE_P99_US] = _percentile(scratch, m, 99.0) / 1e3
        out[TW_LATE_P50_US] = _percentile(scratch, m, 50.0) / 1e3
    else:
        out[TW_LATE_P50_US] = 0.0
        out[TW_LATE_P99_US] = 0.0
        out[TW_LATE_MAX_US] = 0.0
