"""Recordings as MCAP files that Foxglove and PlotJuggler open directly.

A run folder (``teleop-net run``, ``teleop-net sim --out``) or a simulation still in memory
becomes one ``.mcap`` file (https://mcap.dev, written with the ``mcap`` package):

* one **channel per quantity group** and side (``/master/joints``, ``/slave/passivity``,
  ...; :data:`GROUPS`), plus ``/delays`` (T1, T2 of the profile at each tick) and, for a
  ``run`` folder with a link log, ``/link/m2s`` and ``/link/s2m`` (one message per packet
  that reached the link);
* **JSON messages** (message encoding ``json``) with a **JSON Schema** per group (schema
  encoding ``jsonschema``); every field is the ``.npy`` column of the same name, so
  ``/slave/joints.q0`` is ``numpy.load("slave.npy")["q0"]``;
* float64 values written as Python's shortest round-trip repr, so parsing the JSON gives
  the recorded double bit for bit; NaN and +-inf (JSON has no such numbers) are the strings
  ``"NaN"``, ``"Infinity"``, ``"-Infinity"`` (protobuf's JSON mapping), e.g. ``rx_age``
  before the first sample arrived;
* **log_time** from the tick: tick k is at ``k * dt`` after the profile's t = 0, in
  nanoseconds (k = round(t / dt) from the row's ``t``, so a gap in a crashed run's
  recording stays a gap); **publish_time** is when the tick actually ran, on the same
  time base: log_time plus that tick's lateness (``<role>.lateness_ns.npy``) in a ``run``
  folder, equal to log_time in a sim (lockstep: no lateness). Link packets: log_time =
  publish_time = the packet's arrival at the link (``t_arrival``, the link's clock from
  the same t = 0); message ``sequence`` is the tick (packets: their seq) modulo 2**32;
* messages in log-time order (rows of a link log that are not in arrival order, from a
  restarted link: sorted within their 1 s block), zstd-compressed chunks of 1 MiB with
  message indexes;
* metadata record ``teleop_net``: ``meta``, ``config``, ``metrics`` (the folder's JSON
  files as text), ``dt_s``, ``time_base``.

Speed: the values of a 1 s block are formatted by one ``orjson.dumps`` per block of
columns (C, shortest round-trip text) and the messages of a block are joined by one
``bytes.join``: no Python code runs per value. What remains per message is the ``mcap``
writer's own ``add_message`` (BENCHMARKS.md, "MCAP export").
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import orjson

from ..errors import InputError
from ..kernels.layout import REC_COLUMNS
from ..limits import DT
from .recording import REC_DTYPE, json_default, read_run

ROLES = ("master", "slave")
BLOCK_TICKS = 1000          # ticks formatted and ordered at a time (bounded memory)
CHUNK_BYTES = 1 << 20       # mcap chunk size before compression
TIME_BASE = ("log_time: ns from the profile's t = 0, tick k at k*dt; publish_time: when the "
             "tick ran (log_time + lateness) in a run, = log_time in a sim; link packets: "
             "arrival at the link")

# (group, title, columns); every REC_COLUMNS entry but "t" in exactly one group, and "t"
# (the tick's time [s]) in each message.
GROUPS = (
    ("joints", "joint positions q [rad] and velocities qd [rad/s]",
     ("q0", "q1", "q2", "qd0", "qd1", "qd2")),
    ("torque", "applied motor torque tau after saturation, true external torque text "
               "(tau_h on the master, tau_e on the slave) and its measurement test (tau*) [N m]",
     ("tau0", "tau1", "tau2", "text0", "text1", "text2", "test0", "test1", "test2")),
    ("remote", "the other side as held from its newest accepted sample: q (qr) [rad], "
               "tau* (tr) [N m], r as decoded (rr)",
     ("qr0", "qr1", "qr2", "tr0", "tr1", "tr2", "rr0", "rr1", "rr2")),
    ("control", "own r (6)/(7), total error e (18)/(19) [rad], PPC envelope A (27) [rad], "
                "PPC outputs (55)/(56) and fuzzy outputs f^ (57) [controller units]",
     ("r0", "r1", "r2", "e0", "e1", "e2", "A", "ppc0", "ppc1", "ppc2", "f0", "f1", "f2")),
    ("passivity", "channel observer before/after control and its gain, both channel "
                  "observers, side observer and gain, cumulative energies after control, "
                  "port power V I, power into/out of the channel store",
     ("P_chan", "P_chan_star", "G_chan", "P_chan_exact", "P_chan_paper", "P_side",
      "P_side_star", "G_side", "E_chan", "E_side", "VI", "chan_in", "chan_out")),
    ("status", "samples accepted this tick, newest accepted seq, its age [s]; saturated "
               "joints, envelope violations, safe state (1) this tick",
     ("n_rx", "rx_seq", "rx_age", "n_sat", "n_viol", "safe")),
)
DELAY_FIELDS = ("t", "T1", "T2")
LINK_FIELDS = ("dir", "seq", "t_arrival", "t_due", "t_sent", "flags")
LINK_INT_FIELDS = ("dir", "seq", "flags")
LINK_DIRS = ("m2s", "s2m")

_FIELD_DOC = {
    "t": "time of the tick from the profile's t = 0 [s]",
    "T1": "delay master -> slave at this tick [s]", "T2": "delay slave -> master [s]",
    "dir": "0: m2s, 1: s2m", "seq": "packet sequence number",
    "t_arrival": "arrival at the link [s, link clock from t = 0]",
    "t_due": "planned release [s] (NaN: lost)", "t_sent": "actual release [s] (NaN: lost)",
    "flags": "delay-line flags (teleop_net.kernels.delayline FLAG_*)",
}


def _check_groups() -> None:
    cols = [c for _, _, cs in GROUPS for c in cs]
    assert sorted(cols) == sorted(c for c in REC_COLUMNS if c != "t"), "GROUPS vs REC_COLUMNS"


_check_groups()


def group_schema(name: str, title: str, fields, int_fields=()) -> dict:
    """The JSON Schema of one group's messages (one plain ``type`` per field: Foxglove
    reads no unions; non-finite floats are the strings named in ``description``)."""
    props = {}
    for f in fields:
        doc = _FIELD_DOC.get(f, f"column {f} of the .npy recording (docs/recordings.md)")
        if f in int_fields:
            props[f] = {"type": "integer", "description": doc}
        else:
            props[f] = {"type": "number", "description": doc + '; NaN, +-inf: "NaN", '
                                                               '"Infinity", "-Infinity"'}
    return {"$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": f"teleop_net.{name}", "description": title, "type": "object",
            "properties": props, "required": list(fields), "additionalProperties": False}


# ---- formatting ---------------------------------------------------------------------------------

_NONFINITE = (b'"NaN"', b'"Infinity"', b'"-Infinity"')


def format_floats(values: np.ndarray) -> np.ndarray:
    """float64 values -> object array of their JSON texts (bytes): the shortest text that
    parses back to the same double (orjson's float formatting, in C: ~0.1 us per value
    against ~1 us for ``repr``), "-0.0" kept; NaN, +inf, -inf as the strings "NaN",
    "Infinity", "-Infinity"."""
    v = np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
    txt = np.empty(len(v), dtype=object)
    if len(v):
        txt[:] = orjson.dumps(v, option=orjson.OPT_SERIALIZE_NUMPY)[1:-1].split(b",")
        bad = ~np.isfinite(v)
        if bad.any():
            w = v[bad]
            txt[bad] = np.where(np.isnan(w), _NONFINITE[0],
                                np.where(w > 0, _NONFINITE[1], _NONFINITE[2]))
    return txt


class _Source:
    """One stream of rows (a side, the delays, a link direction) and its channel."""

    def __init__(self, topic, schema_name, fields, columns, log_ns, pub_ns, seq, int_fields=()):
        self.topic, self.schema_name, self.fields = topic, schema_name, fields
        self.columns = columns          # field -> 1-D array (all the same length)
        self.log_ns, self.pub_ns, self.seq = log_ns, pub_ns, seq
        self.int_fields = int_fields
        # running max of log_ns: where blocks are cut (_block_ranges)
        self.log_env = np.maximum.accumulate(log_ns) if len(log_ns) else log_ns
        self.channel_id = None
        self.count = 0


def _ticks(t: np.ndarray, dt: float) -> np.ndarray:
    return np.rint(np.asarray(t, dtype=np.float64) / dt).astype(np.int64)


def _side_sources(role: str, rec: np.ndarray, dt: float, lateness_ns=None) -> list[_Source]:
    dt_ns = int(round(dt * 1e9))
    tick = _ticks(rec["t"], dt)
    log_ns = np.maximum(tick, 0) * dt_ns
    pub_ns = log_ns.copy()
    if lateness_ns is not None and len(lateness_ns):
        late = np.asarray(lateness_ns, dtype=np.int64)
        ok = (tick >= 0) & (tick < len(late))
        pub_ns[ok] = np.maximum(log_ns[ok] + late[tick[ok]], 0)
    seq = tick & 0xFFFFFFFF
    out = []
    for name, _title, cols in GROUPS:
        fields = ("t",) + cols
        out.append(_Source(f"/{role}/{name}", name, fields, {f: rec[f] for f in fields},
                           log_ns, pub_ns, seq))
    return out


def _delay_source(delays: np.ndarray, dt: float) -> _Source:
    dt_ns = int(round(dt * 1e9))
    log_ns = np.maximum(_ticks(delays["t"], dt), 0) * dt_ns
    return _Source("/delays", "delays", DELAY_FIELDS, {f: delays[f] for f in DELAY_FIELDS},
                   log_ns, log_ns, (log_ns // dt_ns) & 0xFFFFFFFF)


def _link_sources(link: np.ndarray) -> list[_Source]:
    out = []
    for d, name in enumerate(LINK_DIRS):
        rows = link[link["dir"] == d]
        ta = np.nan_to_num(rows["t_arrival"].astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0)
        log_ns = np.maximum(np.rint(ta * 1e9), 0).astype(np.int64)
        out.append(_Source(f"/link/{name}", "link_packet", LINK_FIELDS,
                           {f: rows[f] for f in LINK_FIELDS}, log_ns, log_ns,
                           rows["seq"].astype(np.int64) & 0xFFFFFFFF, LINK_INT_FIELDS))
    return out


def _block_messages(parts, ranges):
    """Messages of one block: ``parts`` the sources, ``ranges`` their row slices.
    Returns (list of message bytes, channel ids, log_ns, pub_ns, seq) in log-time order."""
    floats = []                     # every float column slice, formatted together below
    for src, (a, b) in zip(parts, ranges):
        if b <= a:
            continue
        for f in src.fields:
            if f not in src.int_fields:
                floats.append(np.asarray(src.columns[f][a:b], dtype=np.float64))
    texts = format_floats(np.concatenate(floats)) if floats else np.empty(0, dtype=object)
    pieces_all, cids, logs, pubs, seqs = [], [], [], [], []
    off = 0
    for src, (a, b) in zip(parts, ranges):
        n = b - a
        if n <= 0:
            continue
        k = len(src.fields)
        pieces = np.empty((n, 2 * k + 1), dtype=object)
        for j, f in enumerate(src.fields):
            pieces[:, 2 * j] = (("{" if j == 0 else ",") + json.dumps(f) + ":").encode()
            if f in src.int_fields:
                ints = orjson.dumps(src.columns[f][a:b].astype(np.int64),
                                    option=orjson.OPT_SERIALIZE_NUMPY)
                pieces[:, 2 * j + 1] = ints[1:-1].split(b",")
            else:
                pieces[:, 2 * j + 1] = texts[off:off + n]
                off += n
        pieces[:, 2 * k] = b"}\n"
        pieces_all.append(pieces.reshape(-1))
        cids.append(np.full(n, src.channel_id, dtype=np.int64))
        logs.append(src.log_ns[a:b])
        pubs.append(src.pub_ns[a:b])
        seqs.append(src.seq[a:b])
        src.count += n
    if not pieces_all:
        return [], [], [], [], []
    msgs = b"".join(np.concatenate(pieces_all).tolist()).split(b"\n")[:-1]
    cid, log, pub, seq = (np.concatenate(x) for x in (cids, logs, pubs, seqs))
    order = np.argsort(log, kind="stable")
    msgs = [msgs[i] for i in order.tolist()]
    return msgs, cid[order].tolist(), log[order].tolist(), pub[order].tolist(), seq[order].tolist()


def _block_ranges(src: _Source, lo_ns: int, hi_ns: int | None) -> tuple[int, int]:
    """Rows of ``src`` with log time in [lo_ns, hi_ns), cut by the running max of the log
    times (so each row of a link log not in arrival order lands in exactly one block);
    hi None: to the end."""
    env = src.log_env
    a = int(np.searchsorted(env, lo_ns, side="left"))
    b = len(env) if hi_ns is None else int(np.searchsorted(env, hi_ns, side="left"))
    return a, b


def write_mcap(path, recordings: dict, delays=None, *, link=None, lateness: dict | None = None,
               dt: float = DT, meta: dict | None = None, config: dict | None = None,
               metrics: dict | None = None, block_ticks: int = BLOCK_TICKS,
               compression: str = "zstd") -> dict:
    """Write ``recordings`` (role -> structured REC_DTYPE array or (n, REC_WIDTH) float64)
    as an MCAP file at ``path`` (atomically: a temporary file renamed). Returns a summary:
    ``path``, ``bytes``, ``messages``, ``channels`` (topic -> messages), ``t_end_s`` (the
    last log time [s]), ``compression``.

    Parameters
    ----------
    delays : structured (t, T1, T2) array, optional
    link : ``link.npy`` rows (``teleop_net.observe.recording.LINK_LOG_DTYPE``), optional
    lateness : role -> per-tick lateness [ns] (``<role>.lateness_ns.npy``), optional
    dt : the tick [s]
    meta, config, metrics : written as text into the ``teleop_net`` metadata record
    """
    from mcap.writer import CompressionType, Writer

    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE}[compression]
    sources: list[_Source] = []
    for role in ROLES:
        rec = recordings.get(role)
        if rec is None:
            continue
        if rec.dtype != REC_DTYPE:
            rec = np.ascontiguousarray(rec, dtype=np.float64).view(REC_DTYPE).reshape(-1)
        sources += _side_sources(role, rec, dt, (lateness or {}).get(role))
    if delays is not None and len(delays):
        sources.append(_delay_source(delays, dt))
    if link is not None and len(link):
        sources += _link_sources(link)
    out = Path(path)
    if out.is_dir():
        raise InputError(str(out), "mcap output", "is a folder: give a file path")
    tmp = out.with_name(out.name + ".tmp")
    dt_ns = int(round(dt * 1e9))
    last_ns = max((int(s.log_ns.max()) for s in sources if len(s.log_ns)), default=0)
    n_blocks = last_ns // (block_ticks * dt_ns) + 1
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as fh:
            w = Writer(fh, chunk_size=CHUNK_BYTES, compression=comp)
            w.start(profile="", library="teleop-net (mcap python)")
            schema_ids = {}
            for src in sources:
                if src.schema_name not in schema_ids:
                    if src.schema_name == "delays":
                        sch = group_schema("delays", "delays of the profile at each tick [s]",
                                           DELAY_FIELDS)
                    elif src.schema_name == "link_packet":
                        sch = group_schema("link_packet", "one packet that reached the link "
                                           "(a row of link.npy)", LINK_FIELDS, LINK_INT_FIELDS)
                    else:
                        title, cols = next((t, c) for g, t, c in GROUPS if g == src.schema_name)
                        sch = group_schema(src.schema_name, title, ("t",) + cols)
                    schema_ids[src.schema_name] = w.register_schema(
                        f"teleop_net.{src.schema_name}", "jsonschema",
                        json.dumps(sch).encode())
                src.channel_id = w.register_channel(src.topic, "json", schema_ids[src.schema_name])
            md = {"dt_s": repr(float(dt)), "time_base": TIME_BASE}
            for k, v in (("meta", meta), ("config", config), ("metrics", metrics)):
                if v is not None:
                    md[k] = v if isinstance(v, str) else json.dumps(v, indent=2, default=json_default)
            w.add_metadata("teleop_net", md)
            add = w.add_message
            for blk in range(n_blocks):
                lo = blk * block_ticks * dt_ns
                hi = None if blk == n_blocks - 1 else (blk + 1) * block_ticks * dt_ns
                ranges = [_block_ranges(s, lo, hi) for s in sources]
                msgs, cid, log, pub, seq = _block_messages(sources, ranges)
                for data, c, lt, pt, sq in zip(msgs, cid, log, pub, seq):
                    add(c, lt, data, pt, sq)
            w.finish()
        os.replace(tmp, out)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise InputError(str(out), "mcap output", f"cannot write ({err.strerror or err})") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    chans = {s.topic: s.count for s in sources}
    return {"path": str(out), "bytes": out.stat().st_size, "messages": sum(chans.values()),
            "channels": chans, "t_end_s": round(last_ns * 1e-9, 9), "compression": compression}


# ---- run folders ---------------------------------------------------------------------------------

def default_mcap_path(run_dir) -> Path:
    return Path(run_dir) / "recording.mcap"


def _load_optional(p: Path, what: str):
    if not p.exists():
        return None
    try:
        return np.load(p, allow_pickle=False)
    except (ValueError, OSError, EOFError) as err:
        raise InputError(str(p), what, f"corrupt ({err})") from None


def export_run(run_dir, out=None) -> dict:
    """Convert a run folder (``run`` or ``sim --out``) to MCAP: ``out`` or
    ``RUN_DIR/recording.mcap``. Returns :func:`write_mcap`'s summary.

    Raises
    ------
    InputError
        Not a run folder, missing or corrupt recordings (``read_run``), a corrupt
        ``link.npy`` or lateness file, or an output path that cannot be written.
    """
    run = read_run(run_dir)
    d = Path(run["dir"])
    link = _load_optional(d / "link.npy", "link log")
    if link is not None:
        from .recording import LINK_LOG_DTYPE
        if link.dtype != LINK_LOG_DTYPE:
            raise InputError(str(d / "link.npy"), "dtype", "fields differ from this version's link log")
    lateness = {}
    for role in ROLES:
        lat = _load_optional(d / f"{role}.lateness_ns.npy", "lateness")
        if lat is not None:
            if lat.ndim != 1 or lat.dtype.kind not in "iu":
                raise InputError(str(d / f"{role}.lateness_ns.npy"), "lateness",
                                 "expected one integer per tick [ns]")
            lateness[role] = lat
    cfg = run.get("config") or {}
    dt = float(cfg.get("dt_s") or DT)
    if not (0.0 < dt < 1.0):
        raise InputError(str(d / "config.json"), "dt_s", f"{dt!r} is not a tick in seconds")
    path = Path(out) if out is not None else default_mcap_path(d)
    texts = {}
    for name in ("meta", "config", "metrics"):
        p = d / f"{name}.json"
        texts[name] = p.read_text() if p.exists() else None
    return write_mcap(path, {r: run[r] for r in ROLES}, run.get("delays"), link=link,
                      lateness=lateness, dt=dt, meta=texts["meta"], config=texts["config"],
                      metrics=texts["metrics"])
