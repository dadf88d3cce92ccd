"""Request and response bodies of the HTTP API (they are also its OpenAPI schema), and the
checks a job request must pass before it is stored."""

from __future__ import annotations

import re
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

from ..config import ConfigError, GeneratorConfig
from ..echo import echo
from ..jobs import Progress as RunProgress
from .config_schema import check_config
from .errors import ApiError
from .states import JobState
from .store import Job

MAX_N = 10_000_000
MAX_SHARD_SIZE = 10_000
# 2**53 - 1, not the generator's 2**63 - 1: a larger JSON integer is not exact in a float64,
# which JavaScript clients and JSON Schema tools hold numbers in (a seed would change in transit)
MAX_SEED = 2**53 - 1
MESH_DIR_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]*")
MAX_NAME = 255  # a longer file name is not one (ENAMETOOLONG), not a folder that is missing


def _json_int(value: Any) -> Any:
    """A JSON number with no fraction (5 or 5.0), as JSON Schema's "integer" reads it; a string,
    a boolean or 2.5 is refused rather than converted or truncated."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"must be a JSON integer, not {type(value).__name__}")
    if isinstance(value, float):
        if not value.is_integer():
            raise ValueError("must be a JSON integer, not a fraction")
        return int(value)
    return value


JsonInt = Annotated[int, BeforeValidator(_json_int)]


class JobRequest(BaseModel):
    """`POST /v1/jobs`: what to generate. Unknown fields are refused, not ignored."""

    model_config = ConfigDict(extra="forbid")

    n: JsonInt = Field(ge=1, le=MAX_N, description="samples 0..n-1")
    shard_size: JsonInt = Field(100, ge=1, le=MAX_SHARD_SIZE, description="samples per shard")
    seed: JsonInt = Field(0, ge=0, le=MAX_SEED, description="job seed")
    config: dict[str, Any] = Field(
        default_factory=dict,
        description="generator config (GeneratorConfig keys: parts, camera, resolution, "
        "noise, meshes, margin, renderer); missing keys take their defaults",
        examples=[{"resolution": "160x120", "parts": "3-6", "noise": "kinect"}],
    )


class Created(BaseModel):
    id: str
    state: JobState


class ProgressOut(BaseModel):
    done: int
    total: int
    shards_done: int
    shards_total: int


class JobStatus(BaseModel):
    """`GET /v1/jobs/{id}`. `workers` is the share of the workers a running job has now."""

    id: str
    state: JobState
    progress: ProgressOut
    error: str | None
    n: int
    shard_size: int
    seed: int
    config: dict[str, Any]
    generator: str
    schema_version: int
    created: str
    started: str | None
    finished: str | None
    cancel_requested: bool
    workers: int


class ShardOut(BaseModel):
    """One entry of the job's manifest, as `ShardEntry.to_dict()` writes it."""

    name: str
    scenes: tuple[int, int]
    count: int
    bytes: int
    sha256: str


def _time(t: float | None) -> str | None:
    if t is None:
        return None
    return datetime.fromtimestamp(t, UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def job_status(job: Job, live: RunProgress | None = None, workers: int = 0) -> JobStatus:
    """The status a client sees: the stored row, with a running job's live progress."""
    done, shards_done = (live.done, live.shards_done) if live else (job.done, job.shards_done)
    return JobStatus(
        id=job.id,
        state=job.state,
        progress=ProgressOut(
            done=done, total=job.n, shards_done=shards_done, shards_total=job.shards_total
        ),
        error=job.error,
        n=job.n,
        shard_size=job.shard_size,
        seed=job.seed,
        config=job.config,
        generator=job.generator,
        schema_version=job.schema_version,
        created=_time(job.created) or "",
        started=_time(job.started),
        finished=_time(job.finished),
        cancel_requested=job.cancel_requested,
        workers=workers,
    )


def parse_config(config: dict[str, Any], meshes_root: Path) -> GeneratorConfig:
    """The request's GeneratorConfig, or a 422 naming the key (as `config.<key>`).

    `meshes` names a folder under the server's `DATA/meshes/`, never a path: a client must not
    make the server read whatever directory it likes."""
    cfg = dict(config)
    meshes = cfg.get("meshes")
    if meshes is not None:
        if (
            not isinstance(meshes, str)
            or len(meshes) > MAX_NAME
            or not MESH_DIR_NAME.fullmatch(meshes)
        ):
            raise ApiError(422, "config.meshes: must name a folder in DATA/meshes", "config.meshes")
        folder = meshes_root / meshes
        if not folder.is_dir():
            raise ApiError(
                422, f"config.meshes: the server has no mesh folder {echo(meshes)}", "config.meshes"
            )
        cfg["meshes"] = str(folder.resolve())
    try:
        parsed = GeneratorConfig.from_dict(cfg)
    except ConfigError as e:
        raise ApiError(422, f"config.{e}", f"config.{e.field}") from None
    except (TypeError, ValueError) as e:  # e.g. a string where a number belongs
        key = next((k for k in cfg if not _valid_alone(k, cfg[k])), None)
        name = f"config.{key}" if key else "config"
        value = cfg[key] if key else cfg
        raise ApiError(422, f"{name}: {echo(value)} is not valid ({echo(str(e))})", name) from None
    check_config(config, meshes_root)  # what the generator lets through, the schema may not
    return parsed


def _valid_alone(key: str, value: Any) -> bool:
    """Whether one key passes on its own: finds the culprit of an error that names none."""
    try:
        GeneratorConfig.from_dict({key: value})
    except (TypeError, ValueError):
        return False
    return True
