"""Kills and partitions of robots' containers through the Docker Engine API (as Pumba does).

When the injector runs in a compose deployment whose compose file mounts the engine's
socket (`/var/run/docker.sock`, MRCF_FAULTS_DOCKER_SOCKET), a kill and a partition act on
the robots' containers themselves rather than on processes of this host.

Rules:
- `connect(socket_path)` returns `Containers` only when the socket answers `GET /_ping`
  and the injector finds its own container (its hostname is its container id, as Docker
  sets it) with a compose project label; else None, with why (netem/killer.py's local and
  fabric paths then apply). The project bounds everything: no container of another
  project is ever touched.
- A robot's container carries the label `mrcf.robot=<id>` (compose.yaml) and the project's
  `com.docker.compose.project`; exactly one must match, running or not.
- `kill(robot)`: `POST /containers/{id}/kill?signal=SIGKILL`, a real SIGKILL of the
  container's process 1, the robot's agent (a stopped container is answered "not
  running", nothing is sent).
- `cut(robot)`: `POST /networks/{net}/disconnect` (forced) from every network the
  container is on that the injector's container is also on: the robot's only interface
  goes, so every packet to and from it is lost until `heal`.
- `heal(robot)`: `POST /networks/{net}/connect` to each of those networks that is the
  container's own and that it is not on, with its compose service name as the alias (the
  DNS name compose gave it). A container's own network is the one compose made it on,
  its `HostConfig.NetworkMode` (a disconnect leaves it as it is): a robot is on one
  network, compose.yaml's default or, with compose.sites.yaml, its site's, and a robot of
  another site than the injector's is never connected to the injector's. Healing a robot
  that is not cut does nothing. Both are idempotent, so a restarted injector can cut
  again from its restored rules and `reconcile` heals those no rule holds.
- Every engine error raises DockerError naming the call and the engine's message.
"""

from __future__ import annotations

import json
import logging
import socket
from dataclasses import dataclass
from typing import Any

import httpx

log = logging.getLogger("netem")

DEFAULT_SOCKET = "/var/run/docker.sock"
ROBOT_LABEL = "mrcf.robot"
PROJECT_LABEL = "com.docker.compose.project"
SERVICE_LABEL = "com.docker.compose.service"
_TIMEOUT_S = 10.0


class DockerError(RuntimeError):
    """The engine refused a call or could not be reached; the message says which."""


@dataclass(frozen=True, slots=True)
class Found:
    """The outcome of `connect`: the backend, or why there is none."""

    containers: Containers | None
    detail: str


