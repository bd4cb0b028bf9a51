"""The delivery policy of the link: netem's semantics, "plan, then apply" (docs/model.md s.12).

One policy, two users: the lockstep simulator pushes packets into a delay line with the
simulated clock, and the real-time link process pushes with its monotonic clock; both call
the same jitted functions here, so a simulated run and a real run of the same spec and seed
make the same decisions for the same send times.

Plan (pure, :func:`plan_packet`)
    A packet sent at ``s`` with base delay ``T`` (``T = T(s)`` sampled from the profile at
    the send instant, plus any fixed ``delay``) gets, in netem's order (``netem_enqueue``):

    1. *duplicate*: with probability ``dup_p`` (correlated) one more copy;
    2. *loss*: random (correlated) or Gilbert-Elliott; a lost packet that was also chosen
       for duplication leaves one copy (netem: ``--count``);
    3. per copy: *corrupt* flag (probability ``corrupt_p``); *limit* (queue full -> overflow
       drop); *reorder* (netem's ``reorder P [corr] [gap N]``: with probability P, once
       ``gap - 1`` packets went through normally, the packet is sent at once, no delay);
       otherwise the delay ``d = max(0, T + jitter)`` (jitter drawn from the distribution,
       correlated) and the *release* time:

       * ``rate > 0`` (netem with rate): ``release = max(s + d, last) + size / rate``,
       * ``ORDER_FIFO``: ``release = max(s + d, last)``: nothing overtakes,
       * ``ORDER_REORDER``: ``release = s + d``: when ``T' < -1`` (or jitter) later packets
         overtake earlier ones (netem without rate sorts by time_to_send),

       where ``last`` is the previous (non-immediate) release. The duplicate goes through
       step 2 (its own loss draw) and 3 again, with duplication off, as netem re-enqueues
       its clone at the root qdisc.

Apply (:func:`delay_line_push` / :func:`delay_line_pop`)
    The planned copies are ordered by the key ``(release, seq, insertion order)``;
    ``pop(t_now)`` returns every copy with ``release <= t_now`` in key order (release order,
    ties by seq). Payloads are rows of float64: the simulator stores its sample, the link
    stores an index into its own table of raw bytes (``payload_width = 1``).

    Container: two lanes, one ordering. A copy whose key is above the newest key of the
    *ring* (a FIFO of slots, sorted by construction) is appended there in O(1); any other
    copy goes to a binary min-heap. ``pop`` takes the smaller of the two heads, so the
    delivery order is exactly the key order whatever went where; the policy (plan) is one
    code path and never looks at the container. In the common case (fifo, no jitter, no
    reorder, no duplicates; and any slow profile) release times are monotone, every copy
    takes the ring and push/pop are O(1); jitter or ``reorder`` send the overtaking copies
    to the heap (``tests/test_delayline.py`` checks both lanes against a sorted reference).

Random numbers (netem -> here)
    netem uses ``prandom_u32`` and, for correlation, ``get_crandom``:
    ``next = ((2^32 - rho) * fresh + rho * last) >> 32``, i.e. ``(1 - c) fresh + c last`` on
    the uniform; we do the same on a float uniform from a splitmix64 generator whose state
    is a ``uint64[1]`` array passed in (:func:`make_rng`). netem's distributions are tables
    (16-bit fixed point, 4096 entries) indexed by the correlated uniform; we evaluate the
    same functions by formula on the correlated uniform, clipped to the tables' +-4 range:

    * ``uniform``: ``mu + sigma (2u - 1)`` (netem's default without a table: +- sigma),
    * ``normal``: ``mu + sigma Phi^-1(u)`` (Acklam's inverse normal CDF, rel. error 1e-9),
    * ``pareto``: ``mu + sigma (4/3)((1 - u)^(-1/3) - 1.5)`` (iproute2 ``pareto.c``, a=3),
    * ``paretonormal``: ``mu + sigma (Phi^-1(u) + 3 pareto(u)) / 4`` (iproute2
      ``paretonormal.c``, both from the same uniform).

    A negative ``T + jitter`` is sent at once (netem's time_to_send in the past), i.e. we
    clamp the delay at 0.

Corruption: netem flips one random bit of the payload; the planned copy carries
``FLAG_CORRUPT``: the link flips a bit (:func:`rng_below` for the position), the simulator
counts it and its receiver drops it.

Limit: netem's default ``limit`` is 1000 packets, too small for 1 kHz x 2 s; here
``limit = 0`` means "the delay line's capacity" (:func:`queue_capacity`).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from teleop_net.jit import helper, njit

# --------------------------------------------------------------------------- netem params
NM_DELAY = 0  # fixed delay added to the base delay passed in [s] (see base_delay_at)
NM_JITTER = 1  # jitter sigma [s] (uniform: half width)
NM_JITTER_CORR = 2  # jitter correlation [0, 1]
NM_DIST = 3  # DIST_* code
NM_LOSS_MODEL = 4  # LOSS_* code
NM_LOSS_P = 5  # random loss probability
NM_LOSS_CORR = 6  # random loss correlation
NM_GE_P = 7  # Gilbert-Elliott: P(good -> bad)
NM_GE_R = 8  # P(bad -> good)
NM_GE_1H = 9  # loss probability in the bad state (netem's 1-h)
NM_GE_1K = 10  # loss probability in the good state (netem's 1-k)
NM_DUP_P = 11  # duplicate probability
NM_DUP_CORR = 12
NM_REORDER_P = 13  # probability of "send at once" (netem reorder)
NM_REORDER_CORR = 14
NM_REORDER_GAP = 15  # netem's gap (1 when reorder is given without gap)
NM_CORRUPT_P = 16
NM_CORRUPT_CORR = 17
NM_RATE = 18  # serialization rate [bytes/s]; 0 = unlimited
NM_LIMIT = 19  # max packets queued; 0 = the delay line's capacity
NM_ORDER = 20  # ORDER_* code
NM_SIZE = 21

DIST_UNIFORM = 0
DIST_NORMAL = 1
DIST_PARETO = 2
DIST_PARETONORMAL = 3
DIST_NAMES = ("uniform", "normal", "pareto", "paretonormal")

LOSS_NONE = 0
LOSS_RANDOM = 1
LOSS_GEMODEL = 2

ORDER_FIFO = 0
ORDER_REORDER = 1
ORDER_NAMES = ("fifo", "reorder")

# --------------------------------------------------------------------------- plan state
PS_LAST_RELEASE = 0  # release time of the previous (non-immediate) copy [s]; -inf at start
PS_GE_BAD = 1  # Gilbert-Elliott state: 0 good, 1 bad
PS_JITTER_MEM = 2  # correlated-random memories (netem's crndstate.last), uniforms in [0, 1)
PS_LOSS_MEM = 3
PS_DUP_MEM = 4
PS_REORDER_MEM = 5
PS_CORRUPT_MEM = 6
PS_REORDER_COUNTER = 7  # netem's q->counter
PS_QLEN = 8  # queue length seen by the plan (set by delay_line_push)
PS_QCAP = 9  # queue capacity (set by delay_line_push); inf for a bare plan
PS_SIZE = 10

# --------------------------------------------------------------------------- plan output
PL_RELEASE = 0  # release time [s] (inf if dropped)
PL_DUE = 1  # s + d before the order policy / rate [s] (inf if dropped)
PL_FLAGS = 2  # FLAG_* bits
PL_SIZE = 3

FLAG_LOST = 1  # dropped by the loss model
FLAG_OVERFLOW = 2  # dropped: queue at its limit
FLAG_CORRUPT = 4  # delivered with one bit flipped (sim: receiver drops it)
FLAG_DUPLICATE = 8  # the extra copy made by 'duplicate'
FLAG_IMMEDIATE = 16  # sent at once by netem's 'reorder'

# --------------------------------------------------------------------------- counters
DL_SENT = 0  # push calls
DL_DELIVERED = 1  # copies popped
DL_LOST = 2  # copies dropped by the loss model
DL_DUPLICATED = 3  # extra copies made
DL_REORDERED = 4  # popped with a seq lower than one already popped
DL_CORRUPTED = 5  # copies enqueued with FLAG_CORRUPT
DL_OVERFLOW = 6  # copies dropped at the limit/capacity
DL_IMMEDIATE = 7  # copies sent at once by 'reorder'
DL_SIZE = 8
DL_NAMES = ("sent", "delivered", "lost", "duplicated", "reordered", "corrupted", "overflow", "immediate")

# delay line bookkeeping (meta, int64)
DLM_COUNT = 0  # copies queued (ring + heap)
DLM_STAMP = 1  # insertion counter (final tie-break)
DLM_MAXSEQ = 2  # highest seq popped so far
DLM_HAS_MAXSEQ = 3  # 0 until the first pop
DLM_HEAP_N = 4  # copies in the heap lane
DLM_RING_HEAD = 5  # index in ``ring`` of the oldest ring copy
DLM_RING_N = 6  # copies in the ring lane
DLM_SIZE = 7

DelayLine = namedtuple(
    "DelayLine",
    ["release", "seq", "stamp", "flags", "payload", "heap", "free", "meta", "counters", "plan",
     "ring"],
)
DelayLine.__doc__ = """Delay line state (all numpy arrays; made by :func:`make_delay_line`).

