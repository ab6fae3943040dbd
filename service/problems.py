"""RFC 9457 problem details (`application/problem+json`) for every error the service answers."""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from service.logs import REQUEST_ID, REQUEST_ID_HEADER

PROBLEM_MEDIA_TYPE = "application/problem+json"
PROBLEM_BASE_URI = "https://eetc.example/problems/"

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ProblemKind:
    """One kind of problem: its `type` URI slug, title and HTTP status."""

    slug: str
    title: str
    status: int

    @property
    def type(self) -> str:
        """The `type` URI; `about:blank` for a bare HTTP status (RFC 9457 §4.2.1)."""
        return PROBLEM_BASE_URI + self.slug if self.slug else "about:blank"


VALIDATION = ProblemKind("validation", "The request is not valid", 422)
BAD_REQUEST = ProblemKind("bad-request", "The body cannot be read", 400)
INFEASIBLE = ProblemKind("infeasible", "No plan satisfies the request", 422)
NOT_FOUND = ProblemKind("not-found", "Not found", 404)
METHOD_NOT_ALLOWED = ProblemKind("method-not-allowed", "Method not allowed", 405)
UNAUTHORIZED = ProblemKind("unauthorized", "Missing or wrong API key", 401)
BODY_TOO_LARGE = ProblemKind("body-too-large", "The request body is too large", 413)
BODY_TIMEOUT = ProblemKind("body-timeout", "The request body did not arrive in time", 408)
UNSUPPORTED_MEDIA_TYPE = ProblemKind("unsupported-media-type", "Send application/json", 415)
OVERLOADED = ProblemKind("overloaded", "Every solve slot is busy", 503)
NOT_READY = ProblemKind("not-ready", "The service is not ready", 503)
BUSY = ProblemKind("busy", "Too many requests in progress", 503)
STORE_UNAVAILABLE = ProblemKind("store-unavailable", "The plan store cannot be used", 503)
SOLVER_FAILURE = ProblemKind("solver-failure", "The solver could not produce a plan", 503)
BATCHES_UNAVAILABLE = ProblemKind("batches-unavailable", "The batch engine cannot be used", 503)
DEADLINE = ProblemKind("deadline", "The request deadline passed", 504)
INTERNAL = ProblemKind("internal", "Internal error", 500)

_BY_STATUS = {k.status: k for k in (BAD_REQUEST, NOT_FOUND, METHOD_NOT_ALLOWED, BODY_TOO_LARGE)}
_DETAILS = {BAD_REQUEST: "the body cannot be decoded: send JSON text in UTF-8"}
"""Details that replace the framework's own."""


class FieldError(BaseModel):
    """One invalid field: its dotted path in the request body and what is wrong with it."""

    field: str = Field(examples=["line.speed_limits.0.start_m"])
    message: str


class Problem(BaseModel):
    """An RFC 9457 problem; the extension members appear only where they apply."""

    type: str = Field(examples=[VALIDATION.type])
    title: str
    status: int
    detail: str
    instance: str | None = Field(default=None, description="The request path.")
    errors: list[FieldError] | None = Field(
        default=None, description="Validation problems: every invalid field."
    )
    infeasible_kind: str | None = Field(
        default=None,
        description="Infeasible problems: running_time, start_speed, end_speed, traction or "
        "timing_window.",
    )
    minimum_running_time_s: float | None = Field(
        default=None, description="Infeasible problems: the shortest running time possible (s)."
    )
    field: str | None = Field(
        default=None,
        description="Infeasible problems: the request field to change.",
        examples=["timetable.timing_points[0].latest_s"],
    )
    earliest_s: float | None = Field(
        default=None,
        description="timing_window problems: the earliest time (s from the journey's departure) "
        "the named stop or timing point can be reached.",
    )


class ProblemError(Exception):
    """Raised anywhere in the service to answer a problem."""

    def __init__(
        self,
        kind: ProblemKind,
        detail: str,
        *,
        headers: Mapping[str, str] | None = None,
        **extensions: Any,
    ) -> None:
        super().__init__(detail)
        self.kind = kind
        self.detail = detail
        self.headers = dict(headers or {})
        self.extensions = extensions


def problem_json(kind: ProblemKind, detail: str, instance: str | None, **extensions: Any) -> bytes:
    """The problem document as JSON bytes (members that are None are left out)."""
    problem = Problem(
        type=kind.type,
        title=kind.title,
        status=kind.status,
        detail=detail,
        instance=instance,
        **extensions,
    )
    return problem.model_dump_json(exclude_none=True).encode()


