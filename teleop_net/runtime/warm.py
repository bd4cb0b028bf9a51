"""Compile the kernels up front (``teleop-net warm``) and show compilation as it happens.

numba compiles a kernel the first time it is called and caches the machine code on disk
(:mod:`teleop_net.jit`), so only the first run on a machine (or after a kernel source
changes) pays for it. :class:`CompileProgress` turns that pause into a progress line on
stderr ("compiling kernels, first run on this machine: N of M"); it listens to numba's
compile events, which fire only on a cache miss, so a warm process prints nothing.

:func:`warm` runs each runtime's kernels once on throw-away data: the lockstep simulator,
the real-time node's tick and codec, and the link's delivery policy. Every command calls
the same dispatchers with the same argument types, so after it they all load from the
cache. ``./tn`` runs it on its first install, ``.ci/run`` before the tests, the
container build in its image, and ``teleop-net run`` before it starts the roles (three
processes compiling the same kernels at once would take longer than one).
"""

from __future__ import annotations

import importlib
import io
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

# what a progress line says; tests and scripts may grep for it
PROGRESS_PREFIX = "compiling kernels, first run on this machine"


def _jitted_modules() -> list[str]:
    """Names of the package's modules that define kernels (the files :mod:`jit` hashes)."""
    from .. import jit
    pkg = Path(__file__).resolve().parents[1]
    return [".".join(("teleop_net", *p.relative_to(pkg).with_suffix("").parts))
            for p in jit.jitted_sources() if p.name != "jit.py"]


def count_kernels() -> int:
    """Number of jitted functions (numba dispatchers) the package defines."""
    from numba.core.registry import CPUDispatcher
    seen = set()
    for name in _jitted_modules():
        mod = importlib.import_module(name)
        for v in vars(mod).values():
            if isinstance(v, CPUDispatcher) and v.py_func.__module__ == name:
                seen.add(id(v))
    return len(seen)


class CompileProgress:
    """Report numba compilations on ``stream`` while the block runs.

    On a terminal the line is rewritten in place; otherwise a line is written when the
    first compilation starts, then at most one every ``every_s`` seconds, and a last one
    when the block ends. Nothing is written when nothing compiles (a warm cache).
    """

    def __init__(self, stream=None, every_s: float = 5.0):
        self.stream = stream if stream is not None else sys.stderr
        self.every_s = every_s
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.done: set = set()
        self.names: set = set()   # module.qualname of every kernel compiled (all blocks)
        self.depth = 0
        self.total = None
        self.t0 = None
        self.last = 0.0
        self.lock = threading.Lock()
        self._listener = None
        self._outer = None
        self.t_last = 0.0
        self.reported = 0   # compiled and already reported by finish()
        self._base = 0

    # numba event listener protocol
    def _on_start(self, ev):
        with self.lock:
            self.depth += 1
            if self.t0 is None:
                self.t0 = time.monotonic()
                self._line(self._name(ev), force=True)

    def _on_end(self, ev):
        with self.lock:
            self.depth -= 1
            disp = (ev.data or {}).get("dispatcher")
            self.done.add(id(disp) if disp is not None else len(self.done))
            fn = getattr(disp, "py_func", None)
            if fn is not None:
                self.names.add(f"{fn.__module__}.{fn.__qualname__}")
            self.t_last = time.monotonic()
            self._line(self._name(ev))

    @staticmethod
    def _name(ev) -> str:
        disp = (ev.data or {}).get("dispatcher")
        return getattr(getattr(disp, "py_func", None), "__name__", "?")

    def _line(self, name: str, force: bool = False) -> None:
        now = time.monotonic()
        if self.total is None:
            self.total = count_kernels()
        n = len(self.done)
        text = f"{PROGRESS_PREFIX}: {n} of {max(self.total, n)} ({name})"
        if self.tty:
            self.stream.write("\r\033[K" + text)
            self.stream.flush()
        elif force or now - self.last >= self.every_s:
            self.stream.write(text + "\n")
            self.stream.flush()
            self.last = now

    _active = None  # the instance listening now: a nested one only counts through it

    def __enter__(self):
        from numba.core import event
        if CompileProgress._active is not None:
            self._outer = CompileProgress._active
            self._base = self._outer.reported + len(self._outer.done)
            return self
        self._outer = None
        CompileProgress._active = self

        outer = self

        class _L(event.Listener):
            def on_start(self, ev):
                outer._on_start(ev)

            def on_end(self, ev):
                outer._on_end(ev)

        self._listener = _L()
        event.register("numba:compile", self._listener)
        return self

    def __exit__(self, *exc):
        from numba.core import event
        if self._outer is not None:
            return False
        CompileProgress._active = None
        event.unregister("numba:compile", self._listener)
        self.finish()
        return False

    def finish(self) -> None:
        """Write the closing line now if anything compiled since the last one (the
        launcher, after its warm-up, before the run)."""
        target = self._outer or self
        with target.lock:
            if target.t0 is None or target.depth:
                return
            from .. import jit
            if target.tty:
                target.stream.write("\r\033[K")
            target.stream.write(f"compiled {len(target.done)} kernels in "
                                f"{target.t_last - target.t0:.1f} s (cached in {jit.cache_dir()})\n")
            target.stream.flush()
            target.reported += len(target.done)
            target.done.clear()
            target.t0 = None

    @property
    def compiled(self) -> int:
        """Kernels compiled while this block ran."""
        target = self._outer or self
        return target.reported + len(target.done) - self._base


