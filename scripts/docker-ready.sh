#!/bin/sh
# Makes `docker compose` usable here: the Docker engine running (started in the background
# when it is not: dockerd, logging to ${TMPDIR:-/tmp}/mrcf-dockerd.log) and the compose
# plugin found (the one of the dev extra, compose-go in .venv, linked into Docker's CLI
# plugin directory when the CLI has none). `make images` and `make compose-test` run it;
# `scripts/docker-ready.sh plugin` only links the plugin (the compose test, which starts and
# stops the engine itself).
set -eu
cd "$(dirname "$0")/.."
if ! docker compose version >/dev/null 2>&1; then
    plugin=$(ls .venv/lib/python3.11/site-packages/compose/docker-compose 2>/dev/null || true)
    if [ -z "$plugin" ]; then
        echo "docker-ready: no compose plugin; install the dev extra (make install)" >&2
        exit 1
    fi
    mkdir -p /usr/local/lib/docker/cli-plugins
    ln -sf "$PWD/$plugin" /usr/local/lib/docker/cli-plugins/docker-compose
fi
if [ "${1:-}" = plugin ]; then
    docker compose version
    exit 0
fi
if ! docker info >/dev/null 2>&1; then
    log="${TMPDIR:-/tmp}/mrcf-dockerd.log"
    echo "docker-ready: starting dockerd (log: $log)"
    nohup dockerd >"$log" 2>&1 &
    i=0
    until docker info >/dev/null 2>&1; do
        i=$((i + 1))
        if [ "$i" -gt 120 ]; then
            echo "docker-ready: dockerd did not come up; see $log" >&2
            exit 1
        fi
        sleep 0.5
    done
fi
docker compose version
