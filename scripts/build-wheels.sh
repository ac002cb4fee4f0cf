#!/bin/sh
# Fill docker/wheels/ with wheels of every runtime dependency (and the build backend), made
# with this machine's pip and its configuration. When docker/wheels/ holds wheels, the
# Dockerfile installs from them with no index; when it is empty it uses pip's index, so a
# normal machine needs no such step. Run it where pip inside a container cannot reach an
# index (no network, or an index whose TLS chain only the host trusts).
#   scripts/build-wheels.sh [PIP]        (default: .venv/bin/pip, else pip3)
set -eu
cd "$(dirname "$0")/.."
PIP="${1:-}"
if [ -z "$PIP" ]; then
    if [ -x .venv/bin/pip ]; then PIP=.venv/bin/pip; else PIP=pip3; fi
fi
OUT=docker/wheels
DEPS="$(mktemp)"
trap 'rm -f "$DEPS"' EXIT
# The [project] dependencies of pyproject.toml, and what building the project needs.
python3 - "$DEPS" <<'PY'
import sys
import tomllib

with open("pyproject.toml", "rb") as f:
    project = tomllib.load(f)
reqs = list(project["project"]["dependencies"]) + list(project["build-system"]["requires"])
with open(sys.argv[1], "w") as out:
    out.write("\n".join(reqs) + "\n")
PY
"$PIP" wheel --quiet --wheel-dir "$OUT" -r "$DEPS"
echo "$(ls "$OUT"/*.whl | wc -l) wheels in $OUT"
