"""Local, parallel, resumable generation of a job: N samples into shards in one directory.

`run_job` is what `tcgen shard` and the HTTP service call; `jobs_ray.run_job_ray` is its twin on
a Ray cluster, sharing `open_job_dir` (lock, resume, the manifest). The unit of work here is one
sample: a worker process calls the sample function for scene k, encodes and
zstd-compresses it into an MCAP chunk (`make_encoded_sample`) and sends those bytes back; the
parent only appends chunks in scene order, closes each shard (fsync, rename) and then records
it in the manifest. Workers never touch the disk, so a killed job leaves at most one hidden
temporary file, which the next run deletes before redoing that shard.

Workers are separate processes started with 'spawn' (the generator holds an OpenGL context,
which must not be forked), recycled after a bounded number of samples so memory stays flat,
and replaced if they die; a sample that kills two workers fails the job.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import importlib
import multiprocessing as mp
import os
import signal
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

from .config import GeneratorConfig
from .sample import SCHEMA_VERSION, Sample
from .shards.errors import ShardError
from .shards.manifest import Manifest, ShardEntry, shard_count
from .shards.reader import verify
from .shards.writer import (
    DEFAULT_ZSTD_LEVEL,
    EncodedSample,
    ShardInfo,
    ShardWriter,
    encode_sample,
    shard_metadata,
)
from .version import __version__

SampleFn = Callable[[GeneratorConfig, int, int], Sample]
Workers = int | Callable[[], int]  # a fixed count, or a live budget read while the job runs
DEFAULT_SAMPLE_FN = "tcgen.generate:generate_sample"
DEFAULT_RECYCLE_AFTER = 500  # samples per worker process before it is replaced
PREFETCH = 2  # tasks queued per worker, so it never waits for the parent
LOCK_NAME = ".tcgen.lock"
THREAD_VARS = ("LP_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


class JobError(RuntimeError):
    """A job cannot start or cannot go on; the message says why and what to do."""


class JobMismatchError(JobError):
    """The directory already holds a different job (config, seed, n, shard size or version)."""


class DiskFullError(JobError):
    """The job directory's file system is full: finished shards stay listed and valid, and the
    job resumes once there is room."""


@contextlib.contextmanager
def writing(out: Path) -> Iterator[None]:
    """Turn an OSError while writing into the job into a JobError naming it (DiskFullError for
    a full disk or quota), instead of a traceback and an 'internal error'."""
    try:
        yield
    except OSError as e:
        where = e.filename or out
        if e.errno in (errno.ENOSPC, errno.EDQUOT):
            raise DiskFullError(
                f"no space left on the device writing {where}; the shards finished so far are "
                "kept: free some space, then resume the job (the same `tcgen shard` command, "
                "or POST /v1/jobs/{id}/retry)"
            ) from e
        raise JobError(f"cannot write {where}: {e.strerror or e}") from e


@dataclass(frozen=True)
class Progress:
    """Where a job stands; `done` counts generated samples, including those kept from before."""

    done: int
    total: int
    shards_done: int
    shards_total: int
    generated: int  # by this run
    elapsed: float  # seconds, this run
    worker_restarts: int = 0  # worker processes replaced (recycled or crashed), this run


@dataclass
class JobResult:
    state: str  # "succeeded" or "cancelled"
    manifest: Manifest
    out_dir: Path
    generated: int
    seconds: float


# --- the unit of work ------------------------------------------------------------------------


def resolve_sample_fn(spec: str | SampleFn) -> SampleFn:
    """A callable from 'module:function', or the callable itself."""
    if callable(spec):
        return spec
    module, _, name = spec.partition(":")
    fn = importlib.import_module(module)
    for part in name.split("."):
        fn = getattr(fn, part)
    return fn  # type: ignore[return-value]


def make_encoded_sample(
    fn: SampleFn,
    config: GeneratorConfig,
    seed: int,
    scene_index: int,
    zstd_level: int = DEFAULT_ZSTD_LEVEL,
) -> EncodedSample:
    """Generate sample k and encode it into its shard chunk: all the CPU work of one sample."""
    sample = fn(config, seed, scene_index)
    if sample.scene_index != scene_index or sample.job_seed != seed:
        raise ValueError(
            f"asked for (seed {seed}, scene {scene_index}), got "
            f"(seed {sample.job_seed}, scene {sample.scene_index})"
        )
    return encode_sample(sample, zstd_level)


def _worker_main(
    conn: Connection, fn_spec: str | SampleFn, config: dict[str, Any], seed: int, zstd_level: int
) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    try:
        fn = resolve_sample_fn(fn_spec)
        cfg = GeneratorConfig.from_dict(config)
    except BaseException:
        conn.send(("fatal", -1, traceback.format_exc()))
        return
    while True:
        try:
            k = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if k is None:
            return
        try:
            reply: tuple[str, int, Any] = (
                "ok",
                k,
                make_encoded_sample(fn, cfg, seed, k, zstd_level),
            )
        except Exception:
            reply = ("error", k, traceback.format_exc())
        try:
            conn.send(reply)
        except (BrokenPipeError, OSError):
            return


# --- local worker processes ------------------------------------------------------------------


@contextlib.contextmanager
def _environ(env: dict[str, str]) -> Iterator[None]:
    """Set variables for a child about to be spawned (it copies the environment at start)."""
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class _Worker:
    def __init__(self, ctx: Any, args: tuple[Any, ...], env: dict[str, str]) -> None:
        parent, child = ctx.Pipe()
        with _environ(env):
            self.proc = ctx.Process(target=_worker_main, args=(child, *args), daemon=True)
            self.proc.start()
        child.close()
        self.conn: Connection = parent
        self.outstanding: deque[int] = deque()
        self.sent = 0
        self.retiring = False

    def send(self, k: int | None) -> None:
        if k is not None:  # recorded first: if the worker is dead, reaping hands k on
            self.outstanding.append(k)
            self.sent += 1
        try:
            self.conn.send(k)
        except OSError:  # it died and is not reaped yet
            self.retiring = True


class LocalBackend:
    """`workers` spawned processes; submit scene indices, poll for encoded samples."""

    def __init__(
        self,
        workers: int,
        fn_spec: str | SampleFn,
        config: GeneratorConfig,
        seed: int,
        zstd_level: int = DEFAULT_ZSTD_LEVEL,
        recycle_after: int = DEFAULT_RECYCLE_AFTER,
    ) -> None:
        self.n_workers = workers
        self.recycle_after = max(1, recycle_after)
        self._ctx = mp.get_context("spawn")
        self._args = (fn_spec, config.to_dict(), seed, zstd_level)
        per = str(max(1, (os.cpu_count() or 1) // workers))
        self._env = {v: per for v in THREAD_VARS if v not in os.environ}
        self._workers: list[_Worker] = []
        self._retry: deque[int] = deque()
        self._crashes: dict[int, int] = {}
        self.restarts = 0

    @property
    def outstanding(self) -> int:
        return sum(len(w.outstanding) for w in self._workers) + len(self._retry)

    def _active(self) -> list[_Worker]:
        while sum(not w.retiring for w in self._workers) < self.n_workers:
            self._workers.append(_Worker(self._ctx, self._args, self._env))
        return [w for w in self._workers if not w.retiring]

    def resize(self, workers: int) -> None:
        """Follow a new budget: extra workers finish the samples they hold, then exit."""
        self.n_workers = max(1, workers)
        active = sorted(self._active(), key=lambda w: len(w.outstanding))
        for w in active[: max(0, len(active) - self.n_workers)]:
            w.send(None)
            w.retiring = True

    def free_slots(self) -> int:
        return max(0, sum(PREFETCH - len(w.outstanding) for w in self._active()) - len(self._retry))

    def submit(self, k: int) -> None:
        self._retry.append(k)
        self._dispatch()

    def _dispatch(self) -> None:
        while self._retry:
            room = [w for w in self._active() if len(w.outstanding) < PREFETCH]
            if not room:
                return
            w = min(room, key=lambda w: len(w.outstanding))
            w.send(self._retry.popleft())
            if w.sent >= self.recycle_after:  # its last task: it stops after it, a fresh one starts
                w.send(None)
                w.retiring = True
                self.restarts += 1

    def poll(self, timeout: float) -> list[tuple[int, EncodedSample]]:
        """Encoded samples that arrived within `timeout` seconds (maybe none)."""
        self._dispatch()
        if not self._workers:
            return []
        by_conn = {w.conn: w for w in self._workers}
        by_sentinel = {w.proc.sentinel: w for w in self._workers}
        ready = wait([*by_conn, *by_sentinel], timeout)
        out: list[tuple[int, EncodedSample]] = []
        dead = []
        for r in ready:
            w = by_conn.get(r) or by_sentinel[r]  # type: ignore[call-overload]
            self._drain(w, out)
            if r in by_sentinel:
                dead.append(w)
        for w in dead:
            self._reap(w, out)
        self._dispatch()
        return out

    def _drain(self, w: _Worker, out: list[tuple[int, EncodedSample]]) -> None:
        try:
            while w.conn.poll():
                status, k, payload = w.conn.recv()
                if status == "ok":
                    w.outstanding.remove(k)
                    out.append((k, payload))
                elif status == "error":
                    raise JobError(f"sample {k} failed in the generator:\n{payload}")
                else:
                    raise JobError(f"a worker could not start:\n{payload}")
        except (EOFError, OSError):
            pass

    def _reap(self, w: _Worker, out: list[tuple[int, EncodedSample]]) -> None:
        w.proc.join(timeout=5)
        if w.proc.is_alive():
            return
        self._workers.remove(w)
        w.conn.close()
        if w.outstanding:
            # tasks run in order, so the first one outstanding is the one it died on
            k, code = w.outstanding[0], w.proc.exitcode
            self._crashes[k] = self._crashes.get(k, 0) + 1
            if self._crashes[k] >= 2:
                raise JobError(f"sample {k} killed two worker processes (last exit code {code})")
            self._retry.extendleft(reversed(w.outstanding))
            self.restarts += 1

    def close(self) -> None:
        """Stop every worker: idle ones are told to exit, busy ones (a cancel, a failure) are
        terminated at once, since what they hold is abandoned anyway. Results still arriving
        are read and dropped meanwhile, so no worker blocks on a full pipe until the 2 s
        deadline."""
        for w in self._workers:
            if w.outstanding:
                w.proc.terminate()
            else:
                with contextlib.suppress(OSError):
                    w.conn.send(None)
        deadline = time.monotonic() + 2
        alive = list(self._workers)
        while alive and time.monotonic() < deadline:
            for w in alive:
                with contextlib.suppress(EOFError, OSError):
                    while w.conn.poll():
                        w.conn.recv()
            wait([w.proc.sentinel for w in alive] + [w.conn for w in alive], 0.05)
            alive = [w for w in alive if w.proc.is_alive()]
        for w in self._workers:
            if w.proc.is_alive():
                w.proc.kill()
            w.proc.join(timeout=5)
            w.conn.close()
        self._workers.clear()


# --- the job ---------------------------------------------------------------------------------


def default_workers() -> int:
    """One worker per core this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def check_out_dir(out_dir: str | Path) -> None:
    """Raise JobError if the job directory cannot be created or written; creates nothing."""
    p = Path(out_dir)
    if p.exists():
        if not p.is_dir():
            raise JobError(f"{p} exists and is not a directory")
        if not os.access(p, os.W_OK | os.X_OK):
            raise JobError(f"{p} is not writable")
        return
    parent = p.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise JobError(f"cannot create {p}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise JobError(f"cannot create {p}: {parent} is not writable")


def new_manifest(n: int, config: GeneratorConfig, seed: int, shard_size: int) -> Manifest:
    return Manifest(
        generator=__version__,
        schema_version=SCHEMA_VERSION,
        seed=seed,
        n=n,
        shard_size=shard_size,
        config=config.to_dict(),
    )


def _existing(out: Path, want: Manifest) -> Manifest | None:
    """The directory's manifest if it is this job; JobMismatchError if it is another."""
    have = Manifest.load(out) if out.is_dir() else None
    if have is None:
        if out.is_dir() and any(out.glob("shard-*.mcap")):
            raise JobMismatchError(
                f"{out} holds shards but no manifest.json; use an empty directory"
            )
        return None
    diff = have.differences(want)
    if diff:
        raise JobMismatchError(
            f"{out} already holds a different job ({'; '.join(diff)}, existing vs asked); "
            "use another directory, or the same arguments to resume"
        )
    return have


def check_job_args(n: int, shard_size: int, workers: int) -> None:
    """ValueError naming the argument, before anything is written."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n must be a positive number of samples, not {n!r}")
    if isinstance(shard_size, bool) or not isinstance(shard_size, int) or shard_size < 1:
        raise ValueError(f"shard_size must be a positive number of samples, not {shard_size!r}")
    if workers < 1:
        raise ValueError(f"workers must be at least 1, not {workers!r}")


def worker_budget(workers: Workers | None) -> Callable[[], int]:
    """A fixed count (None = one per core) or a live budget, as a function read while running."""
    if callable(workers):
        return workers
    fixed = default_workers() if workers is None else workers
    return lambda: fixed


@dataclass
class JobDir:
    """A job directory held under its lock: the manifest so far and the shards still to write.

    `record` is the one place a finished shard enters the manifest, whichever backend wrote it.
    """

    out: Path
    manifest: Manifest
    shards_total: int
    kept: int  # samples in shards kept from an earlier run
    started: float = field(default_factory=time.monotonic)

    @property
    def metadata(self) -> dict[str, str]:
        return shard_metadata(self.manifest.config, self.manifest.seed)

    @property
    def remaining(self) -> int:
        """Samples still to generate (kept shards are whole shards of this job's plan)."""
        return self.manifest.n - self.kept

    def todo(self) -> Iterator[tuple[str, int, int]]:
        """(name, first, last) of the shards still to write, in scene order, lazily: memory
        does not grow with the job's size."""
        done = {e.name for e in self.manifest.shards}
        return (s for s in self.manifest.plan() if s[0] not in done)

    def record(self, name: str, info: ShardInfo) -> None:
        """List a shard that is complete on disk (fsynced and renamed) and save the manifest."""
        self.manifest.shards.append(
            ShardEntry(name, (info.first, info.last), info.count, info.bytes, info.sha256)
        )
        self.manifest.shards.sort(key=lambda e: e.scenes)  # Ray tasks finish in any order
        self.manifest.save(self.out)

    def clean(self) -> None:
        """Delete temporary files a killed writer left; only safe while no writer runs."""
        for stale in [*self.out.glob(".shard-*.tmp"), *self.out.glob(".manifest.json.*.tmp")]:
            stale.unlink(missing_ok=True)

    def progress(self, generated: int, worker_restarts: int = 0) -> Progress:
        return Progress(
            self.kept + generated,
            self.manifest.n,
            len(self.manifest.shards),
            self.shards_total,
            generated,
            time.monotonic() - self.started,
            worker_restarts,
        )


@contextlib.contextmanager
def open_job_dir(
    out_dir: str | Path, want: Manifest, log: Callable[[str], None] | None = None
) -> Iterator[JobDir]:
    """Lock `out_dir` for job `want`, drop leftovers of a killed run and keep its finished
    shards. Refuses (JobMismatchError) a directory holding another job before touching it."""
    out = Path(out_dir)
    check_out_dir(out)
    _existing(out, want)  # refuse before touching anything
    try:
        out.mkdir(parents=True, exist_ok=True)
        lock = open(out / LOCK_NAME, "a")  # noqa: SIM115 (held for the whole job)
    except OSError as e:
        raise JobError(f"cannot write to {out}: {e.strerror}") from e
    try:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise JobError(f"{out} is being written by another process") from None
        manifest = _existing(out, want) or want
        job = JobDir(out, manifest, shard_count(want.n, want.shard_size), 0)
        job.clean()
        kept = []
        for entry in manifest.shards:
            try:  # size and sha256: a flipped byte in a finished shard must not be kept
                verify(out / entry.name, entry)
                kept.append(entry)
            except ShardError as e:
                if log:
                    log(f"{e}; generating it again")
        manifest.shards = kept
        with writing(out):
            manifest.save(out)
        job.kept = manifest.done
        yield job
    finally:
        lock.close()


def run_job(
    out_dir: str | Path,
    n: int,
    config: GeneratorConfig,
    seed: int = 0,
    shard_size: int = 100,
    workers: Workers | None = None,
    *,
    progress: Callable[[Progress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    sample_fn: str | SampleFn = DEFAULT_SAMPLE_FN,
    recycle_after: int = DEFAULT_RECYCLE_AFTER,
    zstd_level: int = DEFAULT_ZSTD_LEVEL,
    log: Callable[[str], None] | None = None,
) -> JobResult:
    """Generate samples 0..n-1 of (config, seed) into shards in `out_dir`, resuming whatever an
    earlier run of the same job finished. Returns when done or when `should_stop()` is true
    (state 'cancelled'; finished shards stay valid). `sample_fn` is a picklable callable or
    'module:function' with `generate_sample`'s signature. `workers` may be a function: the
    service passes each job's fair share, and the pool grows or shrinks to follow it."""
    budget = worker_budget(workers)
    check_job_args(n, shard_size, budget())
    want = new_manifest(n, config, seed, shard_size)
    with open_job_dir(out_dir, want, log) as job:
        return _run_local(job, budget, progress, should_stop, sample_fn, recycle_after, zstd_level)


def _run_local(
    job: JobDir,
    budget: Callable[[], int],
    progress: Callable[[Progress], None] | None,
    should_stop: Callable[[], bool] | None,
    sample_fn: str | SampleFn,
    recycle_after: int,
    zstd_level: int,
) -> JobResult:
    out, manifest = job.out, job.manifest
    todo = job.todo()
    shard = next(todo, None)
    remaining = job.remaining  # samples not yet submitted
    scenes = (k for _, first, last in job.todo() for k in range(first, last + 1))
    generated = 0
    backend: LocalBackend | None = None

    def report() -> None:
        if progress:
            progress(job.progress(generated, backend.restarts if backend else 0))

    if shard is None:
        report()
        return JobResult("succeeded", manifest, out, 0, time.monotonic() - job.started)

    config = GeneratorConfig.from_dict(manifest.config)
    metadata = job.metadata
    workers = budget()
    backend = LocalBackend(
        min(workers, remaining), sample_fn, config, manifest.seed, zstd_level, recycle_after
    )
    buffer: dict[int, EncodedSample] = {}
    writer: ShardWriter | None = None
    next_k = shard[1]
    state = "succeeded"
    report()
    try:
        while shard is not None:
            if should_stop and should_stop():
                state = "cancelled"
                break
            if budget() != workers:
                workers = budget()
                backend.resize(max(1, min(workers, remaining + backend.outstanding)))
            ahead = max(4, backend.n_workers * (PREFETCH + 2))  # bound on samples in memory
            while remaining and backend.free_slots() and len(buffer) + backend.outstanding < ahead:
                backend.submit(next(scenes))
                remaining -= 1
            for k, enc in backend.poll(0.2):
                buffer[k] = enc
                generated += 1
                report()
            with writing(out):
                while shard is not None and next_k in buffer:
                    if writer is None:
                        writer = ShardWriter(out / shard[0], metadata)
                    writer.add(buffer.pop(next_k))
                    if next_k == shard[2]:
                        job.record(shard[0], writer.close())
                        writer = None
                        report()
                        shard = next(todo, None)
                        if shard is not None:
                            next_k = shard[1]
                    else:
                        next_k += 1
    finally:
        backend.close()
        if writer is not None:
            writer.abort()
    return JobResult(state, manifest, out, generated, time.monotonic() - job.started)
