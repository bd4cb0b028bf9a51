# teleop-net as containers: one per role on a bridge network, through a zenoh router.
#
#   podman-compose -f docker/compose.yaml up -d          # or: docker compose -f docker/compose.yaml up -d
#   podman wait <project>_conductor_1                    # exit 0 iff the run is ok
#   cat runs/compose/summary.json
#   podman-compose -f docker/compose.yaml down -v
#
# Variables (environment or an .env file next to this one):
#   TELEOP_IMAGE  image of every service        (localhost/teleop-net:latest)
#   RUN_ID        run id = folder under /runs   (compose)
#   RUNS_DIR      host folder mounted at /runs  (../runs, relative to this file)
#   DURATION      seconds                       (5)
#   PROFILE       delay profile                 (slow_varying)
#   CONTROLLER    proposed | wave-tdpa | pd-d | wave [,k=v...]   (proposed)
#   SCENARIO      free | contact                (free)
#   SEED          (0)
#   BASE_IMAGE    base of the build             (localhost/debian-base:bookworm)
# The site, /app/docker/site.toml (docker/site.toml, baked into the image), makes the
# router listen on tcp/0.0.0.0:7447 and every other role a client of tcp/router:7447.

x-role: &role
  image: ${TELEOP_IMAGE:-localhost/teleop-net:latest}
  pull_policy: never
  networks: [teleop]
  volumes:
    - ${RUNS_DIR:-../runs}:/runs
  depends_on: [router]
  restart: "no"
  stop_signal: SIGINT            # the roles stop cleanly on SIGINT (PID 1 ignores SIGTERM)
  stop_grace_period: 10s

services:
  router:
    image: ${TELEOP_IMAGE:-localhost/teleop-net:latest}
    build:
      context: ..
      dockerfile: docker/Dockerfile
      args:
        BASE: ${BASE_IMAGE:-localhost/debian-base:bookworm}
    networks: [teleop]
    command: ["router", "--site", "/app/docker/site.toml"]
    restart: "no"
    stop_signal: SIGINT
    stop_grace_period: 5s

  link:
    <<: *role
    command: ["link", "--site", "/app/docker/site.toml", "--run-id", "${RUN_ID:-compose}",
              "--out", "/runs/${RUN_ID:-compose}", "--duration", "${DURATION:-5}",
              "--profile", "${PROFILE:-slow_varying}", "--seed", "${SEED:-0}", "--no-fifo"]

  slave:
    <<: *role
    command: ["slave", "--site", "/app/docker/site.toml", "--run-id", "${RUN_ID:-compose}",
              "--out", "/runs/${RUN_ID:-compose}", "--duration", "${DURATION:-5}",
              "--controller", "${CONTROLLER:-proposed}", "--scenario", "${SCENARIO:-free}",
              "--seed", "${SEED:-0}", "--no-fifo"]

  master:
    <<: *role
    command: ["master", "--site", "/app/docker/site.toml", "--run-id", "${RUN_ID:-compose}",
              "--out", "/runs/${RUN_ID:-compose}", "--duration", "${DURATION:-5}",
              "--controller", "${CONTROLLER:-proposed}", "--scenario", "${SCENARIO:-free}",
              "--seed", "${SEED:-0}", "--no-fifo"]

  # waits for the three roles' liveliness, sends the common start, waits until they are
  # gone, merges /runs/<id> into metrics, writes /runs/<id>/summary.json; exit 0 iff ok.
  conductor:
    <<: *role
    command: ["conduct", "--site", "/app/docker/site.toml", "--run-id", "${RUN_ID:-compose}",
              "--out", "/runs/${RUN_ID:-compose}", "--duration", "${DURATION:-5}",
              "--profile", "${PROFILE:-slow_varying}", "--controller", "${CONTROLLER:-proposed}",
              "--scenario", "${SCENARIO:-free}", "--seed", "${SEED:-0}"]

  # live dashboard (needs a terminal): podman-compose --profile dash run --rm dash
  dash:
    <<: *role
    profiles: [dash]
    tty: true
    stdin_open: true
    command: ["dash", "--site", "/app/docker/site.toml", "--run-id", "${RUN_ID:-compose}"]

  # A dask cluster for `teleop-net sweep` (profile "sweep"; README "Sweeps"), one worker
  # process per container, one thread each (scale the workers to the cores):
  #   podman-compose -f docker/compose.yaml --profile sweep up -d --scale dask-worker=2 dask-scheduler dask-worker
  #   teleop-net sweep SPEC.toml --scheduler tcp://localhost:${DASK_PORT:-8786}   # from the host
  # The workers read profile CSVs by the spec's paths in their own file system (shipped names
  # and generator specs need nothing); the results are written where `sweep` runs.
  dask-scheduler:
    image: ${TELEOP_IMAGE:-localhost/teleop-net:latest}
    pull_policy: never
    profiles: [sweep]
    networks: [teleop]
    ports: ["${DASK_PORT:-8786}:8786"]
    entrypoint: ["python", "-m", "distributed.cli.dask_scheduler"]
    command: ["--host", "0.0.0.0", "--port", "8786", "--no-dashboard"]
    restart: "no"

  dask-worker:
    image: ${TELEOP_IMAGE:-localhost/teleop-net:latest}
    pull_policy: never
    profiles: [sweep]
    networks: [teleop]
    depends_on: [dask-scheduler]
    entrypoint: ["python", "-m", "distributed.cli.dask_worker"]
    command: ["tcp://dask-scheduler:8786", "--nthreads", "1", "--no-dashboard"]
    restart: "no"

networks:
  teleop:
    driver: bridge
