"""Run folders: per-role recordings in an open format, config and metrics as JSON.

A run folder (``teleop-net sim --out DIR`` or ``runs/<id>/`` of ``teleop-net run``) holds

* ``master.npy``, ``slave.npy``: one row per 1 kHz tick, a numpy structured array whose
  fields are :data:`teleop_net.kernels.layout.REC_COLUMNS` (float64). One line loads it:
  ``rec = numpy.load("DIR/slave.npy"); rec["q0"]``.
* ``delays.npy``: structured array with fields ``t``, ``T1``, ``T2`` [s].
* ``config.json``: what produced the run; ``metrics.json``: the metrics (docs/metrics.md).
* ``meta.json``: ``{"schema": SCHEMA_VERSION, "kind": "sim" | "run", ...}``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..kernels.layout import REC_COLUMNS, REC_WIDTH

SCHEMA_VERSION = 1
REC_DTYPE = np.dtype([(name, "<f8") for name in REC_COLUMNS])
DELAY_DTYPE = np.dtype([("t", "<f8"), ("T1", "<f8"), ("T2", "<f8")])
# ``link.npy`` of a run folder: one row per packet the link saw (docs/recordings.md)
LINK_LOG_DTYPE = np.dtype([
    ("dir", "<i1"), ("seq", "<i8"), ("t_arrival", "<f8"), ("t_due", "<f8"),
    ("t_sent", "<f8"), ("flags", "<i8"),
])


def as_structured(rec: np.ndarray) -> np.ndarray:
    """(n, REC_WIDTH) float64 -> structured array with named fields (a copy)."""
    rec = np.ascontiguousarray(rec, dtype=np.float64)
    assert rec.ndim == 2 and rec.shape[1] == REC_WIDTH
    return rec.view(REC_DTYPE).reshape(-1).copy()


def structured_view(rec: np.ndarray) -> np.ndarray:
    """(n, REC_WIDTH) C-contiguous float64 -> the same memory as a structured array (no
    copy: what a chunk writer saves while the loop fills later rows)."""
    assert rec.dtype == np.float64 and rec.ndim == 2 and rec.shape[1] == REC_WIDTH
    assert rec.flags.c_contiguous
    return rec.view(REC_DTYPE).reshape(-1)


def as_plain(rec: np.ndarray) -> np.ndarray:
    """Structured recording -> (n, REC_WIDTH) float64 view."""
    return np.ascontiguousarray(rec).view(np.float64).reshape(len(rec), REC_WIDTH)


def write_run(out_dir, kind: str, config: dict, metrics: dict, recordings: dict,
              delays: np.ndarray | None = None, dt: float = 1e-3) -> Path:
    """Write a run folder. ``recordings`` maps role -> (n, REC_WIDTH) array."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for role, rec in recordings.items():
        np.save(out / f"{role}.npy", as_structured(rec))
    if delays is not None:
        np.save(out / "delays.npy", delays_structured(delays, dt))
    for name, text in run_texts(kind, config, metrics).items():
        (out / f"{name}.json").write_text(text)
    return out


def delays_structured(delays: np.ndarray, dt: float) -> np.ndarray:
    """(n, 2) T1, T2 per tick -> the structured ``delays.npy`` array (t = k dt)."""
    d = np.zeros(len(delays), dtype=DELAY_DTYPE)
    d["t"] = np.arange(len(delays)) * dt
    d["T1"], d["T2"] = delays[:, 0], delays[:, 1]
    return d


def run_texts(kind: str, config: dict, metrics: dict) -> dict[str, str]:
    """The text of a run folder's ``config.json``, ``metrics.json`` and ``meta.json``."""
    return {"config": json.dumps(config, indent=2, default=str) + "\n",
            "metrics": json.dumps(metrics, indent=2, default=json_default) + "\n",
            "meta": json.dumps({"schema": SCHEMA_VERSION, "kind": kind,
                                "columns": list(REC_COLUMNS)}, indent=2) + "\n"}


def json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def read_run(run_dir) -> dict:
    """Load a run folder (recordings as structured arrays). Raises InputError."""
    d = Path(run_dir)
    if not d.is_dir():
        raise InputError(str(d), "run folder", "does not exist or is not a folder")
    meta_p = d / "meta.json"
    try:
        meta = json.loads(meta_p.read_text())
    except FileNotFoundError:
        raise InputError(str(meta_p), "meta.json", "missing: not a teleop-net run folder") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise InputError(str(meta_p), "meta.json", f"corrupt ({err})") from None
    if meta.get("schema") != SCHEMA_VERSION:
        raise InputError(str(meta_p), "schema",
                         f"recording schema {meta.get('schema')!r}, this teleop-net reads {SCHEMA_VERSION}")
    out = {"meta": meta, "dir": d}
    for role in ("master", "slave"):
        p = d / f"{role}.npy"
        try:
            rec = np.load(p, allow_pickle=False)
        except FileNotFoundError:
            raise InputError(str(p), role, "recording missing") from None
        except (ValueError, OSError, EOFError) as err:
            raise InputError(str(p), role, f"corrupt recording ({err})") from None
        if rec.dtype != REC_DTYPE:
            raise InputError(str(p), "dtype", "columns differ from this schema version")
        out[role] = rec
    p = d / "delays.npy"
    out["delays"] = np.load(p, allow_pickle=False) if p.exists() else None
    for name in ("config", "metrics"):
        p = d / f"{name}.json"
        try:
            out[name] = json.loads(p.read_text()) if p.exists() else {}
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise InputError(str(p), name, f"corrupt ({err})") from None
    return out


def export_csv(run_dir, out_dir=None) -> list[Path]:
    """Write ``master.csv``, ``slave.csv`` (and ``delays.csv``) of a run folder: one header
    line with the column names, one row per tick. Returns the files written."""
    run = read_run(run_dir)
    out = Path(out_dir) if out_dir is not None else Path(run_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name in ("master", "slave", "delays"):
        rec = run.get(name)
        if rec is None:
            continue
        p = out / f"{name}.csv"
        plain = np.ascontiguousarray(rec).view(np.float64).reshape(len(rec), len(rec.dtype.names))
        np.savetxt(p, plain, delimiter=",", header=",".join(rec.dtype.names), comments="",
                   fmt="%.17g")
        written.append(p)
    return written
