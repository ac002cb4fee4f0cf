# One image for every mrcf service; compose.yaml picks the command of each.
#   docker compose up --build        (or: docker build -t mrcf:local .)
# The default command runs the mission commander.
#
# BASE_IMAGE is any Debian-like image with python3.11 and its venv module: the public
# python:3.11-slim by default; where no image registry is reachable, mrcf-base:bookworm made
# from Debian's packages by scripts/build-base-image.sh (`make images` does both steps).
# Dependencies come from docker/wheels/ when scripts/build-wheels.sh filled it (an offline
# install), else from pip's index.
ARG BASE_IMAGE=python:3.11-slim

FROM ${BASE_IMAGE} AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONDONTWRITEBYTECODE=1
RUN python3 -m venv /opt/mrcf
COPY docker/wheels /tmp/wheels
COPY pyproject.toml README.md /src/
COPY services /src/services
COPY robot_agent /src/robot_agent
COPY mission_commander /src/mission_commander
COPY netem /src/netem
RUN if ls /tmp/wheels/*.whl >/dev/null 2>&1; then \
        set -- --no-index --find-links /tmp/wheels; \
    fi; \
    /opt/mrcf/bin/pip install "$@" /src

FROM ${BASE_IMAGE}
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PATH=/opt/mrcf/bin:$PATH \
    MRCF_DATA_DIR=/data
COPY --from=build /opt/mrcf /opt/mrcf
# Services run as the unprivileged user mrcf (uid 10001): the entrypoint starts as root,
# hands mrcf the writable mounts (/data, and /credentials of the credentials service, a
# bind mount the engine creates owned by root) and drops to it (docker/entrypoint.sh).
RUN useradd --create-home --uid 10001 --user-group mrcf \
    && mkdir -p /data \
    && chown mrcf:mrcf /data
COPY docker/entrypoint.sh /usr/local/bin/mrcf-entrypoint
WORKDIR /app
COPY missions ./missions
EXPOSE 7447 8000 8001
ENTRYPOINT ["/usr/local/bin/mrcf-entrypoint"]
CMD ["python", "-m", "mission_commander"]
