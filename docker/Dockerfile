# teleop-net image: every role (router, link, slave, master, conductor, dash) runs from it.
#
#   podman build -f docker/Dockerfile -t localhost/teleop-net \
#       --ignorefile docker/Dockerfile.dockerignore \
#       -v /etc/ssl/certs/ca-certificates.crt:/host-ca.crt:ro .
#   docker build -f docker/Dockerfile -t localhost/teleop-net .   # BuildKit reads docker/Dockerfile.dockerignore
#
# The build context is the repository root; only the paths below are copied (the
# .dockerignore next to this file keeps .venv, runs, caches out of the context).
# BASE: any Debian bookworm image (here made with debootstrap, see docker/README.md).
ARG BASE=localhost/debian-base:bookworm
FROM ${BASE}

ENV DEBIAN_FRONTEND=noninteractive \
    LANG=C.UTF-8 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    MPLBACKEND=Agg \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin

# python 3.11 (bookworm); numpy/numba/llvmlite/zenoh/matplotlib come as manylinux wheels,
# nothing to compile. ca-certificates for pip; iproute2/procps to look around in a container.
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3 python3-venv ca-certificates iproute2 procps \
 && rm -rf /var/lib/apt/lists/* \
 && python3 -m venv /opt/venv

WORKDIR /app

# Dependencies first (their own layer: editing the code does not reinstall them).
# PIP_CERT: a build-time mount of the host's CA bundle at /host-ca.crt, when there is one
# (podman build -v /etc/ssl/certs/ca-certificates.crt:/host-ca.crt:ro); else the image's.
COPY pyproject.toml README.md /app/
RUN if [ -s /host-ca.crt ]; then export PIP_CERT=/host-ca.crt; fi \
 && python -c "import tomllib; d = tomllib.load(open('pyproject.toml', 'rb')); print('\n'.join(d['project']['dependencies']))" > /tmp/requirements.txt \
 && pip install -r /tmp/requirements.txt \
 && rm /tmp/requirements.txt

COPY teleop_net /app/teleop_net
COPY delay_profiles /app/delay_profiles
COPY sites /app/sites
COPY docker/site.toml /app/docker/site.toml
RUN if [ -s /host-ca.crt ]; then export PIP_CERT=/host-ca.crt; fi \
 && pip install --no-deps . \
 && rm -rf /app/build /app/*.egg-info

# Pre-warm the numba cache so the roles do not compile at start: `teleop-net warm` compiles every runtime's kernels (simulator, node, link policy) once,
# here, so containers start at once. teleop_net.jit puts the cache in
# $TELEOP_NET_CACHE/<hash of the jitted sources>; a fixed path (not ~/.cache) so it is found
# whatever HOME or user a container runs with. numba keys entries by CPU: on a machine with
# another CPU model it silently compiles again (the first start is then slower, nothing else).
ENV TELEOP_NET_CACHE=/opt/teleop-net/numba
RUN teleop-net warm \
 && chmod -R a+rwX /opt/teleop-net

ENTRYPOINT ["teleop-net"]
CMD ["--help"]
