"""The compose topology for real: router, link, slave, master and conductor as podman
containers on a bridge network (docker/compose.yaml, docker/site.toml).

Slow (a few minutes the first time: base image ~1 min, image build ~3 min; later runs
reuse both, ~30-40 s). Skips, saying why, when podman is missing or cannot run a
container here, when the base image cannot be made, or when podman-compose is not
installed (importable or on PATH; the test installs nothing). ``.ci/container-setup.sh``
prepares a machine for it, podman-compose included.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
BASE_IMAGE = os.environ.get("TELEOP_BASE_IMAGE", "localhost/debian-base:bookworm")
IMAGE_REPO = "localhost/teleop-net"
CA_BUNDLE = Path("/etc/ssl/certs/ca-certificates.crt")
# what docker/Dockerfile copies (plus itself): the image tag is a hash of these
IMAGE_INPUTS = ("docker/Dockerfile", "pyproject.toml", "README.md", "teleop_net",
                "delay_profiles", "sites", "docker/site.toml")
DURATION_S = 4


def _run(cmd, timeout, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)


def _tail(text: str, n: int = 15) -> str:
    return "\n".join((text or "").strip().splitlines()[-n:])


def _image_exists(ref: str) -> bool:
    return _run(["podman", "image", "exists", ref], 60).returncode == 0


def _ensure_base_image() -> None:
    if _image_exists(BASE_IMAGE):
        return
    if shutil.which("debootstrap") is None:
        pytest.skip(f"no {BASE_IMAGE} and no debootstrap to make it (run .ci/container-setup.sh)")
    if os.geteuid() != 0:
        pytest.skip(f"no {BASE_IMAGE}; debootstrap needs root (run .ci/container-setup.sh)")
    import tempfile
    d = tempfile.mkdtemp(prefix="debian-base.")
    try:
        r = _run(["debootstrap", "--variant=minbase", "bookworm", d], 900)
        if r.returncode != 0:
            pytest.skip(f"debootstrap failed, cannot make {BASE_IMAGE}: {_tail(r.stdout + r.stderr, 3)}")
        tar = subprocess.Popen(["tar", "-C", d, "-c", "."], stdout=subprocess.PIPE)
        r = subprocess.run(["podman", "import", "-", BASE_IMAGE], stdin=tar.stdout,
                           capture_output=True, text=True, timeout=600)
        tar.stdout.close()
        tar.wait(timeout=60)
        if r.returncode != 0:
            pytest.skip(f"podman import failed, cannot make {BASE_IMAGE}: {_tail(r.stderr, 3)}")
    finally:
        shutil.rmtree(d, ignore_errors=True)


def _compose_cmd() -> list[str]:
    """podman-compose as ``python -m podman_compose`` (importable in this venv), else one on
    PATH; skip, saying why, if neither: the test installs nothing itself
    (``.ci/container-setup.sh`` installs it)."""
    if _run([sys.executable, "-c", "import podman_compose"], 60).returncode == 0:
        return [sys.executable, "-m", "podman_compose"]
    if shutil.which("podman-compose"):
        return ["podman-compose"]
    pytest.skip("podman-compose is not installed (neither importable here nor on PATH; "
                "run .ci/container-setup.sh)")


def _inputs_hash() -> str:
    h = hashlib.sha256()
    for rel in IMAGE_INPUTS:
        p = ROOT / rel
        files = [p] if p.is_file() else sorted(
            f for f in p.rglob("*") if f.is_file() and "__pycache__" not in f.parts
            and f.suffix not in (".pyc", ".nbi", ".nbc"))
        for f in files:
            h.update(str(f.relative_to(ROOT)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:12]


@pytest.fixture(scope="module")
def podman_ready():
    if shutil.which("podman") is None:
        pytest.skip("podman is not installed (run .ci/container-setup.sh)")
    try:
        _ensure_base_image()
        r = _run(["podman", "run", "--rm", BASE_IMAGE, "true"], 180)
    except subprocess.TimeoutExpired as e:
        pytest.skip(f"podman timed out: {e.cmd}")
    if r.returncode != 0:
        pytest.skip(f"podman cannot run a container here: {_tail(r.stderr, 3)} "
                    "(runtime = \"runc\" and default_ulimits in containers.conf: "
                    ".ci/container-setup.sh)")
    return _compose_cmd()


@pytest.fixture(scope="module")
def image(podman_ready) -> str:
    """The project's image, built once per content of what the Dockerfile copies."""
    tag = f"{IMAGE_REPO}:test-{_inputs_hash()}"
    if not _image_exists(tag):
        cmd = ["podman", "build", "-f", "docker/Dockerfile", "-t", tag,
               "--ignorefile", "docker/Dockerfile.dockerignore", "--build-arg", f"BASE={BASE_IMAGE}"]
        if CA_BUNDLE.exists():
            cmd += ["-v", f"{CA_BUNDLE}:/host-ca.crt:ro"]
        r = _run(cmd + ["."], 1800, cwd=ROOT)
        assert r.returncode == 0, f"podman build failed:\n{_tail(r.stdout + r.stderr, 40)}"
        # drop the images of older contents (their dependency layers are shared)
        old = _run(["podman", "images", "--format", "{{.Repository}}:{{.Tag}}", IMAGE_REPO], 60)
        stale = [t for t in old.stdout.split() if t.startswith(f"{IMAGE_REPO}:test-") and t != tag]
        if stale:
            _run(["podman", "rmi", *stale], 300)
    prev = _run(["podman", "image", "inspect", "--format", "{{.Id}}", f"{IMAGE_REPO}:test"], 60)
    _run(["podman", "tag", tag, f"{IMAGE_REPO}:test"], 60)   # a stable name for the latest
    prev_id = prev.stdout.strip() if prev.returncode == 0 else ""
    if prev_id:
        tags = _run(["podman", "image", "inspect", "--format", "{{len .RepoTags}}", prev_id], 60)
        if tags.returncode == 0 and tags.stdout.strip() == "0":
            _run(["podman", "rmi", prev_id], 300)         # the previous :test, now untagged
    return tag


