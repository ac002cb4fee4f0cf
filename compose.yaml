# The mrcf deployment: one Zenoh router, the simulated world, the mission commander, the
# fault injector and the nine robots of missions/construction-9.json, one process each.
#
# This file is the one description of a deployment. `docker compose up --build` runs it in
# containers; `mrcf up` (services/devtools/launcher/) runs the very same commands with the same
# environment as local processes, remapping only addresses, ports, the data directory and
# the bind address (the rules are at the top of services/devtools/launcher/__init__.py, and
# tests/test_launcher.py checks that the two agree).
#
# Set MRCF_API_TOKEN (for example in a .env file beside this one) to require
# `Authorization: Bearer <token>` on the commander's and fault injector's mutating endpoints.
#
# Healthchecks are python one-liners (the image has no curl). Beside each, x-mrcf-probe says
# the same as data for `mrcf up`, which never reads the healthcheck: {tcp: HOST:PORT} for
# socket.create_connection((HOST, PORT)), {http: URL} for urllib.request.urlopen(URL), and
# {process: true} for os.kill(1, 0) (process is up). tests/test_launcher.py checks that the
# two name the same address.

name: mrcf

# Environment every service shares.
x-mrcf-env: &mrcf-env
  PYTHONUNBUFFERED: "1"
  MRCF_TICK_S: "0.1"
  MRCF_DATA_DIR: /data
  MRCF_API_TOKEN: ${MRCF_API_TOKEN:-}
  # TLS on every link: clients verify the router's certificate (valid for `router`)
  # against the project CA and present their own (docs/design.md § Who may talk on the
  # fabric).
  MRCF_ZENOH_ENDPOINT: tls/router:7447

x-healthcheck-timing: &healthcheck-timing
  interval: 5s
  timeout: 3s
  retries: 5
  start_period: 10s

# The one image of every service. Only the router names its build, so that compose builds
# it once (the others use the image the router's build made).
x-mrcf-build: &mrcf-build
  context: .
  args:
    # python:3.11-slim, or mrcf-base:bookworm made by scripts/build-base-image.sh.
    BASE_IMAGE: ${MRCF_BASE_IMAGE:-python:3.11-slim}

x-mrcf-service: &mrcf-service
  image: ${MRCF_IMAGE:-mrcf:local}
  # Restarted after a crash or `docker kill` (the engine restarts unless-stopped
  # containers that die of a signal; `docker stop` and `compose down` stop them for good).
  restart: unless-stopped

x-robot: &robot
  <<: *mrcf-service
  environment:
    <<: *mrcf-env
    MRCF_ZENOH_CREDENTIALS: /run/mrcf/credentials/zenoh.json
  # A killed robot stays dead: losing robots is what the fault injector is for.
  restart: "no"
  # Each robot's volumes list names its own: a data volume (<robot>-data:/data, where the
  # agent keeps its trace, /data/traces/<mission>/<robot>.jsonl, and streams it to the
  # commander) and its credentials (./data/credentials/<robot>:/run/mrcf/credentials:ro).
  depends_on:
    credentials:
      condition: service_completed_successfully
    router:
      condition: service_healthy
    world:
      condition: service_healthy
  healthcheck:
    <<: *healthcheck-timing
    test: ["CMD", "python", "-c", "import os; os.kill(1, 0)"]
  x-mrcf-probe: {process: true}