def _warm_sim() -> None:
    from ..model.experiment import make_experiment
    from ..sim import run_experiment
    from ..model.netem import parse_netem
    run_experiment(make_experiment("proposed", "constant_200ms", "contact", 0.01))
    # netem's random draws (jitter, loss, duplicate, corrupt, reorder) are their own kernels
    run_experiment(make_experiment("proposed", "constant_200ms", "free", 0.01, netem=parse_netem(
        "delay 5ms 1ms 25% distribution normal loss 1% duplicate 1% corrupt 1% reorder 1% "
        "rate 10mbit", where="warm")))


def _warm_node() -> None:
    from .node import warm_up
    from ..model.experiment import make_experiment
    exp = make_experiment("proposed", "constant_200ms", "contact", 0.01)
    warm_up(0, exp)
    warm_up(1, exp)


def _warm_link() -> None:
    from .link import warm_policy
    from ..model.profiles import load_profile
    warm_policy(load_profile("constant_200ms"), None, 0)


def _warm_metrics() -> None:
    import numpy as np
    from ..kernels.layout import REC_WIDTH
    from ..kernels.operator import SCENARIO_FREE
    from ..model.metrics import compute_metrics, operator_reference
    rec = np.zeros((64, REC_WIDTH))
    compute_metrics(rec, rec.copy(), np.full((64, 2), 0.2), 1e-3,
                    operator_reference(SCENARIO_FREE, 64, 1e-3))


# Two groups that share no kernel: the model's (simulator, node) and the rest. On a cold
# cache the second compiles in a helper process while this one compiles the first (the
# machine has 2 cores; the model group is the long one), then this process runs the
# second group too, loading what the helper cached (or compiling what it did not get to).
MODEL_STEPS = (("lockstep simulator", _warm_sim), ("real-time node", _warm_node))
OTHER_STEPS = (("metrics", _warm_metrics), ("link", _warm_link))
STEPS = MODEL_STEPS + OTHER_STEPS


def _cache_is_empty() -> bool:
    from .. import jit
    d = jit.cache_dir()
    return not os.path.isdir(d) or not any(n.endswith(".nbi") for n in os.listdir(d))


def _start_helper():
    """``python -m teleop_net.runtime.warm --other`` in the background (None if it cannot start)."""
    try:
        return subprocess.Popen([sys.executable, "-m", "teleop_net.runtime.warm", "--other"],
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                text=True)
    except OSError:
        return None


def warm(stream=None, jobs: int = 2) -> dict:
    """Compile (or load from the cache) every runtime's kernels; a summary dict. With
    ``jobs`` > 1 and an empty cache, the non-model kernels compile in a helper process."""
    t0 = time.monotonic()
    helper = _start_helper() if jobs > 1 and _cache_is_empty() else None
    helper_names: set = set()
    with CompileProgress(stream) as prog:
        for _name, step in MODEL_STEPS:
            step()
        if helper is not None:
            try:
                out, _ = helper.communicate(timeout=600)
                helper_names = set(json.loads(out or "{}").get("names", []))
            except (subprocess.TimeoutExpired, ValueError):
                helper.kill()
        for _name, step in OTHER_STEPS:
            step()
        mine = set((prog._outer or prog).names) if prog.compiled else set()
        prog.finish()
    from .. import jit
    return {"compiled": len(mine | helper_names), "compiled_by_helper": len(helper_names),
            "kernels": count_kernels(), "seconds": round(time.monotonic() - t0, 3),
            "cache_dir": jit.cache_dir()}


def _helper_main() -> int:
    """The helper process: compile :data:`OTHER_STEPS`; print how many compiled."""
    with CompileProgress(io.StringIO()) as prog:
        for _name, step in OTHER_STEPS:
            step()
        names = sorted(prog.names)
    print(json.dumps({"compiled": len(names), "names": names}))
    return 0


if __name__ == "__main__":
    if sys.argv[1:] == ["--other"]:
        sys.exit(_helper_main())
    sys.exit(2)
