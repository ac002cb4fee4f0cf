# Publishes the Zenoh router's port on the host (it is not by default: the services reach
# the router on the compose network). For a client on the host:
#   docker compose -f compose.yaml -f compose.router-port.yaml up
services:
  router:
    ports:
      - "${MRCF_ZENOH_PORT:-7447}:7447"
