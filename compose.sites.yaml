# Two sites: compose.yaml's deployment with a router at each site, layered on it:
#   docker compose -f compose.yaml -f compose.sites.yaml up -d
# (docker compose 2.24 or later: `!reset` and `!override` below).
#
# router-a and router-b are linked (router-b dials router-a, MRCF_ZENOH_CONNECT, over TLS,
# both authenticated: router-b with the `router` principal's password and certificate,
# router-a by the certificate it presents; services/protocol/acl.py router_grants), and
# each is on both sites' networks. Site a (network site-a) holds router-a, the world, the
# commander, the fault injector and r1-r5; site b (site-b) holds router-b and r6-r9. Every
# client lists its own site's router first and the other second (MRCF_ZENOH_ENDPOINT takes
# several endpoints): it connects to the first that answers and fails over to the other
# when that link drops (docs/design.md § Two sites). Cutting the routers' link is taking
# router-b off site-a and router-a off site-b (tests/test_sites.py): each site keeps its
# router and its own robots, and the other site is a partition away.
#
# Layered rather than standalone: compose.yaml stays the one description of every
# service (command, credentials, volumes, healthchecks, restart policies); this file says
# only what two sites change: the routers, the networks and each client's router list.
# Only `router` is reset (its two successors replace it), and the depends_on that named
# it are overridden. `mrcf up` runs compose.yaml alone (the two routers would share the
# local port); the two sites are a container deployment.

x-router: &router
  image: ${MRCF_IMAGE:-mrcf:local}
  restart: unless-stopped
  command: python -m services.router
  # Both routers are the `router` principal: its certificate is valid for router-a and
  # router-b (services/credentials.py ROUTER_DNS_NAMES), its users.txt and acl.json admit
  # everyone of both sites.
  volumes:
    - ./data/credentials/router:/run/mrcf/auth:ro
  depends_on:
    credentials:
      condition: service_completed_successfully
  networks: [site-a, site-b]
  # A link whose other end went silent (the routers' link cut) is given up by the kernel
  # after about as long as Zenoh's lease (3 s) rather than after its default of 15
  # retransmissions (some 15 minutes): until then Zenoh's close of the link waits on the
  # socket's full send buffer, and the other site's tokens stay, as if still alive
  # (docs/design.md § Two sites).
  sysctls:
    net.ipv4.tcp_retries2: "3"
  healthcheck:
    interval: 5s
    timeout: 3s
    retries: 5
    start_period: 10s
    test:
      - CMD
      - python
      - -c
      - import socket; socket.create_connection(('127.0.0.1', 7447), 2).close()
  x-mrcf-probe: {tcp: "127.0.0.1:7447"}

x-router-env: &router-env
  PYTHONUNBUFFERED: "1"
  MRCF_ZENOH_ENDPOINT: tls/0.0.0.0:7447
  MRCF_ZENOH_AUTH_DIR: /run/mrcf/auth

