"""Validation errors as a person reads them, in FastAPI's usual 422 shape.

`{"detail": [{"field": "rate", "reason": "Input should be ...", "loc": [...], "msg": ...,
"type": ...}]}`: `field` is the dotted path inside the body, without the `type` tag of the
fault variant (`rate`, not `drop.rate`), or a parameter's name (`rule_id`, `loc` then
starting with "path"); `reason` is the message without pydantic's
"Value error, " prefix. `loc` and `msg` carry the same, so generic FastAPI clients (and
`mrcf faults`) print one `field: reason` line per error. Nothing is echoed whole: fields
and reasons are cut to a few hundred characters and at most 100 errors are listed
(services/protocol/http_limits.py `clip_errors`).
"""

from __future__ import annotations

from typing import Any

from fastapi import Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from netem.schemas import FAULT_TYPES
from services.protocol.http_limits import clip_errors

PARAMETER_SOURCES = ("path", "query", "header", "cookie")


def _source(err: dict[str, Any]) -> str:
    """Where the error is: "body", or a parameter's location ("path" for a rule id)."""
    loc = err.get("loc", ())
    return str(loc[0]) if loc and loc[0] in PARAMETER_SOURCES else "body"


def _field(err: dict[str, Any]) -> str:
    if err.get("type") == "json_invalid":
        return "body"
    loc = [str(p) for p in err.get("loc", ())]
    if loc and loc[0] in ("body", *PARAMETER_SOURCES):
        loc = loc[1:]
    if loc and loc[0] in FAULT_TYPES and _source(err) == "body":
        loc = loc[1:]
    if str(err.get("type", "")).startswith("union_tag"):
        return "type"
    return ".".join(loc) or "body"


def _reason(err: dict[str, Any]) -> str:
    kind = err.get("type")
    if kind == "json_invalid":
        return f"not valid JSON ({err.get('ctx', {}).get('error', 'decode error')})"
    if kind == "model_attributes_type" and tuple(err.get("loc", ())) == ("body",):
        return "expected a JSON object with a 'type' field (Content-Type: application/json)"
    msg = str(err.get("msg", "invalid"))
    return msg.removeprefix("Value error, ")


def _item(err: dict[str, Any]) -> dict[str, Any]:
    field, reason, source = _field(err), _reason(err), _source(err)
    loc = [source, *field.split(".")] if field != "body" else ["body"]
    return {"field": field, "reason": reason, "loc": loc, "msg": reason, "type": err.get("type")}


async def validation_error(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    return JSONResponse(
        status_code=status.HTTP_422_UNPROCESSABLE_CONTENT,
        content={"detail": clip_errors([_item(e) for e in exc.errors()])},
    )
