"""Hostile-input limits shared by the HTTP services (mission commander, fault injector).

Rules:
- A request body is at most `max_body_bytes` (each service's setting). `BodyLimit`, an ASGI
  middleware, answers 413 before the app runs when Content-Length says more, and counts
  the chunks of a body without a length (chunked), answering 413 as soon as the count
  passes the limit: no more than the limit plus one chunk is ever read.
- Before FastAPI reads and parses a body (`GuardedRoute`): the route's pre-body checks
  run first (authentication, registered with `before_body` next to the dependency they
  stand for), then a route that takes a JSON body refuses any other content type with a
  415 naming `application/json`. A body that JSON cannot decode (too deep, an integer of
  thousands of digits) is a 422 `json_invalid`, like any other malformed JSON.
- Errors never echo huge values: `clip` bounds what an error detail repeats of the input
  (strings cut to MAX_ECHO characters, containers to MAX_ITEMS entries, MAX_DEPTH deep),
  `shorten_text` cuts every long run inside a message and the message itself, and a 422
  lists at most MAX_ERRORS problems (then one saying how many more). `install` puts the
  middleware and these exception handlers on an app.
- Every error is JSON, `{"detail": ...}`; `error_responses` documents the codes a route
  can answer in its OpenAPI entry.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Coroutine, Mapping, Sequence
from typing import Any

from fastapi import FastAPI, Request, Response, status
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from pydantic import BaseModel
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

MAX_ECHO = 200  # characters of one echoed value (an id, a key, a string input)
MAX_MESSAGE = 1000  # characters of one message (msg, reason, a detail string)
MAX_ITEMS = 20  # entries of a list or object echoed as an error's input or context
MAX_DEPTH = 4  # nesting echoed; deeper containers are summarised
MAX_ERRORS = 100  # problems listed in one 422
JSON_TYPE = "application/json"

_LONG_RUN = re.compile(rf"\S{{{MAX_ECHO + 1},}}")
_MARKER_ROOM = 40  # room kept for the "…[N characters cut]…" marker


# --------------------------------------------------------------------- echo bounds


def _cut(text: str, limit: int) -> str:
    """`text` if short enough, else its head and tail around a marker; at most `limit`."""
    if len(text) <= limit:
        return text
    keep = max(limit - _MARKER_ROOM, 2)
    head, tail = keep * 2 // 3, keep // 3
    cut = len(text) - head - tail
    return f"{text[:head]}…[{cut} characters cut]…{text[len(text) - tail :]}"


def shorten_text(text: str, limit: int = MAX_MESSAGE) -> str:
    """A message with every run of more than MAX_ECHO non-blanks cut, then cut to `limit`."""
    if len(text) > MAX_ECHO:
        text = _LONG_RUN.sub(lambda m: _cut(m.group(0), MAX_ECHO), text)
    return _cut(text, limit)


def clip(value: Any, depth: int = 0) -> Any:
    """A JSON-able copy of `value` bounded in size (see the module rules)."""
    if value is None or isinstance(value, bool | float):
        return value
    if isinstance(value, int):
        return value if value.bit_length() <= 256 else _cut(str(value), MAX_ECHO)
    if isinstance(value, str):
        return _cut(value, MAX_ECHO)
    if isinstance(value, bytes | bytearray | memoryview):
        raw = bytes(value[: MAX_ECHO * 4])
        text = raw.decode("utf-8", errors="replace")
        return _cut(text + ("…" if len(value) > len(raw) else ""), MAX_ECHO)
    if isinstance(value, Mapping):
        if depth >= MAX_DEPTH:
            return f"<object of {len(value)} keys>"
        out: dict[str, Any] = {}
        for i, (k, v) in enumerate(value.items()):
            if i == MAX_ITEMS:
                out["…"] = f"{len(value) - MAX_ITEMS} more keys"
                break
            out[_cut(str(k), MAX_ECHO)] = clip(v, depth + 1)
        return out
    if isinstance(value, list | tuple):
        if depth >= MAX_DEPTH:
            return f"<list of {len(value)} items>"
        items = [clip(v, depth + 1) for v in value[:MAX_ITEMS]]
        if len(value) > MAX_ITEMS:
            items.append(f"…{len(value) - MAX_ITEMS} more items")
        return items
    if isinstance(value, BaseException):
        return shorten_text(str(value))
    try:
        encoded = jsonable_encoder(value)
    except Exception:  # an object FastAPI cannot encode either: say what it is
        return _cut(repr(value), MAX_ECHO)
    if isinstance(encoded, str):
        return _cut(encoded, MAX_ECHO)
    return clip(encoded, depth) if depth < MAX_DEPTH else _cut(str(encoded), MAX_ECHO)


def clip_error(err: Mapping[str, Any]) -> dict[str, Any]:
    """One error of a 422 (`loc`, `msg`, `type`, maybe `input`, `ctx`, `field`, `reason`)."""
    out: dict[str, Any] = {}
    for key, value in err.items():
        if key in ("msg", "reason") and isinstance(value, str):
            out[key] = shorten_text(value)
        elif key == "field" and isinstance(value, str):
            out[key] = shorten_text(value, MAX_ECHO * 2)
        elif key == "loc" and isinstance(value, list | tuple):
            out[key] = [p if isinstance(p, int) else _cut(str(p), MAX_ECHO) for p in value[:32]]
        else:
            out[key] = clip(value, 1)
    return out


def clip_errors(errors: Sequence[Any]) -> list[Any]:
    """At most MAX_ERRORS clipped errors, then one saying how many were left out."""
    out: list[Any] = [
        clip_error(e) if isinstance(e, Mapping) else clip(e, 1) for e in errors[:MAX_ERRORS]
    ]
    if len(errors) > MAX_ERRORS:
        more = len(errors) - MAX_ERRORS
        msg = f"and {more} more problems (only the first {MAX_ERRORS} are listed)"
        out.append({"loc": ["body"], "msg": msg, "type": "too_many_errors"})
    return out


def clip_detail(detail: Any) -> Any:
    """An HTTPException's detail, bounded: a message, a list of errors, or anything else."""
    if isinstance(detail, str):
        return shorten_text(detail)
    if isinstance(detail, list | tuple):
        return clip_errors(detail)
    return clip(detail, 1)


# --------------------------------------------------------------------- body size


class BodyTooLarge(HTTPException):
    """The request body passed the service's limit (answered 413)."""

    def __init__(self, limit: int, length: int | None = None) -> None:
        said = f" (Content-Length {length})" if length is not None else ""
        super().__init__(
            status.HTTP_413_CONTENT_TOO_LARGE,
            f"request body too large{said}: this service accepts at most {limit} bytes",
        )


async def _answer(send: Send, status_code: int, detail: str) -> None:
    response = JSONResponse({"detail": detail}, status_code=status_code)
    await send(
        {"type": "http.response.start", "status": status_code, "headers": response.raw_headers}
    )
    await send({"type": "http.response.body", "body": response.body})


class BodyLimit:
    """ASGI middleware: at most `max_bytes` of request body (see the module rules)."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        lengths = [v for k, v in scope["headers"] if k == b"content-length"]
        if lengths:
            raw = lengths[0].decode("latin-1").strip()
            if len(lengths) > 1 or not raw.isdigit():
                await _answer(send, status.HTTP_400_BAD_REQUEST, "invalid Content-Length header")
                return
            if int(raw) > self.max_bytes:
                exc = BodyTooLarge(self.max_bytes, int(raw))
                await _answer(send, exc.status_code, str(exc.detail))
                return

        received = 0
        started = False

        async def limited_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    raise BodyTooLarge(self.max_bytes)
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except BodyTooLarge as exc:  # raised where no exception handler answered it
            if started:
                raise
            await _answer(send, exc.status_code, str(exc.detail))


# --------------------------------------------------------------------- before the body

PreBodyCheck = Callable[[Request], None]
_BEFORE_BODY: dict[Callable[..., Any], PreBodyCheck] = {}


def before_body(dependency: Callable[..., Any], check: PreBodyCheck) -> None:
    """Have GuardedRoute run `check(request)` before reading the body of every route that
    declares `dependency` among its `dependencies=[...]`; `check` raises to refuse."""
    _BEFORE_BODY[dependency] = check


def _declares_body(request: Request) -> bool:
    headers = request.headers
    return headers.get("content-length", "0") != "0" or "transfer-encoding" in headers


def _is_json(content_type: str) -> bool:
    media = content_type.split(";", 1)[0].strip().lower()
    kind, _, sub = media.partition("/")
    return kind == "application" and (sub == "json" or sub.endswith("+json"))


def require_json(request: Request) -> None:
    """415 unless a body that is there is declared as JSON."""
    content_type = request.headers.get("content-type")
    if not _declares_body(request) or (content_type is not None and _is_json(content_type)):
        return
    given = f"Content-Type {content_type!r}" if content_type else "no Content-Type"
    raise HTTPException(
        status.HTTP_415_UNSUPPORTED_MEDIA_TYPE,
        shorten_text(f"{given}: this endpoint takes a JSON body, send '{JSON_TYPE}'"),
    )


def _undecodable(exc: HTTPException) -> RequestValidationError | None:
    """FastAPI's 400 for a body json.loads refused (not a JSONDecodeError) as a 422."""
    cause = exc.__cause__
    if exc.status_code != 400 or not isinstance(cause, ValueError | RecursionError):
        return None
    reason = "nested too deeply" if isinstance(cause, RecursionError) else str(cause)
    err = {
        "type": "json_invalid",
        "loc": ("body",),
        "msg": "JSON decode error",
        "input": {},
        "ctx": {"error": shorten_text(reason, MAX_ECHO)},
    }
    return RequestValidationError([err])


