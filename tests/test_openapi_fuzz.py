"""Schemathesis against both OpenAPI documents: no 500, and every answered code documented.

The fault injector and the mission commander run on real uvicorn servers (threads) on a
real Zenoh router, the commander's fault proxy pointed at this injector; each serves
`/api/v1/openapi.json`, which is what Schemathesis reads. Every operation gets
MAX_EXAMPLES positive cases (valid by the schema) and, when it takes any input, as many
negative ones (invalid by it), with the bearer token, Hypothesis derandomized: the same
cases every run. The checks are Schemathesis' `not_a_server_error` and
`status_code_conformance`. Left out: `GET /api/v1/events`, a server-sent-event stream that
never ends. Run with `-s` to see how many cases each operation got and what it answered.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.core.result import Ok
from schemathesis.specs.openapi.checks import status_code_conformance

from mission_commander.config import CommanderSettings
from mission_commander.main import create_app as create_commander
from netem.main import create_app as create_injector
from services.devtools.testbed import zenoh_router
from services.protocol.config import DeploymentSettings
from tests.test_netem_api import serving

TOKEN = "fuzz-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
MAX_EXAMPLES = 20
SKIPPED = {"GET /api/v1/events"}  # an endless stream


def _labels(openapi: dict[str, Any]) -> list[str]:
    ops = [(m.upper(), p) for p, item in openapi["paths"].items() for m in item]
    return [f"{m} {p}" for m, p in ops if f"{m} {p}" not in SKIPPED]


# The operations, from the apps' own documents (built without serving; the test reads the
# served one and checks that it lists the same).
OPERATIONS = [
    ("injector", label) for label in _labels(create_injector(DeploymentSettings()).openapi())
] + [("commander", label) for label in _labels(create_commander(CommanderSettings()).openapi())]


# --------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def bases(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, str]]:
    """service -> base URL of the running injector and commander."""
    with zenoh_router() as ep:
        cfg = DeploymentSettings(
            zenoh_endpoint=ep,
            zenoh_mode="client",
            api_token=TOKEN,
            data_dir=Path(tmp_path_factory.mktemp("fuzz-injector")),
        )
        with serving(create_injector(cfg)) as injector:
            commander_cfg = CommanderSettings(
                zenoh_endpoint=ep,
                data_dir=Path(tmp_path_factory.mktemp("fuzz")),
                api_token=TOKEN,
                faults_port=int(injector.rsplit(":", 1)[1]),
            )
            with serving(create_commander(commander_cfg)) as commander:
                yield {"injector": injector, "commander": commander}
                httpx.post(f"{injector}/api/v1/reset", headers=AUTH)


@pytest.fixture(scope="module")
def schemas(bases: dict[str, str]) -> dict[str, schemathesis.BaseSchema]:
    return {
        name: schemathesis.openapi.from_url(f"{base}/api/v1/openapi.json")
        for name, base in bases.items()
    }


# --------------------------------------------------------------------- tests


def test_the_served_documents_list_the_fuzzed_operations(
    schemas: dict[str, schemathesis.BaseSchema],
) -> None:
    served = set()
    for name, schema in schemas.items():
        for result in schema.get_all_operations():
            assert isinstance(result, Ok), result.err()  # every operation's schema loads
            served.add((name, result.ok().label))
    skipped = {("commander", label) for label in SKIPPED}
    assert served == set(OPERATIONS) | skipped


def _run(
    operation: schemathesis.APIOperation[Any, Any, Any, Any], mode: GenerationMode, base: str
) -> Counter[int]:
    """Run MAX_EXAMPLES cases of `mode` through the checks; the statuses answered."""
    answered: Counter[int] = Counter()

    @settings(
        max_examples=MAX_EXAMPLES,
        derandomize=True,
        database=None,
        deadline=None,
        suppress_health_check=list(HealthCheck),
    )
    @given(case=operation.as_strategy(generation_mode=mode))
    def check(case: schemathesis.Case[Any]) -> None:
        response = case.call_and_validate(
            base_url=base,
            headers=AUTH,
            timeout=30,
            checks=[not_a_server_error, status_code_conformance],
        )
        answered[response.status_code] += 1

    check()
    return answered


@pytest.mark.parametrize(("service", "label"), OPERATIONS, ids=[f"{s} {o}" for s, o in OPERATIONS])
def test_no_server_error_and_every_code_documented(
    bases: dict[str, str], schemas: dict[str, schemathesis.BaseSchema], service: str, label: str
) -> None:
    operation = schemas[service].find_operation_by_label(label)
    assert operation is not None, label
    takes_input = bool(list(operation.iter_parameters())) or bool(operation.body)
    modes = [GenerationMode.POSITIVE] + ([GenerationMode.NEGATIVE] if takes_input else [])
    counts = {mode.value: _run(operation, mode, bases[service]) for mode in modes}
    print(
        f"{service} {label}: "
        + "; ".join(
            f"{mode} {sum(c.values())} cases {dict(sorted(c.items()))}"
            for mode, c in counts.items()
        )
    )
    for mode, answered in counts.items():
        assert sum(answered.values()) >= 1, (mode, label)