def problem_response(
    kind: ProblemKind,
    detail: str,
    instance: str | None,
    headers: Mapping[str, str] | None = None,
    **extensions: Any,
) -> Response:
    """A problem as a response with the problem media type."""
    return Response(
        content=problem_json(kind, detail, instance, **extensions),
        status_code=kind.status,
        headers=headers,
        media_type=PROBLEM_MEDIA_TYPE,
    )


_FIELD_PREFIX = re.compile(
    r"^([a-z_][a-z0-9_]*(?:\[\d+\])*(?:\.[a-z_][a-z0-9_]*(?:\[\d+\])*)*)[\s:=]"
)


_UNION_TAGS = {"train": ("preset", "spec")}
"""Tagged-union fields: pydantic puts the member's tag in the error location, the wire has none."""


def error_field(loc: Sequence[int | str], message: str) -> FieldError:
    """A validation error as a dotted field path and its message.

    Model-level validators name the field first in their message (`speed_limits[1].start_m = …`):
    that path is appended to the location, so the client sees the field, not the model.
    """
    parts = [str(p) for p in loc]
    if parts[:1] == ["body"]:
        parts = parts[1:]
    parts = [p for k, p in enumerate(parts) if not (k and p in _UNION_TAGS.get(parts[k - 1], ()))]
    message = message.removeprefix("Value error, ")
    match = _FIELD_PREFIX.match(message)
    if match and any(c in match.group(1) for c in "_.["):
        parts += re.sub(r"\[(\d+)\]", r".\1", match.group(1)).split(".")
        message = ".".join(parts) + message[match.end(1) :]
    return FieldError(field=".".join(parts) or "body", message=message)


def validation_problem(errors: Sequence[FieldError]) -> ProblemError:
    """A 422 validation problem listing every field; the detail names the first and its fix."""
    first = errors[0]
    named = first.message.startswith(first.field)
    detail = first.message if named else f"{first.field}: {first.message}"
    more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
    return ProblemError(VALIDATION, detail + more, errors=[e.model_dump() for e in errors])


def _request_validation_errors(exc: RequestValidationError) -> list[FieldError]:
    out = []
    for err in exc.errors():
        if err.get("type") == "json_invalid":
            ctx = err.get("ctx") or {}
            out.append(
                FieldError(
                    field="body",
                    message=f"invalid JSON at character {err['loc'][-1]}: "
                    f"{ctx.get('error', err['msg'])}",
                )
            )
        else:
            out.append(error_field(err.get("loc", ()), str(err.get("msg", ""))))
    return out or [FieldError(field="body", message="the body is not valid")]


async def _on_problem(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, ProblemError)
    return problem_response(
        exc.kind, exc.detail, request.url.path, headers=exc.headers, **exc.extensions
    )


async def _on_validation(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, RequestValidationError)
    return await _on_problem(request, validation_problem(_request_validation_errors(exc)))


async def _on_http(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, StarletteHTTPException)
    kind = _BY_STATUS.get(exc.status_code) or ProblemKind(
        "", HTTPStatus(exc.status_code).phrase, exc.status_code
    )
    detail = _DETAILS.get(kind, str(exc.detail))
    return problem_response(kind, detail, request.url.path, headers=exc.headers)


async def _on_internal(request: Request, exc: Exception) -> Response:
    request_id = request.scope.get(REQUEST_ID, "")
    log.error(
        "unhandled error on %s %s",
        request.method,
        request.url.path,
        exc_info=exc,
        extra={"fields": {"request_id": request_id}},
    )
    detail = "the service failed unexpectedly: retry, and report it if it persists"
    # Answered outside the middleware that adds the id, so it is added here.
    headers = {REQUEST_ID_HEADER: request_id} if request_id else None
    return problem_response(INTERNAL, detail, request.url.path, headers=headers)


def install_problem_handlers(app: FastAPI) -> None:
    """Answer every error of `app` as a problem."""
    app.add_exception_handler(ProblemError, _on_problem)
    app.add_exception_handler(RequestValidationError, _on_validation)
    app.add_exception_handler(StarletteHTTPException, _on_http)
    app.add_exception_handler(Exception, _on_internal)


def problem_responses(*kinds: ProblemKind) -> dict[int | str, dict[str, Any]]:
    """OpenAPI `responses` for the problems an operation can answer (one entry per status)."""
    out: dict[int | str, dict[str, Any]] = {}
    for kind in kinds:
        entry = out.setdefault(kind.status, {"model": Problem, "description": ""})
        sep = "; " if entry["description"] else ""
        entry["description"] += f"{sep}{kind.title} (`{kind.type}`)"
    return out