services:
  router: !reset null

  router-a:
    <<: *router
    build:
      context: .
      args:
        BASE_IMAGE: ${MRCF_BASE_IMAGE:-python:3.11-slim}
    environment:
      <<: *router-env

  # Dials router-a, and again whenever the link drops (router-a restarted, the link cut).
  router-b:
    <<: *router
    environment:
      <<: *router-env
      MRCF_ZENOH_CONNECT: tls/router-a:7447

  credentials:
    networks: [site-a]

  world:
    environment:
      MRCF_ZENOH_ENDPOINT: tls/router-a:7447,tls/router-b:7447
    networks: [site-a]
    depends_on: !override
      credentials:
        condition: service_completed_successfully
      router-a:
        condition: service_healthy

  commander:
    environment:
      MRCF_ZENOH_ENDPOINT: tls/router-a:7447,tls/router-b:7447
      # A site may be a partition away for a while (the routers' link cut): its robots
      # are lost at the commander until the link is back. A running mission that the
      # robots still in reach cannot staff fails after this grace (5 s by default, for a
      # single site, where a lost robot is most likely dead).
      MRCF_UNSTAFFABLE_GRACE_S: "30"
    networks: [site-a]
    depends_on: !override
      credentials:
        condition: service_completed_successfully
      router-a:
        condition: service_healthy
      world:
        condition: service_healthy

  # Its partitions cut a robot off the networks it shares with it (netem/docker.py), so
  # here the robots of site a, and a heal connects a robot to its own network only (never
  # site b's robots to site a); its kills reach every robot (the engine's API).
  faults:
    environment:
      MRCF_ZENOH_ENDPOINT: tls/router-a:7447,tls/router-b:7447
    networks: [site-a]
    depends_on: !override
      credentials:
        condition: service_completed_successfully
      router-a:
        condition: service_healthy

  # Site a: router-a first.
  r1:
    environment:
      MRCF_ZENOH_ENDPOINT: tls/router-a:7447,tls/router-b:7447
    networks: [site-a]
    depends_on: !override
      credentials:
        condition: service_completed_successfully
      router-a:
        condition: service_healthy
      world:
        condition: service_healthy
  r2:
    environment:
      MRCF_ZENOH_ENDPOINT: tls/router-a:7447,tls/router-b:7447
    networks: [site-a]
    depends_on: !override
      credentials:
        condition: service_completed_successfully
      router-a:
        condition: service_healthy
      world:
        condition: service_healthy
  r3:
    environment:
      MRCF_ZENOH_ENDPOINT: tls/router-a:7447,tls/router-b:7447
    networks: [site-a]
    depends_on: !override
      credentials:
        condition: service_completed_successfully
      router-a:
        condition: service_healthy
      world:
        condition: service_healthy
  r4:
    environment:
      MRCF_ZENOH_ENDPOINT: tls/router-a:7447,tls/router-b:7447
    networks: [site-a]
    depends_on: !override
      credentials:
        condition: service_completed_successfully
      router-a:
        condition: service_healthy
      world:
        condition: service_healthy
  r5:
    environment:
      MRCF_ZENOH_ENDPOINT: tls/router-a:7447,tls/router-b:7447
    networks: [site-a]
    depends_on: !override
      credentials:
        condition: service_completed_successfully
      router-a:
        condition: service_healthy
      world:
        condition: service_healthy

  # Site b: router-b first.
  r6:
    environment:
      MRCF_ZENOH_ENDPOINT: tls/router-b:7447,tls/router-a:7447
    networks: [site-b]
    depends_on: !override
      credentials:
        condition: service_completed_successfully
      router-b:
        condition: service_healthy
      world:
        condition: service_healthy
  r7:
    environment:
      MRCF_ZENOH_ENDPOINT: tls/router-b:7447,tls/router-a:7447
    networks: [site-b]
    depends_on: !override
      credentials:
        condition: service_completed_successfully
      router-b:
        condition: service_healthy
      world:
        condition: service_healthy
  r8:
    environment:
      MRCF_ZENOH_ENDPOINT: tls/router-b:7447,tls/router-a:7447
    networks: [site-b]
    depends_on: !override
      credentials:
        condition: service_completed_successfully
      router-b:
        condition: service_healthy
      world:
        condition: service_healthy
  r9:
    environment:
      MRCF_ZENOH_ENDPOINT: tls/router-b:7447,tls/router-a:7447
    networks: [site-b]
    depends_on: !override
      credentials:
        condition: service_completed_successfully
      router-b:
        condition: service_healthy
      world:
        condition: service_healthy

  # The joiner (profile `join`) joins at site b.
  r10:
    environment:
      MRCF_ZENOH_ENDPOINT: tls/router-b:7447,tls/router-a:7447
    networks: [site-b]
    depends_on: !override
      credentials:
        condition: service_completed_successfully
      router-b:
        condition: service_healthy
      world:
        condition: service_healthy

networks:
  site-a:
  site-b:
