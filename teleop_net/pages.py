"""Large output arrays with their pages mapped up front, in 4 KiB pages.

A fresh ``np.empty`` of many MB is mapped lazily: each page faults on its first write,
inside the kernel that fills it. :func:`mapped` maps them at once instead
(``madvise(MADV_POPULATE_WRITE)``, Linux >= 5.14: the kernel faults the range in without
writing it, so there is no extra pass over the memory), and opts the range out of
transparent huge pages (``MADV_NOHUGEPAGE``; numpy asks for them on arrays >= 4 MB).

Why 4 KiB pages: on the 2-vCPU KVM/Firecracker machine of BENCHMARKS.md, mapping the
simulator's two 137 MB recordings took 0.16-1.4 s in huge pages (0.04 s on a fresh VM)
against 0.09-0.12 s in 4 KiB pages, side by side in fresh processes: the huge pages come
from free 2 MB blocks, which such a VM has often handed back to its host. The kernels'
writes are sequential, so the extra TLB misses of 4 KiB pages cost them nothing measurable.

Where ``madvise`` is missing (not Linux, an older kernel) the array is filled with zeros,
which maps its pages too.
"""

from __future__ import annotations

import mmap
import sys

import numpy as np

MADV_NOHUGEPAGE = 15
MADV_POPULATE_WRITE = 23
MIN_BYTES = 1 << 20  # smaller arrays: a plain np.empty (nothing to gain)

_madvise = None


def _libc_madvise():
    global _madvise
    if _madvise is None:
        _madvise = False
        if sys.platform.startswith("linux"):
            try:
                import ctypes
                libc = ctypes.CDLL(None, use_errno=True)
                f = libc.madvise
                f.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
                f.restype = ctypes.c_int
                _madvise = f
            except (OSError, AttributeError):
                pass
    return _madvise


def populate(a: np.ndarray, huge: bool = False) -> bool:
    """Map the pages of ``a`` now (4 KiB pages unless ``huge``); False if the system
    cannot, and then nothing was done."""
    f = _libc_madvise()
    if not f or a.nbytes == 0:
        return False
    start = a.ctypes.data & ~(mmap.PAGESIZE - 1)
    length = a.ctypes.data + a.nbytes - start
    if not huge:
        f(start, length, MADV_NOHUGEPAGE)  # advisory: a failure changes nothing
    return f(start, length, MADV_POPULATE_WRITE) == 0


def mapped(shape, dtype=np.float64) -> np.ndarray:
    """``np.empty(shape, dtype)`` with its pages mapped (contents unspecified: the caller
    writes every element)."""
    a = np.empty(shape, dtype)
    if a.nbytes >= MIN_BYTES and not populate(a):
        a.fill(0)
    return a
