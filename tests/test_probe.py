"""``teleop-net probe``: the estimator and the binning (fast), bad input and a missing peer
(fast processes), and a capture through a real ``teleop-net link`` replaying a known
asymmetric profile, which must come back within the runtime's 1 ms (slow)."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from teleop_net import config
from teleop_net.model.profiles import load_profile, profile_from_spec, write_profile
from teleop_net.net import codec
from teleop_net.runtime.probe import bin_medians, ntp_windows, one_host, raw_path_for, verdict

from proc_helpers import TN

TOL_MS = config.RealtimeConf().max_delay_error_p99_ms      # the runtime's fidelity bound, 1 ms


def _site(tmp_path, run_id="probe-test") -> Path:
    """The one-host site with its own run id and a fresh hub port (as `teleop-net run`)."""
    s = config.for_local_run(config.default_site(), run_id)
    path = tmp_path / "site.toml"
    path.write_text(config.site_to_toml(s))
    return path


def _probe(args, cwd, timeout=120):
    return subprocess.run([*TN, "probe", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


def _one_line_no_traceback(r):
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and not ln.startswith("[probe]")]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


# ---- fast: the estimator, the bins, the packets -------------------------------------------

def test_ntp_min_rtt_recovers_the_offset_and_is_biased_by_asymmetry():
    rng = np.random.default_rng(3)
    n, theta = 5000, 0.0123                       # the slave end's clock is 12.3 ms ahead
    t1 = np.sort(rng.uniform(0, 5, n))
    d_fwd = 0.004 + rng.exponential(0.002, n)     # queueing only ever adds to the minimum
    hold = rng.uniform(0, 1e-3, n)
    d_rev = 0.004 + rng.exponential(0.002, n)
    t2 = t1 + d_fwd + theta
    t3 = t2 + hold
    t4 = t3 - theta + d_rev
    t_w, th_w, de_w = ntp_windows(t1, t2, t3, t4, 1.0)
    assert len(t_w) == 5 and np.all(np.diff(t_w) > 0)
    assert np.all(np.abs(th_w - theta) < 3e-4), th_w          # the min-RTT sample is ~unqueued
    assert np.all(de_w < 0.0085) and np.all(de_w >= 0.008)    # ~ the two minima
    # one direction 40 ms longer: the estimate moves by half of it (the stated assumption)
    _, th_a, _ = ntp_windows(t1, t2 + 0.040, t3 + 0.040, t4 + 0.040, 1.0)
    assert np.all(np.abs(th_a - (theta + 0.020)) < 3e-4), th_a


def test_bin_medians_interpolates_empty_bins():
    t = np.array([0.001, 0.002, 0.009, 0.031, 0.032, 0.033])
    d = np.array([1.0, 3.0, 2.0, 5.0, 7.0, 100.0])
    c, m, n = bin_medians(t, d, 0.05, 0.01)
    assert np.allclose(c, [0.005, 0.015, 0.025, 0.035, 0.045])
    assert n == 2
    assert np.allclose(m, [2.0, 2.0 + (7.0 - 2.0) / 3, 2.0 + 2 * (7.0 - 2.0) / 3, 7.0, 7.0])


def test_probe_packet_round_trip_and_rejection():
    data = codec.encode_probe(7, 1.25, 6, 1.2, 1.3, 1)
    assert len(data) == codec.SAMPLE_BYTES                # a sample packet: the link plans it
    assert codec.peek_tsend(data) == 1.25 and codec.peek_seq(data) == 7
    assert codec.decode_probe(data) == (1, 7, 1.25, 6, 1.2, 1.3)
    with pytest.raises(codec.DecodeError):
        codec.decode_probe(codec.corrupt_bytes(data, 12345))
    rep = codec.encode_probe_report(np.arange(3), np.ones(3), np.full(3, 2.0), 5)
    seq, a, b, sent, extra = codec.decode_probe_report(rep)
    assert list(seq) == [0, 1, 2] and sent == 5 and a.sum() == 3 and b.sum() == 6
    assert extra == {}
    rep = codec.encode_probe_report(seq, a, b, 5, {"send_late_p99_ms": 0.5, "sched_fifo": True})
    assert codec.decode_probe_report(rep)[4] == {"send_late_p99_ms": 0.5, "sched_fifo": True}
    import msgpack
    good = {"v": 1, "kind": "probe-report", "sent": 1, "extra": {}, "seq": bytes(8),
            "t_send": bytes(8), "t_recv": bytes(8)}
    for bad, reason in [(rep[:-3], "truncated"), (msgpack.packb([1, 2]), "kind"),
                        ({**good, "seq": bytes(7)}, "shape"), ({**good, "sent": -1}, "structure"),
                        ({**good, "t_recv": np.array([np.nan]).tobytes()}, "nonfinite"),
                        ({**good, "extra": {"a": [1]}}, "field"), ({**good, "v": 2}, "version")]:
        with pytest.raises(codec.DecodeError) as ei:
            codec.decode_probe_report(bad if isinstance(bad, bytes) else msgpack.packb(bad))
        assert ei.value.reason == reason, (bad, ei.value)
    assert codec.decode_probe_report(msgpack.packb(good))[3] == 1


def test_verdict_names_the_late_end():
    ok = {"send_late_p99_ms": 0.4}
    assert verdict({"master": ok, "slave": ok}, 1.0) is None
    why = verdict({"master": ok, "slave": {"send_late_p99_ms": 2.5}}, 1.0)
    assert "slave end" in why and "2.500 ms > 1 ms" in why
    assert "no send timing" in verdict({"master": ok, "slave": {}}, 1.0)


def test_one_host_and_raw_path():
    assert one_host(config.default_site())
    assert not one_host(config.load_site(Path(__file__).parent.parent / "sites" / "two_host_master.toml"))
    assert raw_path_for(Path("a/out.csv")) == Path("a/out.raw.csv")
    assert raw_path_for(Path("cap")) == Path("cap.raw.csv")


# ---- fast processes: bad input, no peer --------------------------------------------------

@pytest.mark.parametrize("args, needle", [
    (["--duration", "abc", "-o", "OUT"], "--duration: abc: is not a number"),
    (["--duration", "-1", "-o", "OUT"], "--duration: -1: must be within"),
    (["--duration", "nan", "-o", "OUT"], "--duration: nan: must be within"),
    (["--rate", "0", "-o", "OUT"], "--rate: 0: must be within"),
    (["--rate", "2000", "--duration", "3600", "-o", "OUT"], "probe packets per direction"),
    (["-o", "no/such/dir/out.csv"], "no such directory"),
    (["-o", "."], "is a directory"),
    ([], "-o: (missing)"),
    (["--site", str(Path(__file__).resolve().parent.parent / "sites" / "two_host_tls_master.toml"),
      "-o", "OUT"], "[acl] enabled: the run's access-control policy allows no probe traffic"),
])
def test_bad_input_is_one_line_exit_2(tmp_path, args, needle):
    args = [str(tmp_path / "out.csv") if a == "OUT" else a for a in args]
    r = _probe(args, tmp_path)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert needle in _one_line_no_traceback(r)
    assert not (tmp_path / "out.csv").exists()


@pytest.mark.parametrize("via, needle", [("direct", "no slave end"), ("link", "no link")])
def test_no_peer_is_a_timeout_line(tmp_path, via, needle):
    site = _site(tmp_path)
    t0 = time.monotonic()
    r = _probe(["--site", str(site), "--no-spawn", "--via", via, "--timeout", "1.5",
                "--duration", "1", "-o", str(tmp_path / "o.csv")], tmp_path)
    line = _one_line_no_traceback(r)
    assert r.returncode != 0 and "timeout" in line and needle in line, line
    assert time.monotonic() - t0 < 60
    assert not (tmp_path / "o.csv").exists()


# ---- slow: real processes ----------------------------------------------------------------

@pytest.mark.slow
def test_direct_probe_on_one_host_finds_no_offset(tmp_path):
    """The command starts the slave end itself; one host, one clock: the NTP estimate of a
    symmetric loopback path must be ~0, and the output loads as a profile."""
    site, out = _site(tmp_path), tmp_path / "cap.csv"
    r = _probe(["--site", str(site), "--duration", "2", "--rate", "500", "-o", str(out),
                "--json", "--no-fifo"], tmp_path)
    s = json.loads(r.stdout)
    assert r.returncode == (0 if s["faithful"] else 3), r.stderr
    assert not s["ends"]["master"]["sched_fifo"] and not s["ends"]["slave"]["sched_fifo"]
    assert s["same_host"] and s["offset_mode"] == "zero" and s["offset_applied_ms"] == 0.0
    for e in s["ends"].values():
        assert e["undecodable"] == e["overflow"] == 0, e
    assert abs(s["offset_ntp_ms"]) < 0.5, s
    for d in ("m2s", "s2m"):
        assert s[d]["sent"] == 1000 and s[d]["lost"] == 0, s[d]
        assert 0 < s[d]["delay_p50_ms"] < 5.0, s[d]
    p = profile_from_spec(str(out))              # what --profile out.csv does
    assert len(p.t) == s["rows"] == 200 and np.allclose(np.diff(p.t), 0.01)
    assert raw_path_for(out).read_text().startswith("dir,seq,t_send_s,t_recv_s,offset_s,delay_s\n")


@pytest.mark.slow
def test_probe_through_the_link_returns_its_profile(tmp_path):
    """A real `teleop-net link` replays an asymmetric varying profile (T1 0.10-0.20 s, T2
    0.17-0.33 s); the probe through it (`--via link`, the delayed */rx copies) writes that
    profile back: per 10 ms bin within the runtime's fidelity bound (1 ms), the transport
    legs and the link's release included."""
    site = _site(tmp_path)
    truth = profile_from_spec("sine,mean1=0.15,amp1=0.05,mean2=0.25,amp2=0.08,freq=0.5,duration=20")
    prof_file = write_profile(truth, tmp_path / "truth.csv")
    link = subprocess.Popen([*TN, "link", "--site", str(site), "--profile", str(prof_file),
                             "--duration", "10", "--out", str(tmp_path / "link"), "--json"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out = tmp_path / "cap.csv"
        r = _probe(["--site", str(site), "--via", "link", "--duration", "5", "--rate", "1000",
                    "--timeout", "60", "-o", str(out), "--json"], tmp_path, timeout=180)
        assert r.returncode in (0, 3), r.stderr
        lout, lerr = link.communicate(timeout=60)       # the probe's stop ends the link
    finally:
        if link.poll() is None:
            link.send_signal(signal.SIGINT)
            link.wait(10)
    s = json.loads(r.stdout)
    got = load_profile(out)
    assert np.allclose(got.t, (np.arange(500) + 0.5) * 0.01)
    report, bins = [], {}
    for d, col, T in (("m2s", got.T1, truth.T1_at), ("s2m", got.T2, truth.T2_at)):
        assert s[d]["sent"] == 5000 and s[d]["lost"] == 0 and s[d]["duplicates"] == 0, s[d]
        assert T(got.t).max() - T(got.t).min() > 0.09        # the profile did vary
        bins[d] = np.percentile(np.abs(col - T(got.t)) * 1e3, [50, 90, 95, 100])
        report.append(f"{d} |bin - profile| p50/p90/p95/max "
                      + "/".join(f"{v:.3f}" for v in bins[d]) + " ms")
    # the raw samples against the link's own log (one host, one clock): each packet's delay
    # is the profile's (t_due - t_send = T(t_send)) + the link's release lateness + the last
    # leg (link -> probe end), each seen from its own stamps
    raw = np.genfromtxt(raw_path_for(out), delimiter=",", names=True, dtype=None, encoding=None)
    log = np.load(tmp_path / "link" / "link.npy")
    for i, (d, T) in enumerate((("m2s", truth.T1_at), ("s2m", truth.T2_at))):
        rr = raw[raw["dir"] == d]
        assert len(rr) == 5000 and np.all(rr["offset_s"] == 0.0)
        ll = log[log["dir"] == i]
        ll = ll[np.argsort(ll["seq"])]
        assert np.array_equal(ll["seq"], np.arange(5000))
        ll = ll[rr["seq"]]
        assert np.allclose(ll["t_due"] - rr["t_send_s"], T(rr["t_send_s"]), atol=1e-9)
        late = (ll["t_sent"] - ll["t_due"]) * 1e3
        leg = (rr["t_recv_s"] - ll["t_sent"]) * 1e3
        e = (rr["delay_s"] - T(rr["t_send_s"])) * 1e3
        pc = lambda x: "/".join(f"{v:.3f}" for v in np.percentile(x, [1, 50, 99]))  # noqa: E731
        report.append(f"{d} p1/p50/p99 [ms]: delay - T(send) {pc(e)}, link release late "
                      f"{pc(late)}, last leg {pc(leg)}")
        assert np.percentile(leg, 0.1) > -0.05, report        # never before the link sent it
        assert np.median(e) < TOL_MS, report
    print("; ".join(report), f"; ntp offset {s['offset_ntp_ms']:.3f} ms")
    ls = json.loads(lout.strip().splitlines()[-1])
    link_ok = ls["delay_error_p99_ms"] is not None and ls["delay_error_p99_ms"] <= TOL_MS
    # a capture whose own ends ran late says so (as `teleop-net run`: exit 3, one line)
    assert r.returncode == (0 if s["faithful"] else 3), (r.returncode, s["reason"])
    assert s["faithful"] or ("not faithful: " + s["reason"]) in r.stderr
    print(f"probe faithful {s['faithful']} ({s['reason']}); link release p99 "
          f"{ls['delay_error_p99_ms']:.3f} ms")
    for d in ("m2s", "s2m"):
        # the typical bin within 1 ms of the profile, always (here p50 0.24-0.53 ms, also
        # on a starved machine); 9 bins in 10 when neither the probe's ends nor the link's
        # release ran late (p90 0.4-0.85 ms): a loaded 2-core machine's stalls of a few to
        # 100 ms (see the report) are in the path, and the capture shows them
        assert bins[d][0] <= TOL_MS, report
        if s["faithful"] and link_ok:
            assert bins[d][1] <= TOL_MS, report
    # on one clock the NTP estimate is the path's asymmetry, (T1 - T2) / 2 of its min-RTT
    # round trips: within the profile's range of that, and far from the true offset 0
    half = (truth.T1 - truth.T2) / 2 * 1e3
    assert half.min() - 1 <= s["offset_ntp_ms"] <= half.max() + 1 and s["offset_ntp_ms"] < -5
    # the link saw and planned every probe packet
    for d in ("m2s", "s2m"):
        c = ls["counters"][d]
        assert c["sent"] == c["delivered"] == c["forwarded"] == 5000, c
        assert c["stamp_fallback"] == c["undecodable"] == c["lost"] == 0, c


def _netem_delay(ns: str, dev: str, ms: float) -> bool:
    """Kernel netem delay on ``dev`` in ``ns``; False when this kernel has no netem qdisc."""
    r = subprocess.run(["ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", dev, "root",
                        "netem", "delay", f"{ms:g}ms"], capture_output=True, text=True)
    return r.returncode == 0


@pytest.mark.slow
def test_probe_across_two_network_namespaces(tmp_path):
    """Two hosts (namespaces 10.200.0.1 / 10.200.0.2 with the two_host sites, the slave end
    started with --respond in the other namespace) joined by a veth pair. Where the kernel
    has netem, the veth ends delay by 20 ms (master -> slave) and 5 ms (slave -> master):
    one kernel clock, so ``--offset zero`` gives the true one-way delays, and the NTP
    estimate (reported) is biased by half the asymmetry, +7.5 ms, as stated. Without netem
    the path is symmetric: ``--offset auto`` is then the NTP estimate (two hosts), ~0."""
    from proc_helpers import netns_teardown, netns_unavailable, two_host_netns
    why = netns_unavailable() or (None if shutil.which("tc") else "needs tc (iproute2)")
    if why:
        pytest.skip(why)
    tag = uuid.uuid4().hex[:4]
    a, b, va, vb = f"tpa{tag}", f"tpb{tag}", f"pa{tag}", f"pb{tag}"
    sites = Path(__file__).resolve().parent.parent / "sites"
    run = ["--run-id", f"probe-ns-{tag}", "--timeout", "60"]
    procs = []
    try:
        two_host_netns(a, b, va, vb)
        netem = _netem_delay(a, va, 20) and _netem_delay(b, vb, 5)
        want = (20.0, 5.0) if netem else (0.0, 0.0)
        slave = subprocess.Popen(["ip", "netns", "exec", b, *TN, "probe", "--site",
                                  str(sites / "two_host_slave.toml"), "--respond", *run],
                                 cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        procs.append(slave)
        out = tmp_path / "path.csv"
        r = subprocess.run(["ip", "netns", "exec", a, *TN, "probe", "--site",
                            str(sites / "two_host_master.toml"), "--duration", "3", "--rate", "500",
                            "--offset", "zero" if netem else "auto", "-o", str(out), "--json", *run],
                           cwd=tmp_path, capture_output=True, text=True, timeout=180)
        slave.wait(30)
        assert r.returncode in (0, 3) and slave.returncode == 0, (r.stderr, slave.stderr.read())
    finally:
        netns_teardown(procs, a, b)
    s = json.loads(r.stdout)
    assert not s["same_host"] and s["offset_mode"] == ("zero" if netem else "ntp")
    assert s["m2s"]["lost"] == s["s2m"]["lost"] == 0 and s["m2s"]["sent"] == 1500
    p = load_profile(out)
    print(f"netns (netem {netem}): m2s p50 {s['m2s']['delay_p50_ms']:.3f} ms, s2m p50 "
          f"{s['s2m']['delay_p50_ms']:.3f} ms, ntp offset {s['offset_ntp_ms']:.3f} ms, "
          f"bins T1 p50 {np.median(p.T1) * 1e3:.3f} T2 p50 {np.median(p.T2) * 1e3:.3f} ms")
    for d, w, col in (("m2s", want[0], p.T1), ("s2m", want[1], p.T2)):
        assert s[d]["delay_p50_ms"] < w + TOL_MS and s[d]["delay_min_ms"] >= w - 0.05, s[d]
        assert abs(np.median(col) * 1e3 - w) < TOL_MS
    assert abs(s["offset_ntp_ms"] - (want[0] - want[1]) / 2) < TOL_MS / 2, s["offset_ntp_ms"]