class Containers:
    """The robots' containers of one compose project, through the engine's socket."""

    def __init__(self, client: httpx.Client, project: str, networks: tuple[str, ...]) -> None:
        self._client = client
        self.project = project
        self.networks = networks  # the injector's own networks (of the project)

    def close(self) -> None:
        self._client.close()

    def _call(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        try:
            r = self._client.request(method, path, **kwargs)
        except httpx.HTTPError as exc:
            raise DockerError(f"{method} {path}: {exc}") from None
        if r.status_code >= 400:
            try:
                why = r.json().get("message", r.text)
            except ValueError:
                why = r.text
            raise DockerError(f"{method} {path}: {r.status_code} {str(why)[:300]}")
        return r

    def container(self, robot: str) -> dict[str, Any]:
        """The inspection of `robot`'s container (raises DockerError unless exactly one)."""
        labels = [f"{ROBOT_LABEL}={robot}", f"{PROJECT_LABEL}={self.project}"]
        found = self._call(
            "GET",
            "/containers/json",
            params={"all": "1", "filters": json.dumps({"label": labels})},
        ).json()
        if len(found) != 1:
            raise DockerError(
                f"{len(found)} containers labelled {ROBOT_LABEL}={robot} in project "
                f"{self.project!r} (need one)"
            )
        info: dict[str, Any] = self._call("GET", f"/containers/{found[0]['Id']}/json").json()
        return info

    def kill(self, robot: str) -> str:
        """SIGKILL the robot's container; what was done, for the kill's detail."""
        info = self.container(robot)
        name = str(info.get("Name", "")).lstrip("/") or info["Id"][:12]
        if not info.get("State", {}).get("Running"):
            raise DockerError(f"container {name} is not running")
        pid = info["State"].get("Pid")
        self._call("POST", f"/containers/{info['Id']}/kill", params={"signal": "SIGKILL"})
        return f"SIGKILL sent to container {name} (host pid {pid}) through the Docker Engine API"

    def cut(self, robot: str) -> str:
        """Disconnect the robot's container from the project's networks."""
        info = self.container(robot)
        on = set(info.get("NetworkSettings", {}).get("Networks") or {})
        cut = [n for n in self.networks if n in on]
        for net in cut:
            self._call(
                "POST", f"/networks/{net}/disconnect", json={"Container": info["Id"], "Force": True}
            )
        return f"disconnected from {', '.join(cut) or 'no network (already cut)'}"

    def _own(self, info: dict[str, Any]) -> list[str]:
        """The injector's networks that are the container's own (`HostConfig.NetworkMode`,
        in an inspection and in a listing alike)."""
        mode = (info.get("HostConfig") or {}).get("NetworkMode")
        return [n for n in self.networks if n == mode]

    def heal(self, robot: str) -> str:
        """Connect the robot's container back to the project's networks it is not on."""
        info = self.container(robot)
        on = set(info.get("NetworkSettings", {}).get("Networks") or {})
        alias = info.get("Config", {}).get("Labels", {}).get(SERVICE_LABEL, robot)
        healed = [n for n in self._own(info) if n not in on]
        for net in healed:
            self._call(
                "POST",
                f"/networks/{net}/connect",
                json={"Container": info["Id"], "EndpointConfig": {"Aliases": [alias]}},
            )
        return f"connected to {', '.join(healed) or 'nothing (not cut)'}"

    def reconcile(self, cut: set[str]) -> None:
        """Heal every robot of the project that no rule holds cut (a restarted injector)."""
        labels = [ROBOT_LABEL, f"{PROJECT_LABEL}={self.project}"]
        found = self._call(
            "GET",
            "/containers/json",
            params={"all": "1", "filters": json.dumps({"label": labels})},
        ).json()
        for c in found:
            robot = c.get("Labels", {}).get(ROBOT_LABEL)
            on = set((c.get("NetworkSettings") or {}).get("Networks") or {})
            if robot and robot not in cut and any(n not in on for n in self._own(c)):
                log.warning("%s: %s", robot, self.heal(robot))


def connect(socket_path: str = DEFAULT_SOCKET, hostname: str | None = None) -> Found:
    """The Docker backend of the compose project the injector runs in, or why there is none."""
    client = httpx.Client(
        transport=httpx.HTTPTransport(uds=socket_path), base_url="http://docker", timeout=_TIMEOUT_S
    )
    try:
        ping = client.get("/_ping")
        if ping.status_code != 200:
            raise httpx.HTTPError(f"GET /_ping answered {ping.status_code}")
    except httpx.HTTPError as exc:
        client.close()
        return Found(None, f"no Docker engine at {socket_path}: {exc}")
    me = hostname or socket.gethostname()
    try:
        r = client.get(f"/containers/{me}/json")
    except httpx.HTTPError as exc:
        client.close()
        return Found(None, f"cannot inspect this container ({me}): {exc}")
    if r.status_code != 200:
        client.close()
        return Found(None, f"this host ({me}) is not a container of the engine at {socket_path}")
    info = r.json()
    project = (info.get("Config", {}).get("Labels") or {}).get(PROJECT_LABEL)
    networks = tuple(sorted(info.get("NetworkSettings", {}).get("Networks") or {}))
    if not project or not networks:
        client.close()
        return Found(None, f"this container ({me}) is in no compose project with a network")
    return Found(
        Containers(client, project, networks),
        f"compose project {project!r}, networks {', '.join(networks)}, via {socket_path}",
    )
