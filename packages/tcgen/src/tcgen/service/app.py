"""The FastAPI application: DESIGN.md's "HTTP API", over the store and the scheduler.

Handlers are plain functions (FastAPI runs them in its thread pool) because everything they
touch, SQLite and the manifest, is blocking and quick. A shard is served only if the job's
manifest lists its name: the name is looked up, never joined onto a path, so no request can
make the server read another file.
"""

from __future__ import annotations

import re
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass
from pathlib import Path

from fastapi import FastAPI, Query, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, PlainTextResponse

from ..echo import echo
from ..jobs import DEFAULT_RECYCLE_AFTER, DEFAULT_SAMPLE_FN
from ..shards import DatasetError, Manifest, ShardEntry
from ..version import __version__
from . import errors, openapi, samples, web
from .auth import BearerAuth
from .guards import BodyLimit, HostCheck
from .integrity import ShardVerifier
from .metrics import Metrics
from .models import Created, JobRequest, JobStatus, ShardOut, job_status, parse_config
from .openapi import app_errors, declared
from .scheduler import Backend, Scheduler
from .states import JobState
from .store import Job, JobStore

JOB_ID = re.compile(r"[0-9a-f]{12}")
SHARD_MEDIA_TYPE = "application/octet-stream"  # MCAP has no registered media type

DESCRIPTION = """Generate tool-construction datasets on demand: submit a job, follow its
progress, download its MCAP shards. Every error is `{"detail": ..., "field": ...}`.
With `--token-file`, every endpoint but `/healthz` needs `Authorization: Bearer <token>`."""


@dataclass(frozen=True)
class Settings:
    """What `tcgen serve` was asked for."""

    data_dir: Path
    backend: Backend
    token: str | None = None
    # Host names the server answers to besides its loopback ones; None: no Host check
    allowed_hosts: frozenset[str] | None = None
    sample_fn: str = DEFAULT_SAMPLE_FN
    recycle_after: int = DEFAULT_RECYCLE_AFTER

    @property
    def jobs_dir(self) -> Path:
        return self.data_dir / "jobs"

    @property
    def meshes_dir(self) -> Path:
        return self.data_dir / "meshes"


