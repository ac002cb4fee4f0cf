#!/bin/sh
# Build the local base image mrcf-base:bookworm from Debian's packages, for a machine that
# reaches Debian's apt mirror but no image registry. It has python3.11 with venv and pip,
# CA certificates, iproute2 and procps; the Dockerfile makes `python` its venv's python.
#   scripts/build-base-image.sh            (needs root, mmdebstrap and a running engine)
#   docker compose build --build-arg BASE_IMAGE=mrcf-base:bookworm   (or MRCF_BASE_IMAGE=...)
# On a machine that reaches Docker Hub none of this is needed: the Dockerfile's default
# base is python:3.11-slim.
set -eu
IMAGE="${MRCF_BASE_IMAGE:-mrcf-base:bookworm}"
# The mirror: MRCF_DEBIAN_MIRROR if set, else (no argument) the apt sources of this host.
MIRROR="${MRCF_DEBIAN_MIRROR:-}"
if [ "${1:-}" != "--force" ] && docker image inspect "$IMAGE" >/dev/null 2>&1; then
    echo "$IMAGE exists (--force rebuilds it)"
    exit 0
fi
TAR="$(mktemp -d)/mrcf-base.tar"
trap 'rm -rf "$(dirname "$TAR")"' EXIT
mmdebstrap --variant=minbase \
    --include=python3.11,python3-venv,python3-pip,ca-certificates,iproute2,procps \
    bookworm "$TAR" ${MIRROR:+"$MIRROR"}
docker import "$TAR" "$IMAGE"
echo "built $IMAGE"
