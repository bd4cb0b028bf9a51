"""Shared helpers of the process tests: run the CLI as a subprocess, network namespaces."""

from __future__ import annotations

import asyncio
import os
import shutil
import subprocess
import sys
import uuid

TN = [sys.executable, "-m", "teleop_net.cli"]


async def run_cli(args, cwd, timeout=600):  # a loaded 2-core machine, cold cache
    """``teleop-net ARGS`` in ``cwd``; (returncode, stdout, stderr); killed on timeout."""
    proc = await asyncio.create_subprocess_exec(
        *TN, *args, cwd=cwd, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    try:
        out, err = await asyncio.wait_for(proc.communicate(), timeout)
    except asyncio.TimeoutError:
        proc.kill()
        raise
    return proc.returncode, out.decode(), err.decode()


def netns_unavailable() -> str | None:
    """Why network namespaces cannot be used here, or None when they can."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        return "needs root and iproute2"
    name = "tnprobe" + uuid.uuid4().hex[:4]
    r = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    if r.returncode:
        return f"ip netns add not permitted: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", name])
    return None


def sh(*cmd) -> None:
    subprocess.run(cmd, check=True, capture_output=True)


TWO_HOST_IPS = ("10.200.0.1/24", "10.200.0.2/24")


def two_host_netns(a: str, b: str, va: str, vb: str) -> None:
    """Namespaces ``a``, ``b`` joined by the veth pair ``va``-``vb`` with the addresses
    :data:`TWO_HOST_IPS` (the two test hosts of the ``two_host_*`` sites); undo with
    :func:`netns_teardown`."""
    sh("ip", "netns", "add", a)
    sh("ip", "netns", "add", b)
    sh("ip", "link", "add", va, "type", "veth", "peer", "name", vb)
    sh("ip", "link", "set", va, "netns", a)
    sh("ip", "link", "set", vb, "netns", b)
    for ns, dev, ip in ((a, va, TWO_HOST_IPS[0]), (b, vb, TWO_HOST_IPS[1])):
        sh("ip", "-n", ns, "addr", "add", ip, "dev", dev)
        sh("ip", "-n", ns, "link", "set", dev, "up")
        sh("ip", "-n", ns, "link", "set", "lo", "up")


def netns_teardown(procs, *namespaces) -> None:
    """Kill what is still running of ``procs``, then delete the namespaces (and their veth)."""
    for p in procs:
        if p.poll() is None:
            p.kill()
    for ns in namespaces:
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)


PLANT_OF = {"master": "phantom_omni", "slave": "phantom_desktop"}   # Experiment's defaults


def torque_beyond_gravity(rec, role: str, rows):
    """The recorded torque at ``rows`` minus the gravity compensation g(q) of ``role``'s
    nominal plant, which every controller applies by default (also in the safe state):
    what the controller itself commands, shape (n, 3)."""
    import numpy as np
    from teleop_net.kernels.plant import gravity
    from teleop_net.model.robots import make_plant_params
    pp, g = make_plant_params(PLANT_OF[role]), np.zeros(3)
    tau = np.stack([rec[f"tau{j}"][rows] for j in range(3)], 1)
    q = np.stack([rec[f"q{j}"][rows] for j in range(3)], 1)
    for i in range(len(tau)):
        gravity(q[i].copy(), pp, g)
        tau[i] -= g
    return tau
