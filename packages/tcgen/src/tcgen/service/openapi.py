"""What the OpenAPI document says beyond FastAPI's own: every status a route can answer, each
with the one error body the API really sends, `{"detail", "field"}` (FastAPI alone declares only
422, with a schema of its own that we never send); `config`'s exact schema; the bearer scheme.
A client generated from the document then handles every answer."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import FastAPI
from pydantic import BaseModel, Field

from .auth import OPEN_PATHS
from .config_schema import config_schema, mesh_folders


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


def install(app: FastAPI, meshes_root: Path, token: bool) -> None:
    """Patch the app's OpenAPI document where FastAPI cannot say it: `config` as its exact JSON
    Schema (with the mesh folders there are when the document is first asked for) instead of
    "any object", and, with a token, the bearer scheme every path but the open ones needs."""
    generate = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            doc = generate()
            request = doc["components"]["schemas"]["JobRequest"]
            request["properties"]["config"] = config_schema(mesh_folders(meshes_root))
            for operation in (op for item in doc["paths"].values() for op in item.values()):
                for status, response in operation.get("responses", {}).items():
                    if status[0] in "45" and "content" in response:
                        # FastAPI files them under the route's media type (text/plain for
                        # /metrics); errors are always JSON
                        schema = next(iter(response["content"].values())).get("schema")
                        response["content"] = {"application/json": {"schema": schema}}
            if token:
                doc["components"]["securitySchemes"] = {
                    "bearer": {"type": "http", "scheme": "bearer"}
                }
                doc["security"] = [{"bearer": []}]
                for path in OPEN_PATHS:
                    for operation in doc["paths"].get(path, {}).values():
                        operation["security"] = []
        return app.openapi_schema  # type: ignore[return-value]

    app.openapi = openapi  # type: ignore[method-assign]