def create_app(settings: Settings) -> FastAPI:
    """The app; its lifespan starts the scheduler (resuming interrupted jobs) and stops it."""
    settings.jobs_dir.mkdir(parents=True, exist_ok=True)
    store = JobStore(settings.data_dir)
    metrics = Metrics()
    verifier = ShardVerifier()
    scheduler = Scheduler(
        store,
        settings.jobs_dir,
        settings.backend,
        metrics,
        sample_fn=settings.sample_fn,
        recycle_after=settings.recycle_after,
    )

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        scheduler.start()
        try:
            yield
        finally:
            await run_in_threadpool(scheduler.stop)
            settings.backend.close()
            store.close()

    app = FastAPI(
        title="tcgen job service",
        version=__version__,
        description=DESCRIPTION,
        lifespan=lifespan,
        responses=app_errors(bool(settings.token)),
    )
    errors.install(app)
    openapi.install(app, settings.meshes_dir, bool(settings.token))
    # the last added runs first: the Host check, then the token, then the body cap
    app.add_middleware(BodyLimit)  # type: ignore[arg-type]
    if settings.token:
        app.add_middleware(BearerAuth, token=settings.token)  # type: ignore[arg-type]
    if settings.allowed_hosts is not None:
        app.add_middleware(HostCheck, allowed=settings.allowed_hosts)  # type: ignore[arg-type]

    def get_job(job_id: str) -> Job:
        job = store.get(job_id) if JOB_ID.fullmatch(job_id) else None
        if job is None:
            raise errors.ApiError(404, f"no job {echo(job_id)}", "id")
        return job

    def status(job: Job) -> JobStatus:
        live, workers = scheduler.live(job.id)
        return job_status(job, live, workers)

    def manifest_entries(job: Job) -> dict[str, ShardEntry]:
        try:
            m = Manifest.load(scheduler.job_dir(job.id))
        except DatasetError as e:
            raise errors.ApiError(500, f"job {job.id}: {e}") from None
        return {e.name: e for e in m.shards} if m else {}

    @app.post(
        "/v1/jobs", status_code=201, response_model=Created, tags=["jobs"], responses=declared(422)
    )
    def create_job(body: JobRequest, response: Response) -> Created:
        """Queue a job of `n` samples; it starts when a worker is free."""
        config = parse_config(body.config, settings.meshes_dir)
        job = scheduler.submit(body.n, body.shard_size, body.seed, config)
        response.headers["Location"] = f"/v1/jobs/{job.id}"
        return Created(id=job.id, state=job.state)

    @app.get("/v1/jobs", response_model=list[JobStatus], tags=["jobs"], responses=declared(422))
    def list_jobs(state: JobState | None = Query(None)) -> list[JobStatus]:  # noqa: B008
        """Every job in creation order, or those in one state."""
        return [status(j) for j in store.jobs(state)]

    @app.get(
        "/v1/jobs/{job_id}", response_model=JobStatus, tags=["jobs"], responses=declared(404, 422)
    )
    def get_status(job_id: str) -> JobStatus:
        """State and progress of one job."""
        return status(get_job(job_id))

    @app.post(
        "/v1/jobs/{job_id}/cancel",
        response_model=JobStatus,
        tags=["jobs"],
        responses=declared(404, 409, 422),
    )
    def cancel_job(job_id: str) -> JobStatus:
        """Cancel a queued or running job; shards already written stay valid and listed.
        A running job reports `cancel_requested` until it has stopped (a second or two)."""
        job = get_job(job_id)
        if job.state in (JobState.SUCCEEDED, JobState.FAILED):
            raise errors.ApiError(409, f"job {job_id} already {job.state}", "id")
        got = scheduler.cancel(job_id)
        assert got is not None
        return status(got)

    @app.post(
        "/v1/jobs/{job_id}/retry",
        response_model=JobStatus,
        tags=["jobs"],
        responses=declared(404, 409, 422),
    )
    def retry_job(job_id: str) -> JobStatus:
        """Queue a failed job again; it resumes from its manifest, keeping the shards it
        finished (after a full disk has been cleared, say). 409 unless the job is failed."""
        job = get_job(job_id)
        got = scheduler.retry(job.id)
        if got is None:
            raise errors.ApiError(
                409, f"job {job_id} is {job.state}, only a failed job is retried", "id"
            )
        return status(got)

    @app.get(
        "/v1/jobs/{job_id}/shards",
        response_model=list[ShardOut],
        tags=["shards"],
        responses=declared(404, 422, 500),
    )
    def list_shards(job_id: str) -> list[ShardOut]:
        """The finished shards, in scene order (complete files only, at every moment)."""
        entries = manifest_entries(get_job(job_id))
        return [ShardOut(**e.to_dict()) for e in sorted(entries.values(), key=lambda e: e.scenes)]

    @app.api_route(
        "/v1/jobs/{job_id}/shards/{name}",
        methods=["GET", "HEAD"],
        response_class=FileResponse,
        tags=["shards"],
        responses={
            200: {
                "content": {SHARD_MEDIA_TYPE: {"schema": {"type": "string", "format": "binary"}}}
            },
            206: {
                "description": "the requested range of the shard",
                "content": {SHARD_MEDIA_TYPE: {"schema": {"type": "string", "format": "binary"}}},
            },
            **declared(404, 409, 410, 416, 422, 500),
        },
    )
    def download_shard(job_id: str, name: str) -> FileResponse:
        """One shard file, streamed, with Content-Length, range requests and its sha256 in
        `X-Sha256`. Only names the job's manifest lists are served, and only while the file's
        size and sha256 are the manifest's (409 if damaged, 410 if gone)."""
        job = get_job(job_id)
        entry = manifest_entries(job).get(name)
        if entry is None:
            raise errors.ApiError(404, f"job {job_id} has no shard {echo(name)}", "name")
        path = scheduler.job_dir(job.id) / entry.name
        verifier.check(path, entry, job.id)
        return FileResponse(
            path,
            media_type=SHARD_MEDIA_TYPE,
            filename=entry.name,
            headers={"X-Sha256": entry.sha256},
        )

    def listed_shards(job_id: str) -> tuple[Path, list[ShardEntry], int]:
        job = get_job(job_id)
        return scheduler.job_dir(job.id), list(manifest_entries(job).values()), job.n

    app.include_router(samples.router(listed_shards))
    web.mount(app)

    @app.get("/healthz", tags=["service"])
    def healthz() -> dict[str, str]:
        """Liveness: 200 once the server is up (no token needed)."""
        return {"status": "ok", "version": __version__}

    @app.get("/metrics", response_class=PlainTextResponse, tags=["service"])
    def get_metrics() -> PlainTextResponse:
        """Prometheus text: jobs by state, samples generated, samples/s, worker restarts."""
        text = metrics.render(store.counts(), scheduler.workers, scheduler.shares())
        return PlainTextResponse(text, media_type="text/plain; version=0.0.4")

    return app