services:
  # The fabric's credentials (services/credentials.py; docs/design.md § Who may talk on
  # the fabric), made at the first start and kept in ./data/credentials: one zenoh.json
  # per service and robot (mode 0600) with its TLS certificate and key (common name: the
  # principal) and the project CA's certificate, and the router's users.txt and acl.json.
  # The project CA's key stays in ./data/credentials/_ca, which no other service mounts;
  # nothing of it is in the image. A restart reuses them; a robot added here gets in the
  # next time it runs. r10 is the joiner of the `join` profile (at the end): provisioned
  # from the start, so the router knows it.
  credentials:
    <<: *mrcf-service
    command: python -m services.credentials /credentials router world commander faults r1 r2 r3 r4 r5 r6 r7 r8 r9 r10
    restart: "no"
    environment:
      <<: *mrcf-env
    volumes:
      - ./data/credentials:/credentials

  # The Zenoh router everyone connects to. The eclipse/zenoh image could be used instead,
  # listening on the same endpoint (tls/0.0.0.0:7447) with the same files.
  router:
    <<: *mrcf-service
    build: *mrcf-build
    command: python -m services.router
    environment:
      <<: *mrcf-env
      MRCF_ZENOH_ENDPOINT: tls/0.0.0.0:7447
      # Only the users of users.txt with a certificate of the project CA get in (its
      # cert.pem, key.pem and ca.pem are in the same directory), and acl.json says what
      # each may do.
      MRCF_ZENOH_AUTH_DIR: /run/mrcf/auth
    volumes:
      - ./data/credentials/router:/run/mrcf/auth:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
    # Not published on the host: the services reach it on the compose network. To connect
    # from the host: docker compose -f compose.yaml -f compose.router-port.yaml up.
    healthcheck:
      <<: *healthcheck-timing
      test:
        - CMD
        - python
        - -c
        - import socket; socket.create_connection(('127.0.0.1', 7447), 2).close()
    x-mrcf-probe: {tcp: "127.0.0.1:7447"}

  # The simulated physical world: robot poses, task sites and work progress.
  world:
    <<: *mrcf-service
    command: python -m services.world
    environment:
      <<: *mrcf-env
      MRCF_ZENOH_CREDENTIALS: /run/mrcf/credentials/zenoh.json
    # The world keeps its half of the trace on its own volume, /data/traces/<mission>/
    # world.jsonl, and streams it to the commander.
    volumes:
      - world-data:/data
      - ./data/credentials/world:/run/mrcf/credentials:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      router:
        condition: service_healthy
    healthcheck:
      <<: *healthcheck-timing
      test: ["CMD", "python", "-c", "import os; os.kill(1, 0)"]
    x-mrcf-probe: {process: true}

  # Mission upload, distribution, start/abort, status and the dashboard (REST on 8000).
  commander:
    <<: *mrcf-service
    command: python -m mission_commander
    environment:
      <<: *mrcf-env
      MRCF_ZENOH_CREDENTIALS: /run/mrcf/credentials/zenoh.json
      MRCF_BIND: 0.0.0.0
      MRCF_API_PORT: "8000"
      # The dashboard's fault controls go through the commander to the fault injector.
      MRCF_FAULTS_URL: http://faults:8001
    ports:
      - "${MRCF_API_PORT:-8000}:8000"
    volumes:
      - commander-data:/data
      - ./data/credentials/commander:/run/mrcf/credentials:ro
    depends_on:
      credentials:
        condition: service_completed_successfully
      router:
        condition: service_healthy
      world:
        condition: service_healthy
    healthcheck:
      <<: *healthcheck-timing
      test:
        - CMD
        - python
        - -c
        - import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/v1/health', timeout=2)
    x-mrcf-probe: {http: "http://127.0.0.1:8000/api/v1/health"}

  # The fault injector: message drops, delays, partitions and kills (REST on 8001).
  faults:
    <<: *mrcf-service
    command: python -m netem
    environment:
      <<: *mrcf-env
      MRCF_ZENOH_CREDENTIALS: /run/mrcf/credentials/zenoh.json
      MRCF_BIND: 0.0.0.0
      MRCF_FAULTS_PORT: "8001"
      MRCF_KEEP_ROOT: "1"
    ports:
      - "${MRCF_FAULTS_PORT:-8001}:8001"
    # Kills and partitions act on the robots' containers through the Docker Engine API
    # (netem/docker.py): SIGKILL of a robot's container, and its disconnection from the
    # compose network for the partition's duration. The socket is root's: it keeps root.
    volumes:
      - ./data/credentials/faults:/run/mrcf/credentials:ro
      - ${MRCF_DOCKER_SOCKET:-/var/run/docker.sock}:/var/run/docker.sock
    depends_on:
      credentials:
        condition: service_completed_successfully
      router:
        condition: service_healthy
    healthcheck:
      <<: *healthcheck-timing
      test:
        - CMD
        - python
        - -c
        - import urllib.request; urllib.request.urlopen('http://127.0.0.1:8001/api/v1/health', timeout=2)
    x-mrcf-probe: {http: "http://127.0.0.1:8001/api/v1/health"}

  # The team of missions/construction-9.json (ids, capabilities, speeds, start poses), one
  # container (one host on the compose network) each. The label mrcf.robot names the robot
  # whose container the fault injector kills or cuts off (with the compose project's label).
  r1:
    <<: *robot
    labels: {mrcf.robot: r1}
    command: python -m robot_agent --id r1 --capabilities sense,push --speed 1.5 --start 5,5
    volumes:
      - r1-data:/data
      - ./data/credentials/r1:/run/mrcf/credentials:ro
  r2:
    <<: *robot
    labels: {mrcf.robot: r2}
    command: python -m robot_agent --id r2 --capabilities sense,push --speed 1.5 --start 95,5
    volumes:
      - r2-data:/data
      - ./data/credentials/r2:/run/mrcf/credentials:ro
  r3:
    <<: *robot
    labels: {mrcf.robot: r3}
    command: python -m robot_agent --id r3 --capabilities sense,push --speed 1.5 --start 35,95
    volumes:
      - r3-data:/data
      - ./data/credentials/r3:/run/mrcf/credentials:ro
  r4:
    <<: *robot
    labels: {mrcf.robot: r4}
    command: python -m robot_agent --id r4 --capabilities push --speed 1.0 --start 65,95
    volumes:
      - r4-data:/data
      - ./data/credentials/r4:/run/mrcf/credentials:ro
  r5:
    <<: *robot
    labels: {mrcf.robot: r5}
    command: python -m robot_agent --id r5 --capabilities push --speed 1.0 --start 50,5
    volumes:
      - r5-data:/data
      - ./data/credentials/r5:/run/mrcf/credentials:ro
  r6:
    <<: *robot
    labels: {mrcf.robot: r6}
    command: python -m robot_agent --id r6 --capabilities push,heavy --speed 0.8 --start 5,55
    volumes:
      - r6-data:/data
      - ./data/credentials/r6:/run/mrcf/credentials:ro
  r7:
    <<: *robot
    labels: {mrcf.robot: r7}
    command: python -m robot_agent --id r7 --capabilities push,heavy --speed 0.8 --start 95,30
    volumes:
      - r7-data:/data
      - ./data/credentials/r7:/run/mrcf/credentials:ro
  r8:
    <<: *robot
    labels: {mrcf.robot: r8}
    command: python -m robot_agent --id r8 --capabilities push,heavy --speed 0.8 --start 5,75
    volumes:
      - r8-data:/data
      - ./data/credentials/r8:/run/mrcf/credentials:ro
  r9:
    <<: *robot
    labels: {mrcf.robot: r9}
    command: python -m robot_agent --id r9 --capabilities push,heavy --speed 0.8 --start 95,45
    volumes:
      - r9-data:/data
      - ./data/credentials/r9:/run/mrcf/credentials:ro

  # A robot that joins a running mission (docs/design.md § 5.2), in the profile `join`, so
  # `docker compose up` leaves it out. While a mission whose file names no team runs:
  #   docker compose --profile join up -d r10
  # and the commander adds it to the roster and sends it the mission (`docker compose stop
  # r10` stops it; `--profile join down` takes it down with the rest). Its credentials are
  # made with everyone's (the credentials service lists r10), so the router admits it
  # without a restart. Under `mrcf up` the same service is `mrcf robot add r10` (its
  # command as is; flags override it); `mrcf robot add ID --capabilities A,B --speed S
  # --start X,Y` adds any other robot, restarting the router to admit the new principal.
  r10:
    <<: *robot
    profiles: ["join"]
    labels: {mrcf.robot: r10}
    command: python -m robot_agent --id r10 --capabilities sense,push,heavy --speed 1.2 --start 50,50
    volumes:
      - r10-data:/data
      - ./data/credentials/r10:/run/mrcf/credentials:ro

# One data volume per service: no two services share one (tests/test_compose.py checks
# it from `docker compose config`).
volumes:
  world-data:
  commander-data:
  r1-data:
  r2-data:
  r3-data:
  r4-data:
  r5-data:
  r6-data:
  r7-data:
  r8-data:
  r9-data:
  r10-data:
