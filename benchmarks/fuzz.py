"""Hostile-input fuzzing benchmark (issue 5, part 2): the fuzz targets of
``tests/test_fuzz.py`` run for longer, plus a fast mutation fuzzer of the decoder and,
when ``atheris`` is installed, a coverage-guided (libFuzzer) run of the decoder.

Run from the repo root::

    .venv/bin/python -m benchmarks.fuzz [--seconds 60] [--cases N] [--atheris-seconds 20]
                                         [--targets site_text,netem,...]
    .venv/bin/python -m benchmarks.fuzz --targets passivity --seconds 600

``passivity`` (asked for by name) explores the passivity property of ``tests/test_sim.py``
(what each controller's design guarantees) on cases longer and freer than CI affords.

``--seconds`` is the total budget of the hypothesis targets (shared equally); ``--cases N``
instead runs N cases per target. Each case is checked like the tests do (accepted, or
rejected with ``InputError`` (one line naming the source) / ``DecodeError`` (a known
reason), within the per-case time bound); anything else is an *escape*, counted with its
first sample (must be 0). Prints a markdown table and one line ``FUZZ_JSON {...}``.
"""

from __future__ import annotations

import argparse
import collections
import importlib.util
import json
import os
import platform
import random
import subprocess
import sys
import tempfile
import time
import traceback
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _load_tests():
    spec = importlib.util.spec_from_file_location("_fuzz_targets", ROOT / "tests" / "test_fuzz.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _load_sim_tests():
    sys.path.insert(0, str(ROOT / "tests"))
    spec = importlib.util.spec_from_file_location("_sim_targets", ROOT / "tests" / "test_sim.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def passivity_target(F):
    """The passivity property of ``tests/test_sim.py`` on longer, freer cases than the test
    affords in CI: any controller, loss, order, scenario, 3-30 s, up to 60 knots."""
    S = _load_sim_tests()
    st = F.st
    case = st.tuples(
        st.sampled_from(S.PASSIVITY_CTRLS), st.sampled_from([0.0, 0.01, 0.05, 0.3, 0.6]),
        st.sampled_from(["fifo", "reorder"]),
        st.lists(st.tuples(st.floats(0.02, 2.0), st.floats(0.0, 2.0), st.floats(0.0, 2.0)),
                 min_size=3, max_size=60),
        st.sampled_from([3.0, 10.0, 20.0, 30.0]), st.sampled_from(["free", "contact"]),
        st.integers(0, 2**31))
    return case, lambda c: S.check_passivity(*c)


def targets(F) -> dict:
    """name -> (hypothesis strategy, checker), the tests' own (``passivity`` is built on
    demand: it loads the simulator)."""
    stream = F.DecodeStream(own_role=F.ROLE_SLAVE)
    return {
        "site_text": (F.site_text_st(), F.check_site_text),
        "site_file": (F.site_bytes_st(), F.check_site_file),
        "profile_file": (F.profile_bytes_st(), F.check_profile_file),
        "profile_spec": (F.profile_spec_st(), F.check_profile_spec),
        "netem": (F.netem_st(), F.check_netem),
        "decode": (F.hostile_packet_st() | F.st.binary(max_size=F.SAMPLE_BYTES + 4),
                   lambda b: F.check_decode(b, stream)),
    }


class Result:
    def __init__(self, name: str):
        self.name = name
        self.cases = 0
        self.seconds = 0.0
        self.outcomes: collections.Counter = collections.Counter()
        self.escapes = 0
        self.first_escape = ""
        self.extra: dict = {}

    def run_one(self, check, x) -> None:
        self.cases += 1
        try:
            self.outcomes[check(x)] += 1
        except Exception as e:  # noqa: BLE001: an escape (or a failed invariant): count it
            self.escapes += 1
            if not self.first_escape:
                self.first_escape = (f"{type(e).__name__}: {str(e)[:200]} on {repr(x)[:200]}\n"
                                     + "".join(traceback.format_exc(limit=-3)))

    def as_dict(self) -> dict:
        acc = self.outcomes.get("accepted", 0)
        rej = {k.split(":", 1)[1]: v for k, v in self.outcomes.items() if k != "accepted"}
        return {"target": self.name, "cases": self.cases, "seconds": round(self.seconds, 2),
                "cases_per_s": round(self.cases / self.seconds, 1) if self.seconds else 0.0,
                "accepted": acc, "rejected": sum(rej.values()),
                "rejected_by_reason": dict(sorted(rej.items(), key=lambda kv: -kv[1])),
                "escapes": self.escapes, "first_escape": self.first_escape, **self.extra}


def run_hypothesis(F, name, strategy, check, seconds: float | None, cases: int | None) -> Result:
    """Chunks of 250 fresh random examples (no database, no shrinking of passes) until the
    time or case budget is spent."""
    from hypothesis import given, settings
    res = Result(name)

    @settings(max_examples=250, **F.FUZZ)
    @given(strategy)
    def chunk(x):
        res.run_one(check, x)

    t0 = time.perf_counter()
    while True:
        n0 = res.cases
        chunk()
        res.seconds = time.perf_counter() - t0
        if (cases is not None and res.cases >= cases) or (seconds is not None and res.seconds >= seconds):
            break
        if res.cases == n0:
            break
    return res


def _mutate(rng: random.Random, seed: bytes) -> bytes:
    b = bytearray(seed)
    for _ in range(rng.choice((1, 1, 1, 2, 3, 8))):
        op = rng.randrange(6)
        i = rng.randrange(len(b) + 1) if b else 0
        if op == 0 and b:
            b[i % len(b)] ^= 1 << rng.randrange(8)           # bit flip
        elif op == 1 and b:
            b[i % len(b)] = rng.randrange(256)               # byte set
        elif op == 2:
            del b[i:i + rng.randrange(1, 16)]                # delete a run
        elif op == 3:
            b[i:i] = rng.randbytes(rng.randrange(1, 16))     # insert random bytes
        elif op == 4:
            b[i:i] = bytes([rng.choice((0x00, 0x7F, 0x80, 0xC4, 0xCE, 0xCF, 0xDC, 0xDD, 0xFF))])
        else:
            j = rng.randrange(len(b) + 1)
            b = b[:min(i, j)] + b[max(i, j):] if rng.random() < 0.5 else b + b[i:j]  # cut / splice
    return bytes(b)


def run_mutation_decode(F, seconds: float | None, cases: int | None, seed: int = 1) -> Result:
    """Random mutations of valid packets (both roles, the canonical and a slow-path
    encoding) through the slave's receive path; valid packets interleaved, 1 in 8."""
    import msgpack
    import zlib
    rng = random.Random(seed)
    res = Result("decode_mutation")
    stream = F.DecodeStream(own_role=F.ROLE_SLAVE)
    row = F._row(5, 77)
    valid = F.encode_sample(row, F.ROLE_MASTER)
    p = row.tobytes()
    seeds = [valid, F.encode_sample(row, F.ROLE_SLAVE),
             msgpack.packb([1, 1, 0, p, zlib.crc32(p)]),
             F.codec.encode_telemetry({"role": "slave", "t": 1.0, "x": [1.0, 2.0]}),
             F.codec.encode_control({"cmd": "start", "run": "r1"})]
    n_valid = n_hostile = 0
    t0 = time.perf_counter()
    k = 0
    while True:
        for _ in range(1000):
            k += 1
            if k % 8 == 0:
                res.run_one(stream.feed, valid)
                n_valid += 1
                continue
            blob = _mutate(rng, rng.choice(seeds))
            if blob == valid:
                continue
            n_hostile += 1
            res.run_one(lambda b: F.check_decode(b, stream), blob)
        res.seconds = time.perf_counter() - t0
        if (cases is not None and res.cases >= cases) or (seconds is not None and res.seconds >= seconds):
            break
    # counters match: every packet counted once, accepted or under one reason
    acc = res.outcomes.get("accepted", 0)
    res.extra["counters_match"] = (stream.accepted == acc and acc >= n_valid
                                   and sum(stream.rejects.values()) == stream.counters.total
                                   == res.cases - acc - res.escapes)
    res.extra["valid_fed"] = n_valid
    res.extra["hostile_fed"] = n_hostile
    return res


# ---- atheris (coverage-guided) --------------------------------------------------------------

_ATHERIS_CHILD = r'''
import json, sys, time
import atheris
with atheris.instrument_imports():
    import numpy as np
    from teleop_net.net import codec
out_path, t_end = sys.argv[1], time.time() + float(sys.argv[2])
row = np.empty(14)
counts = {"cases": 0, "accepted": 0, "escapes": 0, "first_escape": "", "rejected_by_reason": {}}
def dump():
    with open(out_path, "w") as f:
        json.dump(counts, f)
def one(data):
    counts["cases"] += 1
    for fn in (lambda d: codec.decode_sample(d, row), codec.decode_telemetry, codec.decode_control,
               codec.peek_seq):
        try:
            fn(data)
            if fn is not codec.peek_seq:
                counts["accepted"] += 1
        except codec.DecodeError as e:
            r = counts["rejected_by_reason"]
            r[e.reason] = r.get(e.reason, 0) + 1
        except Exception as e:
            counts["escapes"] += 1
            counts["first_escape"] = counts["first_escape"] or f"{type(e).__name__}: {e} on {data[:64]!r}"
    if counts["cases"] % 5000 == 0 or time.time() > t_end:
        dump()
dump()
seed_dir = sys.argv[3]
atheris.Setup([sys.argv[0], f"-max_total_time={int(float(sys.argv[2]))}", "-max_len=600",
               "-print_final_stats=1", seed_dir], one)
atheris.Fuzz()
'''


def run_atheris(seconds: float) -> Result | None:
    try:
        import atheris  # noqa: F401
    except ImportError:
        return None
    import numpy as np
    from teleop_net.net import codec
    res = Result("decode_atheris")
    with tempfile.TemporaryDirectory() as d:
        seeds = Path(d) / "corpus"
        seeds.mkdir()
        r = np.arange(14, dtype=float)
        (seeds / "sample").write_bytes(codec.encode_sample(r, 0))
        (seeds / "telemetry").write_bytes(codec.encode_telemetry({"role": "slave", "t": 1.0}))
        (seeds / "control").write_bytes(codec.encode_control({"cmd": "start"}))
        script, out = Path(d) / "child.py", Path(d) / "counts.json"
        script.write_text(_ATHERIS_CHILD)
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, str(script), str(out), str(seconds), str(seeds)],
                           capture_output=True, text=True, cwd=ROOT, timeout=seconds + 120)
        res.seconds = time.perf_counter() - t0
        c = json.loads(out.read_text()) if out.is_file() else {}
    res.cases = c.get("cases", 0)
    res.escapes = c.get("escapes", 0) + (0 if p.returncode == 0 else 1)
    res.first_escape = c.get("first_escape", "") or ("" if p.returncode == 0 else p.stderr[-800:])
    res.outcomes["accepted"] = c.get("accepted", 0)
    for k, v in c.get("rejected_by_reason", {}).items():
        res.outcomes[f"rejected:{k}"] = v
    cov = [ln for ln in p.stderr.splitlines() if " cov: " in ln]
    if cov:
        last = cov[-1].split()
        res.extra["libfuzzer_cov"] = int(last[last.index("cov:") + 1])
        if "corp:" in last:
            res.extra["libfuzzer_corpus"] = last[last.index("corp:") + 1]
    res.extra["note"] = "4 decoders per input; rejections counted per decoder call"
    return res