release : float64[cap]      release time of the copy in each slot [s]
seq : int64[cap]            sequence number per slot
stamp : int64[cap]          insertion order per slot (tie-break after seq)
flags : int64[cap]          FLAG_* bits per slot
payload : float64[cap, w]   payload rows
heap : int64[cap]           binary min-heap of slot indices, keyed by (release, seq, stamp)
free : int64[cap]           stack of free slots: free[0 : cap - count]
meta : int64[DLM_SIZE]      DLM_COUNT, DLM_STAMP, DLM_MAXSEQ, DLM_HAS_MAXSEQ, DLM_HEAP_N,
                            DLM_RING_HEAD, DLM_RING_N
counters : int64[DL_SIZE]   DL_* counters
plan : float64[2, PL_SIZE]  scratch for plan_packet (no allocation per packet)
ring : int64[cap]           circular FIFO of slot indices in increasing key order
"""


def make_delay_line(capacity: int, payload_width: int = 1) -> DelayLine:
    """Allocate an empty delay line for ``capacity`` copies of ``payload_width`` floats."""
    capacity = int(capacity)
    payload_width = int(payload_width)
    if capacity < 1:
        raise ValueError(f"capacity must be >= 1, got {capacity}")
    if payload_width < 1:
        raise ValueError(f"payload_width must be >= 1, got {payload_width}")
    return DelayLine(
        release=np.full(capacity, np.inf),
        seq=np.zeros(capacity, np.int64),
        stamp=np.zeros(capacity, np.int64),
        flags=np.zeros(capacity, np.int64),
        payload=np.zeros((capacity, payload_width)),
        heap=np.zeros(capacity, np.int64),
        free=np.arange(capacity - 1, -1, -1, dtype=np.int64),  # pop from the end: slot 0 first
        meta=np.zeros(DLM_SIZE, np.int64),
        counters=np.zeros(DL_SIZE, np.int64),
        plan=np.zeros((2, PL_SIZE)),
        ring=np.zeros(capacity, np.int64),
    )


def queue_capacity(rate_hz: float, max_delay_s: float, dup_p: float = 0.0, jitter_s: float = 0.0) -> int:
    """Capacity for a stream of ``rate_hz`` packets/s with delays up to ``max_delay_s``.

    A copy stays at most ``max_delay + 4 jitter`` (jitter is clipped at 4 sigma) in the line
    (FIFO holds a packet no longer than its predecessor's due time, which is within the same
    bound; a ``rate`` below the send rate grows the queue without bound: the limit and
    overflow counter handle that). Margin 25 % + 16. Example: 1 kHz, 2 s -> 2516; 1 kHz,
    3 s (sharp_varying's maximum) -> 3766.
    """
    hold = max_delay_s + 4.0 * jitter_s
    return int(math.ceil(rate_hz * hold * (1.0 + dup_p) * 1.25)) + 16


def make_plan_state() -> np.ndarray:
    """A fresh plan state (float64[PS_SIZE])."""
    ps = np.zeros(PS_SIZE)
    ps[PS_LAST_RELEASE] = -np.inf
    ps[PS_QCAP] = np.inf
    return ps


def make_netem_params(delay=0.0, jitter=0.0, jitter_corr=0.0, dist="uniform", loss=0.0, loss_corr=0.0,
                      ge_p=0.0, ge_r=1.0, ge_1h=1.0, ge_1k=0.0, gemodel=False, dup=0.0, dup_corr=0.0,
                      reorder=0.0, reorder_corr=0.0, reorder_gap=None, corrupt=0.0, corrupt_corr=0.0,
                      rate_Bps=0.0, limit=0, order="fifo") -> np.ndarray:
    """The flat ``float64[NM_SIZE]`` netem parameter array (SI units, probabilities in [0, 1]).

    ``gemodel=True`` (or ``ge_p > 0``) selects Gilbert-Elliott loss (``ge_p``, ``ge_r``,
    ``ge_1h``, ``ge_1k`` as netem's ``loss gemodel p r 1-h 1-k``); else ``loss > 0`` selects
    random loss. ``dist``/``order`` take a name or a code. ``reorder_gap`` defaults to 1
    when ``reorder > 0`` (as tc does).
    """
    nm = np.zeros(NM_SIZE)
    if isinstance(dist, str):
        if dist not in DIST_NAMES:
            raise ValueError(f"dist must be one of {DIST_NAMES}, got {dist!r}")
        dist = DIST_NAMES.index(dist)
    if isinstance(order, str):
        if order not in ORDER_NAMES:
            raise ValueError(f"order must be one of {ORDER_NAMES}, got {order!r}")
        order = ORDER_NAMES.index(order)
    probs = dict(jitter_corr=jitter_corr, loss=loss, loss_corr=loss_corr, ge_p=ge_p, ge_r=ge_r, ge_1h=ge_1h,
                 ge_1k=ge_1k, dup=dup, dup_corr=dup_corr, reorder=reorder, reorder_corr=reorder_corr,
                 corrupt=corrupt, corrupt_corr=corrupt_corr)
    for k, v in probs.items():
        if not (0.0 <= float(v) <= 1.0):
            raise ValueError(f"{k} must be a probability in [0, 1], got {v!r}")
    for k, v in dict(delay=delay, jitter=jitter, rate_Bps=rate_Bps, limit=limit).items():
        if not (float(v) >= 0.0 and math.isfinite(float(v))):
            raise ValueError(f"{k} must be finite and >= 0, got {v!r}")
    use_ge = bool(gemodel) or ge_p > 0
    if use_ge and loss > 0:
        raise ValueError("give either random loss or gemodel loss, not both")
    if reorder_gap is None:
        reorder_gap = 1 if reorder > 0 else 0
    nm[NM_DELAY] = delay
    nm[NM_JITTER] = jitter
    nm[NM_JITTER_CORR] = jitter_corr
    nm[NM_DIST] = dist
    nm[NM_LOSS_MODEL] = LOSS_GEMODEL if use_ge else (LOSS_RANDOM if loss > 0 else LOSS_NONE)
    nm[NM_LOSS_P] = loss
    nm[NM_LOSS_CORR] = loss_corr
    nm[NM_GE_P] = ge_p
    nm[NM_GE_R] = ge_r
    nm[NM_GE_1H] = ge_1h
    nm[NM_GE_1K] = ge_1k
    nm[NM_DUP_P] = dup
    nm[NM_DUP_CORR] = dup_corr
    nm[NM_REORDER_P] = reorder
    nm[NM_REORDER_CORR] = reorder_corr
    nm[NM_REORDER_GAP] = reorder_gap
    nm[NM_CORRUPT_P] = corrupt
    nm[NM_CORRUPT_CORR] = corrupt_corr
    nm[NM_RATE] = rate_Bps
    nm[NM_LIMIT] = int(limit)
    nm[NM_ORDER] = order
    return nm


def ge_stationary_loss(p: float, r: float, one_h: float, one_k: float) -> float:
    """Average loss of the Gilbert-Elliott chain: ``pi_B (1-h) + (1 - pi_B)(1-k)``, ``pi_B = p/(p+r)``."""
    if p + r == 0:
        return one_k
    pb = p / (p + r)
    return pb * one_h + (1 - pb) * one_k


# --------------------------------------------------------------------------- RNG
_MASK64 = (1 << 64) - 1


def _splitmix_py(x: int) -> int:
    x = (x + 0x9E3779B97F4A7C15) & _MASK64
    z = x
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
    return z ^ (z >> 31)


def make_rng(seed: int, stream: int = 0) -> np.ndarray:
    """A splitmix64 state ``uint64[1]`` from ``seed`` and a ``stream`` number (e.g. 0 = m2s, 1 = s2m)."""
    s = _splitmix_py(_splitmix_py(int(seed) & _MASK64) ^ ((int(stream) * 0xD1B54A32D192ED03) & _MASK64))
    return np.array([s], dtype=np.uint64)


@helper
def rng_next_u64(state):
    """Next 64-bit output of splitmix64; advances ``state[0]``."""
    z = state[0] + np.uint64(0x9E3779B97F4A7C15)
    state[0] = z
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@helper
def rng_uniform(state):
    """Uniform float in [0, 1) (53 bits)."""
    return float(rng_next_u64(state) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(_nrt=False)
def rng_normal(state):
    """Standard normal (Box-Muller, one of the pair)."""
    u1 = 1.0 - rng_uniform(state)  # (0, 1]
    u2 = rng_uniform(state)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@njit(_nrt=False)
def rng_below(state, n):
    """Uniform integer in [0, n) (e.g. which byte/bit to corrupt)."""
    k = int(rng_uniform(state) * n)
    return k if k < n else n - 1


@helper
def crandom(state, corr, ps, slot):
    """netem's ``get_crandom``: ``(1 - c) fresh + c last`` on the uniform; memory ``ps[slot]``."""
    u = rng_uniform(state)
    if corr > 0.0:
        u = (1.0 - corr) * u + corr * ps[slot]
        ps[slot] = u
    return u


@njit(_nrt=False)
def ndtri(p):
    """Inverse standard normal CDF (Acklam's rational approximation + one Halley step)."""
    a0, a1, a2, a3, a4, a5 = (-3.969683028665376e01, 2.209460984245205e02, -2.759285104469687e02,
                              1.383577518672690e02, -3.066479806614716e01, 2.506628277459239e00)
    b0, b1, b2, b3, b4 = (-5.447609879822406e01, 1.615858368580409e02, -1.556989798598866e02,
                          6.680131188771972e01, -1.328068155288572e01)
    c0, c1, c2, c3, c4, c5 = (-7.784894002430293e-03, -3.223964580411365e-01, -2.400758277161838e00,
                              -2.549732539343734e00, 4.374664141464968e00, 2.938163982698783e00)
    d0, d1, d2, d3 = (7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e00,
                      3.754408661907416e00)
    if p <= 0.0:
        return -np.inf
    if p >= 1.0:
        return np.inf
    plow = 0.02425
    if p < plow:
        q = math.sqrt(-2.0 * math.log(p))
        x = (((((c0 * q + c1) * q + c2) * q + c3) * q + c4) * q + c5) / \
            ((((d0 * q + d1) * q + d2) * q + d3) * q + 1.0)
    elif p > 1.0 - plow:
        q = math.sqrt(-2.0 * math.log(1.0 - p))
        x = -(((((c0 * q + c1) * q + c2) * q + c3) * q + c4) * q + c5) / \
            ((((d0 * q + d1) * q + d2) * q + d3) * q + 1.0)
    else:
        q = p - 0.5
        r = q * q
        x = (((((a0 * r + a1) * r + a2) * r + a3) * r + a4) * r + a5) * q / \
            (((((b0 * r + b1) * r + b2) * r + b3) * r + b4) * r + 1.0)
    # one Halley step on erfc: full double precision
    e = 0.5 * math.erfc(-x / math.sqrt(2.0)) - p
    u = e * math.sqrt(2.0 * math.pi) * math.exp(0.5 * x * x)
    return x - u / (1.0 + 0.5 * x * u)


@helper
def dist_value(u, dist):
    """Standardized jitter value for a uniform ``u`` in [0, 1), clipped to [-4, 4] (netem's table range)."""
    if dist == DIST_UNIFORM:
        return 2.0 * u - 1.0
    if dist == DIST_NORMAL:
        x = ndtri(u)
    elif dist == DIST_PARETO:
        x = (4.0 / 3.0) * ((1.0 - u) ** (-1.0 / 3.0) - 1.5)
    else:
        x = 0.25 * ndtri(u) + 0.75 * (4.0 / 3.0) * ((1.0 - u) ** (-1.0 / 3.0) - 1.5)
    if x > 4.0:
        return 4.0
    if x < -4.0:
        return -4.0
    return x


@helper
def jitter_delay(mu, sigma, dist, corr, rng, ps):
    """netem's ``tabledist(mu, sigma, corr, dist)`` [s]; ``mu`` when ``sigma == 0`` (no draw)."""
    if sigma == 0.0:
        return mu
    u = crandom(rng, corr, ps, PS_JITTER_MEM)
    return mu + sigma * dist_value(u, dist)


@helper
def _base_delay(nm, t_arr, d_arr, t, lo):
    """(base delay at ``t``, profile interval used). ``lo`` is a guess of the interval
    (``t_arr[lo] <= t < t_arr[lo + 1]``): tried, then its successor, else bisection; -1
    for no guess. Outside the profile's span the end values hold and ``lo`` is returned
    as given. The interval is unique, so the result does not depend on the guess."""
    d = nm[NM_DELAY]
    n = t_arr.shape[0]
    if n == 0:
        return d, lo
    if t <= t_arr[0]:
        return d + d_arr[0], lo
    if t >= t_arr[n - 1]:
        return d + d_arr[n - 1], lo
    if lo < 0 or lo > n - 2 or not (t_arr[lo] <= t):
        lo = -1
    elif not (t < t_arr[lo + 1]):
        lo += 1
        if lo > n - 2 or not (t < t_arr[lo + 1]):
            lo = -1
    if lo < 0:
        lo = 0
        hi = n - 1
        while hi - lo > 1:
            mid = (lo + hi) >> 1
            if t_arr[mid] <= t:
                lo = mid
            else:
                hi = mid
    hi = lo + 1
    w = (t - t_arr[lo]) / (t_arr[hi] - t_arr[lo])
    return d + d_arr[lo] + w * (d_arr[hi] - d_arr[lo]), lo


@njit(_nrt=False)
def base_delay_at(nm, t_arr, d_arr, t):
    """Base delay of a packet sent at ``t`` [s]: ``nm[NM_DELAY]`` plus the profile, if any
    (linear between its points, the end values beyond them).

    An empty ``t_arr`` means "no profile". This is what the sim and the link pass as
    ``base_delay`` to :func:`delay_line_push`.
    """
    return _base_delay(nm, t_arr, d_arr, t, -1)[0]


@helper
def base_delay_at_cursor(nm, t_arr, d_arr, t, cursor):
    """:func:`base_delay_at` for a caller whose ``t`` mostly advances by a little: the
    interval found last time (``cursor[0]``, int64) is tried first, then its successor,
    before the bisection; bit-identical to :func:`base_delay_at`.
    """
    d, lo = _base_delay(nm, t_arr, d_arr, t, cursor[0])
    cursor[0] = lo
    return d


# --------------------------------------------------------------------------- plan
@helper
def loss_event(nm, rng, ps):
    """netem's ``loss_event``: True if this packet is lost (advances the GE chain)."""
    model = int(nm[NM_LOSS_MODEL])
    if model == LOSS_RANDOM:
        p = nm[NM_LOSS_P]
        if p <= 0.0:
            return False
        return crandom(rng, nm[NM_LOSS_CORR], ps, PS_LOSS_MEM) < p
    if model == LOSS_GEMODEL:
        if ps[PS_GE_BAD] == 0.0:
            if rng_uniform(rng) < nm[NM_GE_P]:
                ps[PS_GE_BAD] = 1.0
            return rng_uniform(rng) < nm[NM_GE_1K]
        if rng_uniform(rng) < nm[NM_GE_R]:
            ps[PS_GE_BAD] = 0.0
        return rng_uniform(rng) < nm[NM_GE_1H]
    return False


@helper
def _plan_copy(t_send, base_delay, size_bytes, nm, rng, ps, out, row, flags):
    """Steps after duplicate/loss for one copy: corrupt, limit, reorder, delay, rate/order."""
    cp = nm[NM_CORRUPT_P]
    if cp > 0.0 and crandom(rng, nm[NM_CORRUPT_CORR], ps, PS_CORRUPT_MEM) < cp:
        flags |= FLAG_CORRUPT
    lim = nm[NM_LIMIT]
    q = ps[PS_QLEN]
    if (lim > 0.0 and q >= lim) or q >= ps[PS_QCAP]:
        out[row, PL_RELEASE] = np.inf
        out[row, PL_DUE] = np.inf
        out[row, PL_FLAGS] = flags | FLAG_OVERFLOW
        return
    gap = nm[NM_REORDER_GAP]
    immediate = False
    if gap > 0.0 and ps[PS_REORDER_COUNTER] >= gap - 1.0:
        if crandom(rng, nm[NM_REORDER_CORR], ps, PS_REORDER_MEM) < nm[NM_REORDER_P]:
            immediate = True
    if immediate:
        due = t_send
        release = t_send
        ps[PS_REORDER_COUNTER] = 0.0
        flags |= FLAG_IMMEDIATE
    else:
        d = jitter_delay(base_delay, nm[NM_JITTER], int(nm[NM_DIST]), nm[NM_JITTER_CORR], rng, ps)
        if d < 0.0:
            d = 0.0
        due = t_send + d
        release = due
        last = ps[PS_LAST_RELEASE]
        rate = nm[NM_RATE]
        if rate > 0.0:
            if last > release:
                release = last
            release += size_bytes / rate
        elif int(nm[NM_ORDER]) == ORDER_FIFO:
            if last > release:
                release = last
        if release > last:
            ps[PS_LAST_RELEASE] = release
        ps[PS_REORDER_COUNTER] += 1.0
    ps[PS_QLEN] = q + 1.0
    out[row, PL_RELEASE] = release
    out[row, PL_DUE] = due
    out[row, PL_FLAGS] = flags


@helper
def plan_packet(t_send, base_delay, size_bytes, nm, rng, plan_state, out):
    """Plan one packet: duplicate, loss, corrupt, limit, reorder, delay, order/rate.

    Parameters
    ----------
    t_send : float
        Send instant (arrival at the link) [s].
    base_delay : float
        Base delay at the send instant [s] (:func:`base_delay_at`).
    size_bytes : float
        Packet size [bytes] (only used with ``rate``).
    nm : float64[NM_SIZE]
        Netem parameters.
    rng : uint64[1]
        RNG state (advanced).
    plan_state : float64[PS_SIZE]
        Plan state (advanced); ``PS_QLEN``/``PS_QCAP`` give the queue occupancy for the limit.
    out : float64[2, PL_SIZE]
        Row per copy: ``PL_RELEASE`` [s], ``PL_DUE`` [s], ``PL_FLAGS``.

    Returns
    -------
    int
        Rows written (1, or 2 when duplicated); dropped copies have FLAG_LOST/FLAG_OVERFLOW.
    """
    count = 1
    dp = nm[NM_DUP_P]
    if dp > 0.0 and crandom(rng, nm[NM_DUP_CORR], plan_state, PS_DUP_MEM) < dp:
        count += 1
    if loss_event(nm, rng, plan_state):
        count -= 1
    if count == 0:
        out[0, PL_RELEASE] = np.inf
        out[0, PL_DUE] = np.inf
        out[0, PL_FLAGS] = FLAG_LOST
        return 1
    _plan_copy(t_send, base_delay, size_bytes, nm, rng, plan_state, out, 0, 0)
    if count == 1:
        return 1
    # the clone: through netem again with duplication off (own loss draw)
    if loss_event(nm, rng, plan_state):
        out[1, PL_RELEASE] = np.inf
        out[1, PL_DUE] = np.inf
        out[1, PL_FLAGS] = FLAG_LOST | FLAG_DUPLICATE
    else:
        _plan_copy(t_send, base_delay, size_bytes, nm, rng, plan_state, out, 1, FLAG_DUPLICATE)
    return 2


# --------------------------------------------------------------------------- heap
@helper
def _less(dl, a, b):
    ra = dl.release[a]
    rb = dl.release[b]
    if ra != rb:
        return ra < rb
    if dl.seq[a] != dl.seq[b]:
        return dl.seq[a] < dl.seq[b]
    return dl.stamp[a] < dl.stamp[b]


@helper
def _sift_up(dl, i):
    heap = dl.heap
    while i > 0:
        parent = (i - 1) >> 1
        if _less(dl, heap[i], heap[parent]):
            tmp = heap[i]
            heap[i] = heap[parent]
            heap[parent] = tmp
            i = parent
        else:
            break


@helper
def _sift_down(dl, i, n):
    heap = dl.heap
    while True:
        left = 2 * i + 1
        if left >= n:
            break
        smallest = left
        right = left + 1
        if right < n and _less(dl, heap[right], heap[left]):
            smallest = right
        if _less(dl, heap[smallest], heap[i]):
            tmp = heap[i]
            heap[i] = heap[smallest]
            heap[smallest] = tmp
            i = smallest
        else:
            break


@helper
def _wrap(i, cap):
    """i % cap for 0 <= i < 2 cap (ring indices): a compare instead of an integer division
    (~40 cycles on this machine's cores, three per tick and line)."""
    return i - cap if i >= cap else i


@helper
def _heap_insert(dl, release, seq, payload_row, flags):
    """Store a copy in a free slot and queue it: ring lane if its key is above the ring's
    newest (keys are unique: the stamp grows), else heap lane."""
    cap = dl.release.shape[0]
    meta = dl.meta
    n = meta[DLM_COUNT]
    slot = dl.free[cap - n - 1]
    dl.release[slot] = release
    dl.seq[slot] = seq
    dl.stamp[slot] = meta[DLM_STAMP]
    meta[DLM_STAMP] += 1
    dl.flags[slot] = flags
    w = dl.payload.shape[1]
    m = payload_row.shape[0]
    for j in range(w):
        dl.payload[slot, j] = payload_row[j] if j < m else 0.0
    meta[DLM_COUNT] = n + 1
    rn = meta[DLM_RING_N]
    if rn > 0:
        tail = dl.ring[_wrap(meta[DLM_RING_HEAD] + rn - 1, cap)]
        to_ring = _less(dl, tail, slot)
    else:
        to_ring = True
    if to_ring:
        dl.ring[_wrap(meta[DLM_RING_HEAD] + rn, cap)] = slot
        meta[DLM_RING_N] = rn + 1
    else:
        hn = meta[DLM_HEAP_N]
        dl.heap[hn] = slot
        meta[DLM_HEAP_N] = hn + 1
        _sift_up(dl, hn)


@helper
def _head(dl):
    """(slot, from_ring) of the copy with the smallest key; slot -1 when empty."""
    meta = dl.meta
    rn = meta[DLM_RING_N]
    hn = meta[DLM_HEAP_N]
    if rn > 0:
        r = dl.ring[meta[DLM_RING_HEAD]]
        if hn == 0 or _less(dl, r, dl.heap[0]):
            return r, True
        return dl.heap[0], False
    if hn > 0:
        return dl.heap[0], False
    return -1, False


# --------------------------------------------------------------------------- apply
@helper
def delay_line_push(dl, t_send, seq, payload_row, base_delay, size_bytes, nm, rng, plan_state):
    """Plan a packet and enqueue its surviving copies; returns how many were enqueued (0-2).

    Updates ``DL_SENT``, ``DL_DUPLICATED``, ``DL_LOST``, ``DL_OVERFLOW``, ``DL_CORRUPTED``,
    ``DL_IMMEDIATE``. The limit is ``nm[NM_LIMIT]`` or the capacity, whichever is smaller.
    """
    c = dl.counters
    c[DL_SENT] += 1
    plan_state[PS_QLEN] = dl.meta[DLM_COUNT]
    plan_state[PS_QCAP] = dl.release.shape[0]
    n = plan_packet(t_send, base_delay, size_bytes, nm, rng, plan_state, dl.plan)
    if n == 2:
        c[DL_DUPLICATED] += 1
    k = 0
    for i in range(n):
        f = int(dl.plan[i, PL_FLAGS])
        if f & FLAG_LOST:
            c[DL_LOST] += 1
            continue
        if f & FLAG_OVERFLOW:
            c[DL_OVERFLOW] += 1
            continue
        if f & FLAG_CORRUPT:
            c[DL_CORRUPTED] += 1
        if f & FLAG_IMMEDIATE:
            c[DL_IMMEDIATE] += 1
        _heap_insert(dl, dl.plan[i, PL_RELEASE], seq, payload_row, f)
        k += 1
    return k


@helper
def delay_line_pop(dl, t_now, out_seq, out_payload, out_release, max_n, out_flags):
    """Pop every copy with ``release <= t_now`` (at most ``max_n``), in (release, seq) order.

    Writes ``out_seq[i]``, ``out_payload[i, :]``, ``out_release[i]``, ``out_flags[i]``
    (FLAG_CORRUPT / FLAG_DUPLICATE / FLAG_IMMEDIATE bits); returns the count. Counts
    ``DL_DELIVERED`` and ``DL_REORDERED`` (seq lower than the highest seq popped before).
    """
    n = 0
    if max_n > out_seq.shape[0]:
        max_n = out_seq.shape[0]
    cap = dl.release.shape[0]
    w = dl.payload.shape[1]
    meta = dl.meta
    while n < max_n and meta[DLM_COUNT] > 0:
        top, from_ring = _head(dl)
        if dl.release[top] > t_now:
            break
        s = dl.seq[top]
        out_seq[n] = s
        out_release[n] = dl.release[top]
        out_flags[n] = dl.flags[top]
        for j in range(w):
            out_payload[n, j] = dl.payload[top, j]
        if from_ring:
            meta[DLM_RING_HEAD] = _wrap(meta[DLM_RING_HEAD] + 1, cap)
            meta[DLM_RING_N] -= 1
        else:
            hn = meta[DLM_HEAP_N] - 1
            meta[DLM_HEAP_N] = hn
            dl.heap[0] = dl.heap[hn]
            _sift_down(dl, 0, hn)
        cnt = meta[DLM_COUNT] - 1
        meta[DLM_COUNT] = cnt
        dl.free[cap - cnt - 1] = top
        dl.release[top] = np.inf
        dl.counters[DL_DELIVERED] += 1
        if meta[DLM_HAS_MAXSEQ] != 0:
            if s < meta[DLM_MAXSEQ]:
                dl.counters[DL_REORDERED] += 1
            else:
                meta[DLM_MAXSEQ] = s
        else:
            meta[DLM_HAS_MAXSEQ] = 1
            meta[DLM_MAXSEQ] = s
        n += 1
    return n


@njit(_nrt=False)
def delay_line_next_release(dl):
    """Release time of the earliest queued copy [s]; inf when empty (the link's sleep target)."""
    if dl.meta[DLM_COUNT] == 0:
        return np.inf
    top, _ = _head(dl)
    return dl.release[top]


@njit(_nrt=False)
def delay_line_len(dl):
    """Copies currently queued."""
    return dl.meta[DLM_COUNT]


def planned_rows(dl: DelayLine, duplicated_before: int) -> int:
    """Rows of ``dl.plan`` that the last :func:`delay_line_push` planned (2 when it made a
    duplicate, else 1), given ``dl.counters[DL_DUPLICATED]`` read just before the push.
    Rows flagged FLAG_LOST / FLAG_OVERFLOW were not enqueued."""
    return 2 if dl.counters[DL_DUPLICATED] != duplicated_before else 1


def counters_dict(dl: DelayLine) -> dict:
    """The DL_* counters by name (plus ``in_queue``), for reports and JSON."""
    d = {name: int(dl.counters[i]) for i, name in enumerate(DL_NAMES)}
    d["in_queue"] = int(dl.meta[DLM_COUNT])
    return d