def _project_containers(project: str) -> list[str]:
    r = _run(["podman", "ps", "-a", "-q", "--filter", f"label=com.docker.compose.project={project}"], 60)
    return r.stdout.split()


def _service_container(project: str, service: str) -> str | None:
    r = _run(["podman", "ps", "-a", "-q", "--filter", f"label=com.docker.compose.project={project}",
              "--filter", f"label=com.docker.compose.service={service}"], 60)
    ids = r.stdout.split()
    return ids[0] if ids else None


def _logs(project: str) -> str:
    out = []
    for svc in ("router", "link", "slave", "master", "conductor"):
        cid = _service_container(project, svc)
        if cid:
            r = _run(["podman", "logs", cid], 60)
            out.append(f"--- {svc}\n{_tail(r.stdout + r.stderr, 12)}")
    return "\n".join(out)


def test_compose_topology_runs(image, podman_ready, tmp_path):
    compose = podman_ready
    project = f"tntest{uuid.uuid4().hex[:8]}"
    run_id = f"ctest-{uuid.uuid4().hex[:6]}"
    runs = tmp_path / "runs"
    runs.mkdir()
    env = dict(os.environ, TELEOP_IMAGE=image, RUNS_DIR=str(runs), RUN_ID=run_id,
               DURATION=str(DURATION_S), PROFILE="constant_200ms", CONTROLLER="proposed")
    base = compose + ["-p", project, "-f", str(ROOT / "docker" / "compose.yaml")]
    try:
        r = _run(base + ["up", "-d"], 300, env=env, cwd=ROOT)
        assert r.returncode == 0, f"compose up failed:\n{_tail(r.stdout + r.stderr, 30)}"
        cid = _service_container(project, "conductor")
        assert cid, f"no conductor container:\n{_tail(r.stdout + r.stderr, 30)}"
        # roles warm up (cached kernels: ~2 s), run DURATION_S, the conductor merges
        w = _run(["podman", "wait", cid], 300)
        assert w.returncode == 0, f"podman wait failed: {w.stderr}"
        code = int(w.stdout.strip().splitlines()[-1])
        logs = _logs(project)
        summary_path = runs / run_id / "summary.json"
        assert code in (0, 3), f"conductor exited {code}\n{logs}"   # 3: not faithful
        assert summary_path.exists(), f"no {summary_path}\n{logs}"
        s = json.loads(summary_path.read_text())
        assert s["completed"] is True, f"summary not complete: {json.dumps(s)[:2000]}\n{logs}"
        assert s["roles_missing"] == []
        for role in ("link", "slave", "master"):
            assert s["roles"][role] is not None, role
            assert (runs / run_id / f"{role}.summary.json").exists(), role
        m = s["metrics"]
        for k in ("min_P_cm_star", "min_P_cs_star", "min_P_m_star", "min_P_s_star"):
            assert m[k] >= -1e-9, (k, m[k])
        for k in ("e_ps_rms_rad", "e_ps_max_rad"):
            assert all(math.isfinite(v) for v in m[k]), (k, m[k])
        counters = m["link"]
        assert counters["m2s"]["delivered"] > 0 and counters["s2m"]["delivered"] > 0, counters
        # the numba cache baked into the image: the roles load, they do not compile
        for role in ("master", "slave"):
            assert s["roles"][role]["warmup_s"] < 20, (role, s["roles"][role]["warmup_s"])
    finally:
        _run(base + ["down", "-v", "-t", "5"], 180, env=env, cwd=ROOT)
        ids = _project_containers(project)
        if ids:
            _run(["podman", "rm", "-f", *ids], 120)
        nets = _run(["podman", "network", "ls", "-q", "--filter", f"name={project}"], 60).stdout.split()
        if nets:
            _run(["podman", "network", "rm", "-f", *nets], 60)
