"""Chunked recordings: a role writes its rows in fixed-size chunk files as it runs, so a
killed role loses at most the chunk in progress (``CHUNK_TICKS`` ticks = 1 s at 1 kHz).

Chunks are written by a background thread (the 1 kHz loop only hands over an index). A
role's chunk is saved from a view of its rows (no copy: ``np.save`` then writes them with
the GIL released), and the thread can run at a low SCHED_FIFO priority
(``fifo_priority``): a writer holding the GIL while ordinary threads (zenoh's, a dashboard)
kept it off the CPU held the 1 kHz loop up too, right after each chunk boundary.
``merge_chunks`` joins them into the role's ``<role>.npy`` (structured, see
:mod:`teleop_net.observe.recording`), also after a crash. The link writes its per-packet log the same
way (``link-g<generation>-<dir>-<i>.npy``, see :mod:`teleop_net.runtime.link`).
"""

from __future__ import annotations

import os
import queue
import threading
from pathlib import Path

import numpy as np

from ..observe.recording import REC_DTYPE, structured_view

CHUNK_TICKS = 1000


class ChunkWriter:
    """Writes rows ``[i*CHUNK_TICKS, (i+1)*CHUNK_TICKS)`` of ``buf`` to
    ``dir/chunks/<role>-<i:06d>.npy`` when told that chunk is complete."""

    def __init__(self, out_dir: Path, role: str, buf: np.ndarray, chunk: int = CHUNK_TICKS,
                 convert=structured_view, fifo_priority: int | None = None):
        self.dir = Path(out_dir) / "chunks"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.role, self.buf, self.chunk = role, buf, chunk
        self.convert = convert
        self.fifo_priority = fifo_priority
        self.q: queue.SimpleQueue = queue.SimpleQueue()
        self.written = 0
        self.thread = threading.Thread(target=self._run, name=f"{role}-chunks", daemon=True)
        self.thread.start()

    def submit(self, start: int, stop: int, index: int | None = None) -> None:
        """Called from the loop: rows [start, stop) are final (chunk number ``index``,
        default ``start // chunk``)."""
        self.q.put((start, stop, start // self.chunk if index is None else index))

    def _run(self) -> None:
        if self.fifo_priority:
            try:   # this thread only (Linux: pid 0 is the calling thread)
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.fifo_priority))
            except (AttributeError, PermissionError, OSError):
                pass
        while True:
            item = self.q.get()
            if item is None:
                return
            start, stop, idx = item
            tmp = self.dir / f".{self.role}-{idx:06d}.tmp.npy"
            np.save(tmp, self.convert(self.buf[start:stop]))
            tmp.replace(self.dir / f"{self.role}-{idx:06d}.npy")   # atomic: no half chunks
            self.written = stop

    def close(self) -> None:
        self.q.put(None)
        self.thread.join(timeout=10)


def merge_chunks(out_dir: Path, role: str, dtype=REC_DTYPE) -> np.ndarray | None:
    """Concatenate a role's chunk files in order (gaps are not filled) into ``<role>.npy``.

    For the link (``role="link"``, ``dtype=LINK_LOG_DTYPE``) the files are
    ``link-g<generation>-<i>.npy``: a link restarted mid-run (``teleop-net link --join``)
    is the next generation, so the merged log is in order of arrival time."""
    d = Path(out_dir) / "chunks"
    parts = sorted(d.glob(f"{role}-*.npy"))
    if not parts:
        return None
    rec = np.concatenate([np.load(p, allow_pickle=False) for p in parts]).astype(dtype)
    np.save(Path(out_dir) / f"{role}.npy", rec)
    return rec
