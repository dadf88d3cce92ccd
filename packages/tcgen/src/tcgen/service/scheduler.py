"""The scheduler: runs queued jobs, sharing the server's workers fairly between them.

Each running job is a thread calling `run_job` (or `run_job_ray`) on its own directory under
`DATA/jobs/`. Its worker count is a live budget, the server's workers divided evenly among
the running jobs (the earliest started get the remainder), so a job that starts beside
another takes half the pool and gives it back when it ends. At most one job per worker runs;
the rest wait in creation order.

Stopping the server stops the jobs without cancelling them: they go back to `queued` and
resume from their manifests when a server starts on the same data directory again.
"""

from __future__ import annotations

import logging
import os
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..config import GeneratorConfig
from ..jobs import (
    DEFAULT_RECYCLE_AFTER,
    DEFAULT_SAMPLE_FN,
    THREAD_VARS,
    JobError,
    JobResult,
    Progress,
    run_job,
    worker_budget,
)
from ..sample import SCHEMA_VERSION
from ..shards import DatasetError, Manifest
from ..version import __version__
from .metrics import Metrics
from .states import JobState
from .store import Job, JobStore

log = logging.getLogger("tcgen.service")
STOP_TIMEOUT = 30.0  # seconds a stopping server waits for its jobs' workers
CLUSTER_POLL = 5.0  # seconds between looks at a Ray cluster's CPU count


@dataclass
class Backend:
    """Where samples are made: `run` has `run_job`'s signature; `size()` is the number of
    workers to share out (it may change: a Ray cluster grows and shrinks)."""

    name: str
    run: Callable[..., JobResult]
    size: Callable[[], int]
    close: Callable[[], None] = lambda: None


def open_backend(name: str, workers: int | None, ray_address: str | None = None) -> Backend:
    """The local process pool, or a connection to Ray (started locally without an address)."""
    if name == "local":
        return Backend("local", run_job, worker_budget(workers))
    if name != "ray":
        raise ValueError(f"unknown backend {name!r}; local or ray")
    from functools import partial

    from ..jobs_ray import cluster_cpus, connect, run_job_ray

    started = connect(ray_address, workers)

    def close() -> None:
        if started:
            import ray

            ray.shutdown()

    # without --workers, follow the cluster as nodes join and leave
    size = worker_budget(workers) if workers else _cached(cluster_cpus, CLUSTER_POLL)
    return Backend("ray", partial(run_job_ray, address=ray_address), size, close)


def _cached(fn: Callable[[], int], seconds: float) -> Callable[[], int]:
    """`fn`, asked at most once per `seconds` (the share is read several times a second)."""
    last = [-seconds, 1]

    def get() -> int:
        now = time.monotonic()
        if now - last[0] >= seconds:
            last[0], last[1] = now, fn()
        return int(last[1])

    return get


@dataclass
class _Running:
    job: Job
    order: int
    cancel: threading.Event = field(default_factory=threading.Event)
    thread: threading.Thread | None = None
    progress: Progress | None = None


