"""The deployment's well-known ports: the one home of these numbers (compose.yaml publishes
the same ones; tests/test_contracts.py checks that it does).

Each can be overridden where it is used (MRCF_ZENOH_ENDPOINT, MRCF_API_PORT,
MRCF_FAULTS_PORT, `mrcf up --zenoh-port/--api-port/--faults-port`, `mrcf replay --port`).
"""

from __future__ import annotations

ZENOH_PORT = 7447  # the Zenoh router
API_PORT = 8000  # the mission commander's REST API and dashboard
FAULTS_PORT = 8001  # the fault injector's REST API
REPLAY_PORT = 8002  # `mrcf replay`'s dashboard over a recorded trace

LOOPBACK = "127.0.0.1"
# TLS on every link (docs/design.md § What each credential protects).
DEFAULT_ZENOH_ENDPOINT = f"tls/{LOOPBACK}:{ZENOH_PORT}"
DEFAULT_API_URL = f"http://{LOOPBACK}:{API_PORT}"
DEFAULT_FAULTS_URL = f"http://{LOOPBACK}:{FAULTS_PORT}"
