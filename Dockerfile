# One image for every mrcf service; compose.yaml picks the command of each.
#   docker compose up --build        (or: docker build -t mrcf:local .)
# The default command runs the mission commander.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app

# The project (and its pinned dependencies) from the build context.
COPY pyproject.toml README.md ./
COPY services ./services
COPY robot_agent ./robot_agent
COPY mission_commander ./mission_commander
COPY netem ./netem
RUN pip install . \
    && useradd --create-home --uid 10001 --user-group mrcf \
    && mkdir -p /data \
    && chown mrcf:mrcf /data
COPY missions ./missions

# Services keep their state in MRCF_DATA_DIR (compose mounts a named volume for the commander).
ENV MRCF_DATA_DIR=/data

USER mrcf
EXPOSE 7447 8000 8001
CMD ["python", "-m", "mission_commander"]
