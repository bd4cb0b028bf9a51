"""The node's 50 Hz telemetry window kernel equals the numpy expressions it replaced."""

from __future__ import annotations

import numpy as np
import pytest

from teleop_net.kernels.layout import R_G_CHAN, R_G_SIDE, R_NVIOL, REC_WIDTH
from teleop_net.kernels.telemetry import (
    TW_ACT_CHAN, TW_ACT_SIDE, TW_G_CHAN_MAX, TW_G_SIDE_MAX, TW_LATE_MAX_US, TW_LATE_P50_US,
    TW_LATE_P99_US, TW_VIOL, TW_WIDTH, telemetry_window,
)


def reference(rec, lo, hi, lat, l_lo, l_hi) -> dict:
    """node._telemetry's window figures as numpy computed them before the kernel."""
    win, recent = rec[lo:hi], lat[l_lo:l_hi]
    return {
        TW_ACT_CHAN: float(np.mean(win[:, R_G_CHAN] != 0.0)),
        TW_ACT_SIDE: float(np.mean(win[:, R_G_SIDE] != 0.0)),
        TW_G_CHAN_MAX: float(np.max(np.abs(win[:, R_G_CHAN]))),
        TW_G_SIDE_MAX: float(np.max(np.abs(win[:, R_G_SIDE]))),
        TW_VIOL: int(np.sum(win[:, R_NVIOL])),
        TW_LATE_P50_US: float(np.percentile(recent, 50) / 1e3) if len(recent) else 0.0,
        TW_LATE_P99_US: float(np.percentile(recent, 99) / 1e3) if len(recent) else 0.0,
        TW_LATE_MAX_US: float(recent.max() / 1e3) if len(recent) else 0.0,
    }


@pytest.mark.parametrize("seed", range(6))
def test_window_kernel_equals_numpy(seed):
    rng = np.random.default_rng(seed)
    n = 3000
    rec = np.zeros((n, REC_WIDTH))
    on = rng.random(n) < rng.random()
    rec[on, R_G_CHAN] = rng.normal(size=on.sum())
    side = rng.random(n) < 0.3
    rec[side, R_G_SIDE] = -rng.exponential(size=side.sum())
    rec[:, R_NVIOL] = rng.integers(0, 3, n)
    if seed % 2:
        rec[rng.integers(0, n, 3), R_G_CHAN] = np.nan          # NaN: active, max NaN
    lat = rng.integers(0, 3_000_000, n).astype(np.int64)
    if seed % 3 == 0:
        lat[::7] = 12_345                        # ties: the selection must still be exact
    lat_before = lat.copy()
    out = np.zeros(TW_WIDTH)
    scratch = np.zeros(1000, dtype=np.int64)
    for k in (0, 5, 998, 999, 1500, n - 1):
        lo, hi = max(0, k - 999), k + 1
        l_lo, l_hi = max(0, k + 1 - 1000), k + 1
        telemetry_window(rec, lo, hi, lat, l_lo, l_hi, scratch, out)
        ref = reference(rec, lo, hi, lat, l_lo, l_hi)
        for i, v in ref.items():
            if np.isnan(v):
                assert np.isnan(out[i]), (k, i)
            else:
                assert out[i] == pytest.approx(v, rel=1e-12, abs=1e-12), (k, i, out[i], v)
    assert np.array_equal(lat, lat_before)        # the lateness itself is not reordered
    telemetry_window(rec, 0, 10, lat, 4, 4, scratch, out)          # no lateness yet
    assert out[TW_LATE_P50_US] == out[TW_LATE_P99_US] == out[TW_LATE_MAX_US] == 0.0
