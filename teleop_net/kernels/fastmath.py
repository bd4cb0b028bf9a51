"""Inline replacements for libm on the model's hot path: angle addition for sin/cos of a
small shift (:func:`sincos_shift`), expm1 of a negative argument and the tanh built on it
(:func:`expm1_neg`, :func:`smooth_sign`, :func:`smooth_sign_scaled`), and the LLVM bitcasts
they use. Each agrees with libm to about one ulp (tests/test_plant.py); each is a
``model_helper`` (LLVM-inlined into its caller, with the model's fast-math flags).
"""

from __future__ import annotations

import math
import struct

import numba
from llvmlite import ir as llvm_ir
from numba import types
from numba.extending import intrinsic

from teleop_net.jit import model_helper


# |d| up to which :func:`sincos_shift` uses the series (beyond: libm at q0 + d). At 0.1 rad
# the first omitted terms, d^11/11! and d^12/12!, are 2.5e-19 and 2e-21: below 1/100 ulp of
# the results (|sin|, |cos| <= 1 near 1; absolute error is what the model terms see).
SHIFT_SERIES_MAX = 0.1
# |d| up to which the series stops at d^5 and d^6 (first omitted terms d^7/7! and d^8/8!:
# 3.5e-19 and 3.4e-22 at 2^-7, the same 1/100 ulp): the RK4 stage shifts (h q', ~1e-3 rad)
# and the human reference's phase steps (2 pi f h, ~2.5e-3 rad) take this path.
SHIFT_SHORT_MAX = 2.0 ** -7


@model_helper
def sincos_shift(s0, c0, q0, d):
    """sin(q0 + d), cos(q0 + d) from s0 = sin q0, c0 = cos q0 (angle addition).

    For |d| <= SHIFT_SERIES_MAX: sin d and cos d - 1 by their Taylor series to d^9 and d^10
    (to d^5 and d^6 for |d| <= SHIFT_SHORT_MAX; exact to round-off, see above), then
    sin(q0 + d) = s0 + (c0 sin d + s0 (cos d - 1)), cos(q0 + d) = c0 - (s0 sin d -
    c0 (cos d - 1)): the same numbers as libm's sin/cos of q0 + d to ~1 ulp absolute
    (tests/test_plant.py), without a libm call. Otherwise libm.
    Within a 1 ms RK4 step the stage angles move by h q' (about 1e-3 rad), so the series is
    the path taken: 2 instead of 8 sincos per RK4 step and no extra one at the end state.
    """
    ad = abs(d)
    z = d * d
    if ad <= SHIFT_SHORT_MAX:
        sd = d + (d * z) * (-1.0 / 6.0 + z * (1.0 / 120.0))
        cm = z * (-0.5 + z * (1.0 / 24.0 - z * (1.0 / 720.0)))
    elif ad <= SHIFT_SERIES_MAX:
        sd = d * (1.0 - z * (1.0 / 6.0) * (1.0 - z * (1.0 / 20.0) * (
            1.0 - z * (1.0 / 42.0) * (1.0 - z * (1.0 / 72.0)))))
        cm = -0.5 * z * (1.0 - z * (1.0 / 12.0) * (1.0 - z * (1.0 / 30.0) * (
            1.0 - z * (1.0 / 56.0) * (1.0 - z * (1.0 / 90.0)))))
    else:
        q = q0 + d
        return math.sin(q), math.cos(q)
    return s0 + (c0 * sd + s0 * cm), c0 - (s0 * sd - c0 * cm)


# Cody-Waite split of ln 2 (fdlibm's): n * LN2_HI is exact for the n used below (< 2^11).
LN2_HI = 6.93147180369123816490e-01
LN2_LO = 1.90821492927058770002e-10
INV_LN2 = 1.44269504088896338700e00
# Beyond this 2|x|, expm1(-2|x|) rounds to -1 and tanh|x| to 1 exactly (e^-40 = 4e-18).
TANH_ONE_BEYOND = 40.0


# The bits of a float64 as an int64 and back (a register move, no conversion): LLVM
# ``bitcast``. Plain Python under NUMBA_DISABLE_JIT.
if numba.config.DISABLE_JIT:
    def f64_bits(x):
        """The IEEE-754 bits of float x as an int."""
        return struct.unpack("<q", struct.pack("<d", x))[0]

    def f64_from_bits(i):
        """The float whose IEEE-754 bits are the int i."""
        return struct.unpack("<d", struct.pack("<q", i))[0]
else:
    @intrinsic
    def f64_bits(typingctx, x):
        """The IEEE-754 bits of float64 x as an int64 (LLVM bitcast)."""
        def codegen(context, builder, signature, args):
            return builder.bitcast(args[0], llvm_ir.IntType(64))
        return types.int64(types.float64), codegen

    @intrinsic
    def f64_from_bits(typingctx, i):
        """The float64 whose IEEE-754 bits are the int64 i (LLVM bitcast)."""
        def codegen(context, builder, signature, args):
            return builder.bitcast(args[0], llvm_ir.DoubleType())
        return types.float64(types.int64), codegen


