"""The one JIT policy of the project.

Every kernel is compiled with :data:`njit` from here, so the choice is made once:

* ``cache=True``: compiled code is cached next to the sources (``__pycache__``), so the
  warm-up cost is paid once per machine, not once per process (see BENCHMARKS.md).
* ``nogil=True``: a real-time node may run telemetry in another thread.
* ``fastmath=False`` by default: exact IEEE semantics (no reassociation, no flush-to-zero).
  The link's delivery policy (:mod:`kernels.delayline`, inlined into the simulator's loop)
  must equal its plain-Python reference bit for bit, and does.
* :func:`helper` / :func:`model_helper`: the small functions the kernels call are compiled
  once each and inlined by LLVM (numba's ``forceinline``: the LLVM ``alwaysinline``
  attribute), not by numba at IR level (``inline="always"``), which copied and re-typed
  every callee at every call site: the first compile on a machine took ~2 min, now ~17 s
  (BENCHMARKS.md, "Cold compile"). The price is a few per cent of the lockstep tick.
* :func:`model_kernel`, the two per-tick model kernels (``plant_step``, ``side_tick``) and
  their helpers (:func:`model_helper`), add :data:`MODEL_FASTMATH`: fused multiply-add (one
  rounding instead of two), ``x / y`` as ``x * (1 / y)`` for a reused divisor, and no
  distinction of -0.0. Each changes a result by at most a few ulp (more accurate, for the
  FMA); no NaN/inf assumption (``nnan``/``ninf``) and no reassociation, so the NaN guards,
  the energy audit (closes to ~1e-15) and the passivity invariants hold as before
  (tests/test_sim.py, test_control_kernels.py). Measured: ~10 % of the lockstep tick.
* ``error_model="numpy"``: a division by zero gives inf/nan (which the kernels guard
  against explicitly) instead of raising from inside a 1 kHz tick.

* :func:`kernel` adds ``_nrt=False`` for the per-tick kernels: no reference counting of
  the arrays in the state namedtuples on every call (it cost more than the maths), and an
  accidental allocation becomes a compile error instead of a hidden cost in the 1 kHz path.

Cache location: numba's on-disk cache only checks the source file of the function itself,
so a kernel that inlines code from another module kept running stale code after that module
changed. The cache therefore lives in a folder named by a hash of every jitted source file
(``$TELEOP_NET_CACHE`` or ``~/.cache/teleop-net/numba/<hash>``): any edit starts a fresh one.
``teleop-net warm`` (:mod:`teleop_net.runtime.warm`) fills it up front.

``NUMBA_DISABLE_JIT=1`` turns every kernel into plain Python for coverage and debugging.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba


def jitted_sources() -> list[Path]:
    """The package's source files that define kernels (every file importing this module)."""
    pkg = Path(__file__).resolve().parent
    return [p for p in sorted(pkg.rglob("*.py")) if b"jit import" in p.read_bytes()]


def _cache_dir() -> str:
    pkg = Path(__file__).resolve().parent
    h = hashlib.sha256(numba.__version__.encode())
    for p in jitted_sources():
        h.update(p.relative_to(pkg).as_posix().encode())
        h.update(p.read_bytes())
    base = os.environ.get("TELEOP_NET_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "teleop-net", "numba")
    return os.path.join(base, h.hexdigest()[:16])


if not os.environ.get("NUMBA_CACHE_DIR"):
    numba.config.CACHE_DIR = _cache_dir()


def cache_dir() -> str:
    """Where the compiled kernels are cached."""
    return numba.config.CACHE_DIR


def _load_cached_without_refresh() -> None:
    """Load cached kernels without numba's context refresh.

    Before every cache look-up numba refreshes its target context: on the first one in a
    process that imports and installs every typing and lowering registry (numba.cpython,
    numba.np, typed containers, ...), ~0.1-0.25 s of a warm ``teleop-net sim``, though
    loading machine code from the cache needs none of it (it is for typing and lowering).
    Here a look-up only starts numba's runtime (NRT: its symbols must be defined before
    the cached code is linked); a cache miss compiles as before, and numba's compiler
    refreshes the contexts itself (``CompilerBase.__init__``). Any error in the short path
    falls back to numba's own. ``TELEOP_NET_NUMBA_REFRESH=1`` turns this off."""
    from numba.core import caching
    from numba.core.runtime import nrt
    orig = caching.Cache.load_overload
    if getattr(orig, "_teleop_net", False) or os.environ.get("TELEOP_NET_NUMBA_REFRESH"):
        return

    def load_overload(self, sig, target_context):
        try:
            nrt.rtsys.initialize(target_context)
            with self._guard_against_spurious_io_errors():
                return self._load_overload(sig, target_context)
        except Exception:
            return orig(self, sig, target_context)

    load_overload._teleop_net = True
    caching.Cache.load_overload = load_overload


_load_cached_without_refresh()

JIT_OPTIONS = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")
KERNEL_OPTIONS = dict(JIT_OPTIONS, _nrt=False)
MODEL_FASTMATH = frozenset({"contract", "arcp", "nsz"})


def njit(*args, **kwargs):
    """``numba.njit`` with the project's options (extra keyword arguments override)."""
    opts = dict(JIT_OPTIONS)
    opts.update(kwargs)
    if args and callable(args[0]):
        return numba.njit(**opts)(args[0])
    return numba.njit(*args, **opts)


def kernel(*args, **kwargs):
    """:func:`njit` for the allocation-free per-tick kernels (``_nrt=False``)."""
    opts = dict(KERNEL_OPTIONS)
    opts.update(kwargs)
    return njit(*args, **opts)


def model_kernel(*args, **kwargs):
    """:func:`kernel` with :data:`MODEL_FASTMATH` (``plant_step``, ``side_tick``)."""
    opts = dict(fastmath=set(MODEL_FASTMATH))
    opts.update(kwargs)
    return kernel(*args, **opts)


def helper(*args, **kwargs):
    """A small function called from kernels (exact IEEE, as :func:`kernel`).

    Compiled once as its own function and inlined by LLVM into its callers, not by numba at
    IR level (``inline="always"``): numba's IR inlining copies and re-types the callee at
    every call site, and nested it made the first compile ~2 min (BENCHMARKS.md)."""
    opts = dict(forceinline=True)
    opts.update(kwargs)
    return kernel(*args, **opts)


def model_helper(*args, **kwargs):
    """:func:`helper` with :data:`MODEL_FASTMATH`: the helpers of ``plant_step`` and
    ``side_tick`` keep the model kernels' flags once LLVM inlines them."""
    opts = dict(forceinline=True)
    opts.update(kwargs)
    return model_kernel(*args, **opts)
