"""Fault rules: `GET/POST /faults`, `DELETE /faults/{id}`, `POST /reset`.

POST takes one body of netem/schemas.py (drop, delay, partition, kill) and answers 201
with the rule it created and the rule-set version that carries it; a kill also lists, per
target, how it was killed (sigkill or kill_order). Kill targets must be known agents
(`GET /agents`), else 404 and nobody is killed. DELETE of an id that is not an active
rule is 404. Mutations need the bearer token when MRCF_API_TOKEN is set.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, HTTPException, status

from netem.deps import Authorized, InjectorDep
from netem.injector import UnknownRobots, UnknownRule
from netem.rules import FaultRule
from netem.schemas import FaultCreated, FaultRequest, FaultsView, ResetDone

router = APIRouter(tags=["faults"])


@router.get("/faults")
def list_faults(injector: InjectorDep) -> FaultsView:
    """Active rules, recent kills (most recent last) and the schedule's progress."""
    return injector.view()


@router.post("/faults", status_code=status.HTTP_201_CREATED, dependencies=[Authorized])
def create_fault(injector: InjectorDep, fault: Annotated[FaultRequest, Body()]) -> FaultCreated:
    try:
        return injector.add(fault)
    except UnknownRobots as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from None


@router.delete("/faults/{rule_id}", dependencies=[Authorized])
def delete_fault(injector: InjectorDep, rule_id: str) -> FaultRule:
    try:
        return injector.remove(rule_id)
    except UnknownRule as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from None


@router.post("/reset", dependencies=[Authorized])
def reset(injector: InjectorDep) -> ResetDone:
    """Clear every rule; kills already done and the schedule are unaffected."""
    return injector.reset()
