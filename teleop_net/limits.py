"""Bounds on user input that come from the loop and from memory, checked once at the edge
(flag and site parsing), each failing with one :class:`~teleop_net.errors.InputError` line.

- duration: at least one control period (``DT``: the run is ticks of 1 ms) and at most the
  ticks whose recording fits in half this machine's physical memory
  (``RECORD_BYTES_PER_TICK``: both sides' recording rows and the two delays, float64; the
  other half for the metrics' temporaries and the rest);
- seed: 0 .. 2**63 - 1 (the delay lines' generators take an unsigned 64-bit seed; sites
  already required this range);
- netem times (delay, jitter): at most ``MAX_NETEM_TIME_S`` (a delay line holds every packet
  sent during its delay: 1 h at 1 kHz is 4.5 million slots, ~0.7 GB per direction; the
  longest one-way delay of teleoperation in the solar system's inner planets, Earth-Mars,
  is 22 min).
"""

from __future__ import annotations

import math
import os

from .errors import InputError
from .kernels.layout import REC_WIDTH

DT = 1e-3  # s: the seed's 1 kHz control loop (one tick)
RECORD_BYTES_PER_TICK = 8 * (2 * REC_WIDTH + 2)   # master and slave rows, two delays
SEED_MAX = 2**63 - 1
MAX_NETEM_TIME_S = 3600.0


def physical_memory_bytes() -> int:
    """This machine's physical memory (16 GiB when the OS does not say)."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 16 * 2**30


def max_ticks() -> int:
    """The most ticks whose recording fits in half the physical memory."""
    return physical_memory_bytes() // 2 // RECORD_BYTES_PER_TICK


def check_duration(d, where: str = "--duration", what: str | None = None) -> float:
    """``d`` (seconds) as a float, or InputError: finite, >= one tick, recording fits."""
    what = what if what is not None else str(d)
    if isinstance(d, bool) or not isinstance(d, (int, float)):
        raise InputError(where, what, "is not a number of seconds")
    try:
        d = float(d)
    except OverflowError:
        d = math.inf
    if not (math.isfinite(d) and d > 0):
        raise InputError(where, what, "must be a positive number of seconds")
    if d < DT:
        raise InputError(where, what, f"must be at least one control period ({DT * 1e3:g} ms)")
    n, cap = round(d / DT), max_ticks()
    if n > cap:
        mem = physical_memory_bytes()
        raise InputError(where, what, f"{n} ticks would need {_bytes(n * RECORD_BYTES_PER_TICK)} of "
                                      f"recording ({RECORD_BYTES_PER_TICK} B per tick); half this machine's "
                                      f"memory ({_bytes(mem)}) holds at most {cap} ticks "
                                      f"({cap * DT:.0f} s)")
    return d


def check_seed(s, where: str = "--seed") -> int:
    """``s`` as an int in 0 .. 2**63 - 1, or InputError."""
    if isinstance(s, bool) or not isinstance(s, int):
        raise InputError(where, str(s), "expected an integer")
    if not 0 <= s <= SEED_MAX:
        raise InputError(where, str(s), f"is outside 0..{SEED_MAX} (2**63 - 1)")
    return s


def _bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"):
        if n < 1024 or unit == "EiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} EiB"
