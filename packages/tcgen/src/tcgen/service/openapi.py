"""What the OpenAPI document says about errors: every status a route can answer, each with the
one body the API really sends, `{"detail", "field"}`, so a client generated from the document
handles them (FastAPI alone declares only 422, with a schema of its own that we never send)."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field


class ErrorOut(BaseModel):
    """The body of every error response."""

    detail: str = Field(
        description="what is wrong, naming the input (at most 200 characters of it)"
    )
    field: str | None = Field(description="the request field at fault, or null")


WHY = {
    400: "the body is not JSON, or the Host header names another site (field `Host`)",
    401: "the bearer token is missing or wrong",
    404: "no such job, or a shard name its manifest does not list",
    409: "the job is not in a state that allows this, or the listed shard is damaged on disk",
    410: "the listed shard is gone from the disk",
    413: "the request body is over 1 MiB",
    416: "the requested range is outside the shard",
    422: "a field is invalid: out of range, of the wrong type, or unknown",
    500: "the job's manifest cannot be read",
}


def declared(*codes: int) -> dict[int | str, dict[str, Any]]:
    """`responses=` entries for these statuses, all with the ErrorOut body."""
    return {code: {"model": ErrorOut, "description": WHY[code]} for code in codes}


def app_errors(token: bool) -> dict[int | str, dict[str, Any]]:
    """What any route can answer, from the middleware in front of it all."""
    return declared(400, 413, *([401] if token else []))
