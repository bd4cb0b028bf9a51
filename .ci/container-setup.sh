#!/usr/bin/env bash
# Optional CI step: make this machine able to run the container test (tests/test_container.py).
#
#   .ci/container-setup.sh
#
# Idempotent. Installs podman, runc, debootstrap and podman-compose (apt; podman-compose
# falls back to pip into ./.venv when apt has none), sets the podman engine to runc
# and conservative default ulimits in /etc/containers/containers.conf (crun fails on some
# cgroup setups; raising rlimits above the host's is refused in unprivileged sandboxes),
# and makes the base image localhost/debian-base:bookworm with debootstrap when it is
# missing. It never fails CI: anything that is not possible is one message and exit 0
# (the container test then skips, saying why).
set -uo pipefail
cd "$(dirname "$0")/.."   # .venv below is the checkout's

BASE_IMAGE="${TELEOP_BASE_IMAGE:-localhost/debian-base:bookworm}"
SUITE="${TELEOP_BASE_SUITE:-bookworm}"
CONF="${TELEOP_CONTAINERS_CONF:-/etc/containers/containers.conf}"

say() { echo "container-setup: $*" >&2; }
give_up() { say "$* -- skipping container setup (the container test will skip)"; exit 0; }

SUDO=""
if [ "$(id -u)" != 0 ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
        SUDO="sudo -n"
    else
        NOROOT=1
    fi
fi

# 1. packages
missing=()
for tool in podman runc debootstrap; do
    command -v "$tool" >/dev/null 2>&1 || missing+=("$tool")
done
if [ ${#missing[@]} -gt 0 ]; then
    [ -n "${NOROOT:-}" ] && give_up "not root and no sudo: cannot install ${missing[*]}"
    command -v apt-get >/dev/null 2>&1 || give_up "no apt-get: install ${missing[*]} yourself"
    say "installing ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    if ! { $SUDO apt-get update -qq && $SUDO apt-get install -y -qq podman runc debootstrap; } >/tmp/container-setup-apt.log 2>&1; then
        tail -5 /tmp/container-setup-apt.log >&2
        give_up "apt-get install failed (log: /tmp/container-setup-apt.log)"
    fi
fi
command -v podman >/dev/null 2>&1 || give_up "podman is not available"

# 1b. podman-compose (tests/test_container.py runs the compose topology with it; it does
# not install it itself)
if ! command -v podman-compose >/dev/null 2>&1 \
        && ! { [ -x .venv/bin/python ] && .venv/bin/python -c "import podman_compose" 2>/dev/null; }; then
    ok=""
    if [ -z "${NOROOT:-}" ] && command -v apt-get >/dev/null 2>&1; then
        say "installing podman-compose (apt)"
        DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq podman-compose \
            >/tmp/container-setup-compose.log 2>&1 && ok=1
    fi
    if [ -z "$ok" ] && [ -x .venv/bin/python ]; then
        say "installing podman-compose into .venv (pip)"
        .venv/bin/python -m pip install -q podman-compose >>/tmp/container-setup-compose.log 2>&1 && ok=1
    fi
    [ -n "$ok" ] || say "could not install podman-compose (log: /tmp/container-setup-compose.log); the container test will skip"
fi

# 2. containers.conf: [engine] runtime = "runc", [containers] default_ulimits
if [ -z "${NOROOT:-}" ]; then
    if ! grep -qs '^runtime *= *"runc"' "$CONF" || ! grep -qs '^default_ulimits *= *\["nofile=1024:1024"' "$CONF"; then
        say "setting runtime=runc and default_ulimits in $CONF"
        $SUDO mkdir -p "$(dirname "$CONF")"
        if [ ! -s "$CONF" ] || ! grep -qsv '^[[:space:]]*\(#.*\)\?$' "$CONF"; then
            # no file, or only comments: write ours
            printf '%s\n' '# written by teleop-net .ci/container-setup.sh' \
                '[containers]' 'default_ulimits = ["nofile=1024:1024", "nproc=4096:4096"]' '' \
                '[engine]' 'runtime = "runc"' | $SUDO tee "$CONF" >/dev/null
        elif command -v python3 >/dev/null 2>&1; then
            # an existing file: set the two keys in their tables, keep everything else
            tmp=$(mktemp)
            python3 - "$CONF" >"$tmp" <<'PY' || give_up "could not edit $CONF"
import re, sys
want = {"containers": ("default_ulimits", '["nofile=1024:1024", "nproc=4096:4096"]'),
        "engine": ("runtime", '"runc"')}
lines = open(sys.argv[1]).read().splitlines()
out, table, done = [], None, set()
def flush(t):
    if t in want and t not in done:
        k, v = want[t]; out.append(f"{k} = {v}"); done.add(t)
for line in lines:
    m = re.match(r"^\s*\[([^\]]+)\]\s*$", line)
    if m:
        flush(table); table = m.group(1).strip(); out.append(line); continue
    if table in want and re.match(rf"^\s*{want[table][0]}\s*=", line):
        continue                      # replaced at the end of the table
    out.append(line)
flush(table)
for t in want:
    if t not in done:
        out += ["", f"[{t}]"]; flush(t)
print("\n".join(out))
PY
            $SUDO cp "$tmp" "$CONF" && rm -f "$tmp"
        else
            give_up "$CONF exists and there is no python3 to edit it"
        fi
    fi
else
    say "not root: leaving $CONF as it is"
fi

# 3. base image
if podman image exists "$BASE_IMAGE" 2>/dev/null; then
    say "$BASE_IMAGE exists"
else
    command -v debootstrap >/dev/null 2>&1 || give_up "no debootstrap to make $BASE_IMAGE"
    [ -n "${NOROOT:-}" ] && give_up "debootstrap needs root"
    dir=$(mktemp -d /tmp/debian-base.XXXXXX)
    say "debootstrap --variant=minbase $SUITE -> $BASE_IMAGE (about 30 s)"
    if ! $SUDO debootstrap --variant=minbase "$SUITE" "$dir" >/tmp/container-setup-debootstrap.log 2>&1; then
        tail -5 /tmp/container-setup-debootstrap.log >&2
        $SUDO rm -rf "$dir"
        give_up "debootstrap failed (log: /tmp/container-setup-debootstrap.log)"
    fi
    if ! $SUDO tar -C "$dir" -c . | podman import - "$BASE_IMAGE" >/dev/null; then
        $SUDO rm -rf "$dir"
        give_up "podman import failed"
    fi
    $SUDO rm -rf "$dir"
fi

# 4. can it run a container?
if podman run --rm "$BASE_IMAGE" true >/tmp/container-setup-probe.log 2>&1; then
    say "ok: podman runs $BASE_IMAGE"
else
    tail -5 /tmp/container-setup-probe.log >&2
    say "podman cannot run a container here (log: /tmp/container-setup-probe.log)"
fi
exit 0
