"""Every contract has one home (docs/design.md, "Contracts and where they live"), and the
copies that must exist outside it (compose.yaml, the core's enums) agree with it.

The drift this guards against was real: the at-site tolerance was 1e-9 in one module and
1e-6 in another, the mission states were written out three times, the ports in three files.
"""

from __future__ import annotations

import functools
import re
from pathlib import Path

import yaml

from robot_agent.core.states import Role
from services.protocol import ports, states

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("robot_agent", "services", "mission_commander", "netem")


@functools.cache
def _sources() -> dict[str, str]:
    return {
        str(p.relative_to(ROOT)): p.read_text()
        for pkg in PACKAGES
        for p in sorted((ROOT / pkg).rglob("*.py"))
    }


def _defined_in(pattern: str) -> list[str]:
    rx = re.compile(pattern, re.M)
    return sorted(path for path, text in _sources().items() if rx.search(text))


def test_role_names_are_the_cores_roles() -> None:
    assert tuple(r.value for r in Role) == states.ROLE_NAMES


def test_the_at_site_rule_is_defined_once() -> None:
    assert _defined_in(r"^\s*AT_SITE_EPS\s*=") == ["services/protocol/physics.py"]
    assert _defined_in(r"^def reached\(") == ["services/protocol/physics.py"]


def test_mission_states_are_written_once() -> None:
    assert _defined_in(r"Literal\[\s*\"queued\",\s*\"distributing\"") == [
        "services/protocol/states.py"
    ]
    assert _defined_in(r"Literal\[\s*\"distributing\"") == []  # no second list of them
    assert _defined_in(r"Literal\[\s*\"free\",\s*\"auctioned\"") == ["services/protocol/states.py"]
    assert _defined_in(r"Literal\[\s*\"auctioneer\"") == ["services/protocol/states.py"]


def test_ports_are_written_once() -> None:
    for port in (ports.ZENOH_PORT, ports.API_PORT, ports.FAULTS_PORT, ports.REPLAY_PORT):
        assert _defined_in(rf"(?<![\d.]){port}(?!\d)") == ["services/protocol/ports.py"], port


def test_compose_publishes_the_well_known_ports() -> None:
    # The commander's and the injector's ports are published (on a host port that
    # MRCF_API_PORT / MRCF_FAULTS_PORT may move); the router's only with the override
    # compose.router-port.yaml, since every service reaches it on the compose network.
    def published(compose: dict[str, object]) -> dict[str, set[int]]:
        services: dict[str, dict[str, list[str]]] = compose["services"]  # type: ignore[assignment]
        return {
            name: {int(str(p).split(":")[-1]) for p in svc.get("ports", [])}
            for name, svc in services.items()
        }

    base = published(yaml.safe_load((ROOT / "compose.yaml").read_text()))
    assert base["router"] == set()
    assert base["commander"] == {ports.API_PORT}
    assert base["faults"] == {ports.FAULTS_PORT}
    assert {name for name, p in base.items() if p} == {"commander", "faults"}
    override = published(yaml.safe_load((ROOT / "compose.router-port.yaml").read_text()))
    assert override == {"router": {ports.ZENOH_PORT}}


def test_the_roster_conversion_is_written_once() -> None:
    # RosterEntry.of / to_core (services/protocol/wire.py) and the mission model's
    # RobotSpec.to_core both end in the core's RobotSpec.of, which normalises.
    assert _defined_in(r"RosterEntry\(\s*id=") == []
    assert _defined_in(r"\bcore(_model)?\.RobotSpec\(") == []


def test_the_strategy_rule_is_written_once() -> None:
    # which strategy a run uses (asked, else the mission's, else the default): the agent,
    # the simulator's commands, chaos and replay all ask core.strategy.strategy_of
    assert _defined_in(r"^def strategy_of\(") == ["robot_agent/core/strategy.py"]
    assert _defined_in(r"\bor DEFAULT_STRATEGY\b") == ["robot_agent/core/strategy.py"]