class Scheduler:
    def __init__(
        self,
        store: JobStore,
        jobs_dir: Path,
        backend: Backend,
        metrics: Metrics,
        *,
        sample_fn: str = DEFAULT_SAMPLE_FN,
        recycle_after: int = DEFAULT_RECYCLE_AFTER,
    ) -> None:
        self.store = store
        self.jobs_dir = jobs_dir
        self.backend = backend
        self.metrics = metrics
        self.sample_fn = sample_fn
        self.recycle_after = recycle_after
        self._running: dict[str, _Running] = {}
        self._lock = threading.RLock()
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._started = 0
        self._thread: threading.Thread | None = None

    @property
    def workers(self) -> int:
        return max(1, self.backend.size())

    def job_dir(self, job_id: str) -> Path:
        return self.jobs_dir / job_id

    # --- the API's side -------------------------------------------------------------------

    def submit(self, n: int, shard_size: int, seed: int, config: GeneratorConfig) -> Job:
        job = self.store.create(n, shard_size, seed, config.to_dict(), __version__, SCHEMA_VERSION)
        self._wake.set()
        return job

    def cancel(self, job_id: str) -> Job | None:
        """Cancel a queued job at once, or tell a running one to stop (it then becomes
        `cancelled` within a second or two). Finished jobs are left as they are."""
        with self._lock:  # against admission: a job is either still queued or registered
            job = self.store.get(job_id)
            if job is None or job.state.terminal:
                return job
            self.store.request_cancel(job_id)
            done = self.store.move(
                job_id, JobState.CANCELLED, only_from=[JobState.QUEUED], finished=time.time()
            )
            if done:
                return done
            running = self._running.get(job_id)
            if running:
                running.cancel.set()
        return self.store.get(job_id)

    def retry(self, job_id: str) -> Job | None:
        """Queue a failed job again (it resumes: finished shards are kept); None unless the
        job is failed."""
        job = self.store.move(
            job_id, JobState.QUEUED, only_from=[JobState.FAILED], error=None, finished=None
        )
        if job is not None:
            log.info("job %s: retried", job_id)
            self._wake.set()
        return job

    def live(self, job_id: str) -> tuple[Progress | None, int]:
        """A running job's latest progress and its share of the workers (None, 0 otherwise)."""
        with self._lock:
            r = self._running.get(job_id)
            return (r.progress, self.share(job_id)) if r else (None, 0)

    def shares(self) -> dict[str, int]:
        with self._lock:
            return {job_id: self.share(job_id) for job_id in self._running}

    def share(self, job_id: str) -> int:
        """The job's fair share of the workers: an even split, the remainder to the eldest."""
        with self._lock:
            order = sorted(self._running.values(), key=lambda r: r.order)
            ids = [r.job.id for r in order]
        if job_id not in ids:
            return 1
        base, extra = divmod(self.workers, len(ids))
        return max(1, base + (ids.index(job_id) < extra))

    # --- life -----------------------------------------------------------------------------

    def start(self) -> None:
        """Resume what a previous server left running, then start admitting jobs."""
        # Thread limits for every worker of every job, set once here: job threads spawn
        # workers concurrently, and per-spawn changes to os.environ would race.
        per = str(max(1, (os.cpu_count() or 1) // self.workers))
        for var in THREAD_VARS:
            os.environ.setdefault(var, per)
        for job in self.store.recover():
            log.info("job %s was running when the server stopped: %s", job.id, job.state)
        self._thread = threading.Thread(target=self._loop, name="tcgen-scheduler", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = STOP_TIMEOUT) -> None:
        """Stop admitting, stop the running jobs (back to queued) and wait for them."""
        self._stopping.set()
        self._wake.set()
        if self._thread:
            self._thread.join(timeout)
        with self._lock:
            threads = [r.thread for r in self._running.values() if r.thread]
        deadline = time.monotonic() + timeout
        for t in threads:
            t.join(max(0.0, deadline - time.monotonic()))

    def _loop(self) -> None:
        while not self._stopping.is_set():
            try:
                self._admit()
            except Exception:  # a broken store must not silently end scheduling
                log.exception("scheduler: admitting jobs failed")
            self._wake.wait(1.0)
            self._wake.clear()

    def _admit(self) -> None:
        with self._lock:
            free = self.workers - len(self._running)
            if free <= 0 or self._stopping.is_set():
                return
            for job in self.store.jobs(JobState.QUEUED)[:free]:
                if job.cancel_requested:
                    self.store.move(job.id, JobState.CANCELLED, finished=time.time())
                    continue
                moved = self.store.move(
                    job.id, JobState.RUNNING, started=job.started or time.time()
                )
                if moved is None:
                    continue
                self._started += 1
                r = _Running(moved, self._started)
                r.thread = threading.Thread(
                    target=self._run, args=(r,), name=f"tcgen-job-{job.id}", daemon=True
                )
                self._running[job.id] = r
                r.thread.start()

    def _run(self, r: _Running) -> None:
        job = r.job
        seen = {"generated": 0, "restarts": 0}

        def progress(p: Progress) -> None:
            self.metrics.add(p.generated - seen["generated"], p.worker_restarts - seen["restarts"])
            seen.update(generated=p.generated, restarts=p.worker_restarts)
            if r.progress is None or p.shards_done != r.progress.shards_done:
                self.store.set_progress(job.id, p.done, p.shards_done)
            r.progress = p

        log.info("job %s: running (%d samples, seed %d)", job.id, job.n, job.seed)
        fields: dict[str, Any]
        try:
            result = self.backend.run(
                self.job_dir(job.id),
                job.n,
                GeneratorConfig.from_dict(job.config),
                job.seed,
                job.shard_size,
                lambda: self.share(job.id),
                progress=progress,
                should_stop=lambda: r.cancel.is_set() or self._stopping.is_set(),
                sample_fn=self.sample_fn,
                recycle_after=self.recycle_after,
                log=lambda m: log.warning("job %s: %s", job.id, m),
            )
            m = result.manifest
            fields = {"done": m.done, "shards_done": len(m.shards)}
            if result.state == "succeeded":
                to = JobState.SUCCEEDED
            elif r.cancel.is_set():
                to = JobState.CANCELLED
            else:
                to = JobState.QUEUED  # the server is stopping; it resumes at the next start
        except (JobError, DatasetError, ValueError) as e:
            to, fields = JobState.FAILED, {"error": str(e), **self._counts(job.id)}
        except Exception as e:
            log.exception("job %s: unexpected error", job.id)
            error = f"internal error: {type(e).__name__}: {e}\n{traceback.format_exc(limit=5)}"
            to, fields = JobState.FAILED, {"error": error, **self._counts(job.id)}
        if to.terminal:
            fields["finished"] = time.time()
        with self._lock:
            self.store.move(job.id, to, **fields)
            del self._running[job.id]
        log.info("job %s: %s", job.id, to)
        self._wake.set()

    def _counts(self, job_id: str) -> dict[str, int]:
        """done and shards_done as the job's manifest has them (after a failure)."""
        try:
            m = Manifest.load(self.job_dir(job_id))
        except DatasetError:
            m = None
        return {"done": m.done, "shards_done": len(m.shards)} if m else {}
