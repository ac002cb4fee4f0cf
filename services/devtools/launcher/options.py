"""What `mrcf up` lets a user choose, and the remapping of a container's addresses and
environment onto local processes (rules 2a-2c of services/devtools/launcher/__init__.py)."""

from __future__ import annotations

import os
import re
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from services.protocol.ports import API_PORT, FAULTS_PORT, LOOPBACK, ZENOH_PORT

LOCALHOST = LOOPBACK
LOCAL_HOSTS = frozenset({"0.0.0.0", "[::]", "localhost", LOCALHOST})
SERVICES_DIR = "services"  # DATA_DIR/services/<service>: each service's own data directory
# The container ports with a local counterpart chosen on the command line.
PORT_FLAGS = {ZENOH_PORT: "--zenoh-port", API_PORT: "--api-port", FAULTS_PORT: "--faults-port"}


def _default_environ() -> dict[str, str]:
    return dict(os.environ)


@dataclass(frozen=True, slots=True)
class Options:
    """What `mrcf up` lets a user choose; everything else comes from compose.yaml."""

    zenoh_port: int = ZENOH_PORT
    api_port: int = API_PORT
    faults_port: int = FAULTS_PORT
    data_dir: Path = Path("data")
    tick: float | None = None
    # None: keep compose's MRCF_API_TOKEN; a string (even empty) replaces it.
    token: str | None = None
    environ: Mapping[str, str] = field(default_factory=_default_environ)
    python: str = sys.executable
    # Compose profiles to run as well (`docker compose --profile NAME`): a service with
    # `profiles` runs only when one of them is here.
    profiles: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        ports = {PORT_FLAGS[container]: local for container, local in self.port_map().items()}
        for flag, port in ports.items():
            if not 1 <= port <= 65535:
                raise ValueError(f"{flag} must be a port in 1..65535, got {port}")
        if len(set(ports.values())) != len(ports):
            raise ValueError(f"--zenoh-port, --api-port and --faults-port must differ: {ports}")
        if self.tick is not None and not 0.005 < self.tick <= 5.0:
            raise ValueError(f"--tick must be in (0.005, 5] seconds, got {self.tick}")

    def port_map(self) -> dict[int, int]:
        """Container port -> local port."""
        return {ZENOH_PORT: self.zenoh_port, API_PORT: self.api_port, FAULTS_PORT: self.faults_port}

    def data_path(self) -> Path:
        return Path(os.path.abspath(self.data_dir))

    def service_data_path(self, service: str) -> Path:
        """A service's own data directory (its MRCF_DATA_DIR): nothing shared, as in
        containers, where each service has a volume of its own."""
        return service_data(self.data_path(), service)

    def local_url(self, container_port: int) -> str:
        """http://127.0.0.1:<the local port of `container_port`>."""
        return f"http://{LOCALHOST}:{self.port_map().get(container_port, container_port)}"


_ADDRESS = re.compile(
    r"(?<![A-Za-z0-9_.\-\]])(?P<host>\[[0-9A-Fa-f:]*\]|[A-Za-z0-9_.\-]+):(?P<port>\d{1,5})(?!\d)"
)


def remap_addresses(value: str, hosts: frozenset[str], ports: Mapping[int, int]) -> str:
    """Every `host:port` in `value` whose host is one of `hosts` as 127.0.0.1:<local port>."""

    def one(m: re.Match[str]) -> str:
        if m["host"] not in hosts:
            return m[0]
        port = int(m["port"])
        return f"{LOCALHOST}:{ports.get(port, port)}"

    return _ADDRESS.sub(one, value)


def service_data(data: Path, service: str) -> Path:
    """DATA_DIR/services/<service>: the data directory of one service of `mrcf up`."""
    return data / SERVICES_DIR / service


def remap_env(
    key: str,
    value: str,
    hosts: frozenset[str],
    ports: Mapping[int, int],
    options: Options,
    service: str,
) -> str:
    """One variable of a service's compose environment as its local process gets it."""
    if key == "MRCF_BIND":
        return LOCALHOST
    if key == "MRCF_DATA_DIR":
        return str(options.service_data_path(service))
    if key == "MRCF_API_TOKEN" and options.token is not None:
        return options.token
    if key == "MRCF_TICK_S" and options.tick is not None:
        return str(options.tick)
    if key.endswith("_PORT") and value.isdigit() and int(value) in ports:
        return str(ports[int(value)])
    if key in ("MRCF_ZENOH_ENDPOINT", "MRCF_ZENOH_CONNECT"):
        # A list of routers (two sites) whose hosts all become 127.0.0.1: each once.
        items = [remap_addresses(e.strip(), hosts, ports) for e in value.split(",")]
        return ",".join(dict.fromkeys(items))
    return remap_addresses(value, hosts, ports)