# ---- report ---------------------------------------------------------------------------------

def machine() -> str:
    model = platform.processor() or "?"
    try:
        for ln in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines():
            if ln.startswith("Model name:"):
                model = ln.split(":", 1)[1].strip()
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}"


def table(rows: list[dict]) -> str:
    out = ["| target | cases | s | cases/s | accepted | rejected | top rejection reasons | escapes |",
           "|---|---:|---:|---:|---:|---:|---|---:|"]
    for r in rows:
        top = ", ".join(f"{k} {v}" for k, v in list(r["rejected_by_reason"].items())[:4])
        out.append(f"| {r['target']} | {r['cases']} | {r['seconds']:.1f} | {r['cases_per_s']:.0f} | "
                   f"{r['accepted']} | {r['rejected']} | {top} | {r['escapes']} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0,
                    help="total time for the hypothesis targets and the mutation fuzzer [s]")
    ap.add_argument("--cases", type=int, default=None, help="cases per target instead of a time")
    ap.add_argument("--atheris-seconds", type=float, default=20.0,
                    help="coverage-guided decoder run, if atheris is installed (0: skip)")
    ap.add_argument("--targets", default="", help="comma-separated subset of the targets "
                    "(also 'passivity': the long random exploration of tests/test_sim.py's "
                    "passivity property; not in the default set)")
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    F = _load_tests()
    tg = targets(F)
    names = [n for n in (a.targets.split(",") if a.targets else list(tg) + ["decode_mutation"])]
    per = None if a.cases else a.seconds / len(names)
    rows = []
    for n in names:
        if n == "decode_mutation":
            res = run_mutation_decode(F, per, a.cases)
        elif n == "passivity":
            res = run_hypothesis(F, n, *passivity_target(F), per, a.cases)
        else:
            res = run_hypothesis(F, n, *tg[n], per, a.cases)
        rows.append(res.as_dict())
        print(f"{n}: {res.cases} cases in {res.seconds:.1f} s, {res.escapes} escapes", file=sys.stderr)
    if a.atheris_seconds > 0 and not a.targets:
        res = run_atheris(a.atheris_seconds)
        if res is None:
            print("atheris not installed: coverage-guided run skipped", file=sys.stderr)
        else:
            rows.append(res.as_dict())
    total = sum(r["cases"] for r in rows)
    escapes = sum(r["escapes"] for r in rows)
    print(f"Machine: {machine()}\n")
    print(table(rows))
    print(f"\nTotal: {total} cases, {escapes} escapes.")
    for r in rows:
        if r["first_escape"]:
            print(f"\nFirst escape in {r['target']}:\n{r['first_escape']}")
    print("FUZZ_JSON " + json.dumps({"machine": machine(), "total_cases": total, "escapes": escapes,
                                     "targets": rows}))
    return 1 if escapes else 0


if __name__ == "__main__":
    raise SystemExit(main())