class GuardedRoute(APIRoute):
    """An APIRoute whose pre-body checks and content-type check run before FastAPI reads
    the body (FastAPI itself reads and parses it before solving any dependency)."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()
        calls = [d.call for d in self.dependant.dependencies if d.call is not None]
        checks = [c for call in calls if (c := _BEFORE_BODY.get(call)) is not None]
        takes_json = self.body_field is not None
        if not checks and not takes_json:
            return handler

        async def guarded(request: Request) -> Response:
            for check in checks:
                check(request)
            if takes_json:
                require_json(request)
            try:
                return await handler(request)
            except HTTPException as exc:
                if (invalid := _undecodable(exc)) is not None:
                    raise invalid from exc
                raise

        return guarded


# --------------------------------------------------------------------- handlers, docs


async def clipped_http_error(request: Request, exc: Exception) -> Response:
    """FastAPI's HTTPException answer with its detail bounded."""
    assert isinstance(exc, HTTPException)
    headers = getattr(exc, "headers", None)
    if exc.status_code < 200 or exc.status_code in (204, 304):
        return Response(status_code=exc.status_code, headers=headers)
    return JSONResponse(
        {"detail": clip_detail(exc.detail)}, status_code=exc.status_code, headers=headers
    )


async def clipped_validation_error(request: Request, exc: Exception) -> Response:
    """FastAPI's 422 with every echoed value bounded."""
    assert isinstance(exc, RequestValidationError)
    return JSONResponse(
        {"detail": clip_errors(exc.errors())}, status_code=status.HTTP_422_UNPROCESSABLE_CONTENT
    )


def install(app: FastAPI, max_body_bytes: int, *, validation_handler: bool = True) -> None:
    """The body limit and the bounded error handlers (see the module rules) on `app`."""
    app.add_middleware(BodyLimit, max_bytes=max_body_bytes)
    app.add_exception_handler(HTTPException, clipped_http_error)
    if validation_handler:
        app.add_exception_handler(RequestValidationError, clipped_validation_error)


class ErrorOut(BaseModel):
    """An error answer: what went wrong and what to do about it."""

    detail: str


_DESCRIPTIONS: dict[int, str] = {
    400: "Malformed request (an invalid Content-Length).",
    401: "Missing or wrong bearer token (the service runs with MRCF_API_TOKEN).",
    404: "No such resource.",
    409: "Conflicts with the current state.",
    413: "Request body larger than the service accepts.",
    415: "Body not sent as application/json.",
    502: "An upstream service could not be reached.",
    503: "The service is starting or stopping; retry in a few seconds.",
}


def error_responses(
    *codes: int, success: Mapping[int, str] | None = None
) -> dict[int | str, dict[str, Any]]:
    """OpenAPI `responses=` for these error codes, each `{"detail": "..."}`, plus any
    `success` codes (code: description) the route answers besides its default."""
    out: dict[int | str, dict[str, Any]] = {
        code: {"description": text} for code, text in (success or {}).items()
    }
    out |= {code: {"model": ErrorOut, "description": _DESCRIPTIONS[code]} for code in codes}
    return out
