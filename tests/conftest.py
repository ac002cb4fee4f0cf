"""Shared fixtures and the test kinds (docs/design.md, "Tests").

Every test module is one kind, from the table below; pytest's markers follow from it:

- `unit`: one module in this process, no sockets, no child processes (mocks allowed);
- `integration`: real parts: Zenoh sessions, OS processes, HTTP over a socket, tools run
  as programs;
- `browser`: drives Debian's chromium (also integration);
- `slow`: on top of its kind, a module that takes more than about a minute on this
  machine.

`make test` runs them all; `pytest -m unit` the fast, in-process ones; `pytest -m "not
slow"` all but the long ones. A new test module must be added to KINDS (collection fails
naming it otherwise), so no module runs unclassified.

Fixtures: `engine` (a running Docker engine for a module, started by hand when it is not
running: tests/containers.py engine_running), `router_endpoint` (an in-process open
Zenoh router on a free port for a module, its TLS endpoint; while it runs
MRCF_ZENOH_ROOT_CA names its CA, so that the module's clients and the processes it
starts trust it: services/devtools/testbed.py zenoh_router).
The one polling helper is `services.devtools.testbed.wait_for` (poll a check against a
deadline, fail naming what it waited for; never a fixed sleep).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from services.devtools import testbed

UNIT, INTEGRATION, BROWSER = "unit", "integration", "browser"

# module -> (kind, slow)
KINDS: dict[str, tuple[str, bool]] = {
    "test_agent_mission": (UNIT, False),
    "test_agent_zenoh": (INTEGRATION, True),
    "test_bench_counts": (INTEGRATION, True),  # runs valgrind
    "test_bench_domains": (UNIT, False),
    "test_bench_mission": (UNIT, False),
    "test_bench_missions": (INTEGRATION, False),  # runs mrcf bench mission
    "test_bench_online": (INTEGRATION, False),  # runs mrcf bench online, small
    "test_bench_mrta_solvers": (UNIT, False),
    "test_bench_planner": (UNIT, False),
    "test_bench_readers": (UNIT, False),
    "test_bench_scale": (UNIT, False),
    "test_bench_teams": (UNIT, False),
    "test_chaos": (INTEGRATION, True),
    "test_cli": (INTEGRATION, False),
    "test_cli_deploy": (INTEGRATION, True),
    "test_commander_api": (INTEGRATION, True),
    "test_commander_logic": (INTEGRATION, False),
    "test_commander_resilience": (INTEGRATION, True),
    "test_commander_store": (UNIT, False),
    "test_compose": (INTEGRATION, True),
    "test_contracts": (UNIT, False),
    "test_core_hostile": (UNIT, False),
    "test_core_purity": (UNIT, False),
    "test_dashboard_browser": (BROWSER, True),
    "test_determinism": (INTEGRATION, False),  # runs under other hash seeds
    "test_domain_mrta": (INTEGRATION, False),
    "test_plan_strategy": (INTEGRATION, False),
    "test_e2e_deployment": (INTEGRATION, True),
    "test_experiment": (UNIT, False),
    "test_fabric_auth": (INTEGRATION, True),
    "test_fabric_tls": (INTEGRATION, False),
    "test_handler_fuzz": (UNIT, False),
    "test_hearing": (UNIT, False),
    "test_hostile_fabric": (INTEGRATION, True),
    "test_infra_faults": (INTEGRATION, True),
    "test_pauses": (INTEGRATION, True),
    "test_agent_hold": (UNIT, False),
    "test_arrivals": (UNIT, False),
    "test_revisions": (UNIT, False),
    "test_plan_revisions": (UNIT, False),
    "test_team_changes": (UNIT, False),
    "test_launcher_follow": (UNIT, False),
    "test_settings": (UNIT, False),
    "test_stages": (UNIT, False),
    "test_e2e_revisions": (INTEGRATION, True),
    "test_robot_add": (INTEGRATION, True),
    "test_large_team": (UNIT, False),
    "test_launcher": (INTEGRATION, True),
    "test_layers": (INTEGRATION, False),  # runs lint-imports
    "test_lint": (INTEGRATION, True),  # runs ruff and mypy
    "test_mission": (UNIT, False),
    "test_netem_api": (INTEGRATION, True),
    "test_netem_drop": (UNIT, False),
    "test_netem_injector": (UNIT, False),
    "test_netem_packet": (INTEGRATION, False),
    "test_netem_schedule": (UNIT, False),
    "test_openapi_fuzz": (INTEGRATION, True),
    "test_precautions": (UNIT, False),
    "test_presence": (UNIT, False),
    "test_properties": (UNIT, False),
    "test_replay": (INTEGRATION, True),
    "test_rest_hostile": (INTEGRATION, True),
    "test_roles": (UNIT, False),
    "test_scenarios": (UNIT, False),
    "test_sites": (INTEGRATION, True),
    "test_spatial": (UNIT, False),
    "test_trace_stream": (INTEGRATION, True),
    "test_trace_check": (INTEGRATION, False),
    "test_trace_fingerprints": (UNIT, False),
    "test_validator": (UNIT, False),
    "test_wire_fuzz": (INTEGRATION, False),
}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    unclassified = sorted({Path(str(i.fspath)).stem for i in items} - set(KINDS))
    if unclassified:
        raise pytest.UsageError(
            f"test modules missing from tests/conftest.py KINDS: {unclassified}"
        )
    for item in items:
        kind, slow = KINDS[Path(str(item.fspath)).stem]
        item.add_marker(getattr(pytest.mark, kind))
        if kind == BROWSER:
            item.add_marker(pytest.mark.integration)
        if slow:
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="module")
def engine(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """A running Docker engine (tests/test_compose.py, tests/test_sites.py); started here,
    and stopped afterwards, if it was not."""
    from tests.containers import engine_running  # only the container tests need it

    with engine_running(tmp_path_factory.mktemp("dockerd")):
        yield


@pytest.fixture(scope="module")
def router_endpoint() -> Iterator[str]:
    """An in-process open Zenoh router on a free loopback port, for a module's tests; its
    TLS endpoint (MRCF_ZENOH_ROOT_CA names its CA meanwhile: testbed.zenoh_router)."""
    with testbed.zenoh_router() as endpoint:
        yield endpoint