# 1.5 * 2^52: y + ROUND_SHIFT rounds y (|y| < 2^51) to an integer n, which then sits in
# the low bits of the sum's significand (bits(sum) - bits(ROUND_SHIFT) = n).
ROUND_SHIFT = 6755399441055744.0


@model_helper
def _expm1_neg_parts(y):
    """(2^-n, expm1(-r)) with y = n ln2 + r, for 0 <= y <= TANH_ONE_BEYOND: the two parts
    of expm1(-y) = 2^-n expm1(-r) + (2^-n - 1) (:func:`expm1_neg`).

    y = n ln2 + r with |r| <= ln2/2 (Cody-Waite), expm1(-r) by its Taylor series to r^13
    (first omitted term r^14/14! <= 4.2e-18 at |r| = ln2/2, below 1/50 ulp of the result
    there), evaluated by Estrin's scheme (short dependency chains), and
    expm1(-y) = 2^-n expm1(-r) + (2^-n - 1) with 2^-n exact from its exponent bits.
    n comes from the rounding shift (:data:`ROUND_SHIFT`): no float-int conversion on the
    chain, no branch (n = 0 gives 2^0 = 1 and em + 0 = em exactly).
    Inline, so the three joints' evaluations of an RK4 stage overlap instead of queueing
    behind three libm calls.
    """
    tn = y * INV_LN2 + ROUND_SHIFT
    nf = tn - ROUND_SHIFT                    # n, exactly (0 <= n <= 58)
    u = nf * LN2_HI - y + nf * LN2_LO        # -r
    u2 = u * u
    u4 = u2 * u2
    # expm1(u) = u + u^2 T(u), T = 1/2! + u/3! + ... + u^11/13! by Estrin (the leading u
    # is added last, so the result carries ~half an ulp of rounding)
    b0 = (1.0 / 2.0 + u * (1.0 / 6.0)) + u2 * (1.0 / 24.0 + u * (1.0 / 120.0))
    b1 = (1.0 / 720.0 + u * (1.0 / 5040.0)) + u2 * (1.0 / 40320.0 + u * (1.0 / 362880.0))
    b2 = (1.0 / 3628800.0 + u * (1.0 / 39916800.0)) + u2 * (
        1.0 / 479001600.0 + u * (1.0 / 6227020800.0))
    em = u + u2 * (b0 + u4 * (b1 + u4 * b2))
    # 2^-n exactly: biased exponent 1023 - n, zero significand
    s = f64_from_bits((1023 - (f64_bits(tn) - f64_bits(ROUND_SHIFT))) << 52)
    return s, em


@model_helper
def expm1_neg(y):
    """expm1(-y) for 0 <= y <= TANH_ONE_BEYOND, inline (no libm call): 2^-n expm1(-r) +
    (2^-n - 1) from :func:`_expm1_neg_parts`. Agrees with libm's expm1 to ~1 ulp
    (tests/test_plant.py)."""
    s, em = _expm1_neg_parts(y)
    return s * em + (s - 1.0)


@model_helper
def smooth_sign(x):
    """tanh(x) as -e/(e + 2), e = expm1(-2|x|) (:func:`expm1_neg`, inline; 2|x| clamped at
    TANH_ONE_BEYOND, where tanh rounds to 1); agrees with numpy.tanh to a few ulp, exactly
    +-1 beyond |x| = 20, no overflow."""
    return smooth_sign_scaled(x, 2.0)


@model_helper
def smooth_sign_scaled(v, k):
    """tanh(k v / 2) for k > 0, as :func:`smooth_sign` computes it from y = k|v| (for the
    friction tanh(v / v0): k = 2 / v0, one multiplication on the chain from v).

    With e = expm1(-y) = 2^-n em + (2^-n - 1), e and e + 2 come from two independent
    fused multiply-adds (addends 2^-n - 1 and 2^-n + 1, both exact for n <= 52; beyond,
    tanh rounds to 1), so the division waits for one rounding, not two in a row."""
    y = k * abs(v)
    if y != y:
        return v
    # beyond TANH_ONE_BEYOND the formula itself rounds to exactly 1 (e = -1 + 2^-58 1.22
    # rounds to -1): a clamp instead of a branch that flips as |q'| crosses 20 v0
    s, em = _expm1_neg_parts(y if y < TANH_ONE_BEYOND else TANH_ONE_BEYOND)
    t = -(s * em + (s - 1.0)) / (s * em + (s + 1.0))
    return t if v >= 0.0 else -t
