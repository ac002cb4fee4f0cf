"""Fault rules: `GET/POST /faults`, `DELETE /faults/{id}`, `POST /reset`.

POST takes one body of netem/schemas.py (drop, delay, partition, kill) and answers 201
with the rule it created and the rule-set version that carries it; a kill also lists, per
target, how it was killed (sigkill or kill_order). Kill targets must be known agents
(`GET /agents`), else 404 and nobody is killed. DELETE of an id that is not an active
rule is 404. Mutations need the bearer token when MRCF_API_TOKEN is set; it is checked
before the body is read (401), a body that is not `application/json` is 415 and one over
the injector's limit 413 (services/protocol/http_limits.py).
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, HTTPException, Path, status

from netem.deps import Authorized, InjectorDep
from netem.injector import UnknownRobots, UnknownRule
from netem.schemas import FaultCreated, FaultRequest, FaultsView, ResetDone
from services.protocol.faults import FaultRule
from services.protocol.http_limits import GuardedRoute, error_responses

router = APIRouter(tags=["faults"], route_class=GuardedRoute)

RuleId = Annotated[str, Path(min_length=1, max_length=64, description="A rule's id.")]


@router.get("/faults", responses=error_responses(503))
def list_faults(injector: InjectorDep) -> FaultsView:
    """Active rules, recent kills (most recent last) and the schedule's progress."""
    return injector.view()


@router.post(
    "/faults",
    status_code=status.HTTP_201_CREATED,
    dependencies=[Authorized],
    responses=error_responses(401, 404, 413, 415, 503),
)
def create_fault(injector: InjectorDep, fault: Annotated[FaultRequest, Body()]) -> FaultCreated:
    try:
        return injector.add(fault)
    except UnknownRobots as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from None


@router.delete(
    "/faults/{rule_id}", dependencies=[Authorized], responses=error_responses(401, 404, 413, 503)
)
def delete_fault(injector: InjectorDep, rule_id: RuleId) -> FaultRule:
    try:
        return injector.remove(rule_id)
    except UnknownRule as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from None


@router.post("/reset", dependencies=[Authorized], responses=error_responses(401, 413, 503))
def reset(injector: InjectorDep) -> ResetDone:
    """Clear every rule; kills already done and the schedule are unaffected."""
    return injector.reset()
