"""`run_job` on a Ray cluster: one Ray task per shard, the driver keeping the manifest.

Each task generates its shard's samples with `make_encoded_sample` (the same bytes as the
local backend) and writes the shard itself into the job directory, which must be on storage
every node sees at the same path: a temporary name, fsync, rename. A task whose worker dies
is retried by Ray; the retry writes the same name with the same bytes, so a shard is never
doubled, and the leftover temporary file is deleted by the driver, which alone holds the
directory's lock and alone updates the manifest (`JobDir.record`).

Ray is an optional extra (`pip install tcgen[ray]`); nothing here imports it at module level.
"""

from __future__ import annotations

import ipaddress
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .config import GeneratorConfig
from .jobs import (
    DEFAULT_RECYCLE_AFTER,
    DEFAULT_SAMPLE_FN,
    DiskFullError,
    JobDir,
    JobError,
    JobResult,
    Progress,
    SampleFn,
    Workers,
    check_job_args,
    make_encoded_sample,
    new_manifest,
    open_job_dir,
    resolve_sample_fn,
    worker_budget,
    writing,
)
from .shards.writer import DEFAULT_ZSTD_LEVEL, ShardInfo, ShardWriter

DEFAULT_MAX_RETRIES = 3  # attempts after the first when a task's worker dies
CANCEL_WAIT = 10.0  # seconds to wait for cancelled tasks to end before giving up on them
INSTALL_HINT = "Ray is not installed; pip install 'tcgen[ray]'"


def ray_available() -> bool:
    """Whether the optional extra is installed (without importing Ray)."""
    import importlib.util

    return importlib.util.find_spec("ray") is not None


def _loopback(address: str) -> bool:
    host = address.removeprefix("ray://").rsplit(":", 1)[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def connect(address: str | None = None, num_cpus: int | None = None) -> bool:
    """Join the cluster at `address`, or start a local single-node instance without one;
    returns True when this call started Ray (so the caller shuts it down)."""
    if not ray_available():
        raise JobError(INSTALL_HINT)
    # no usage reports from machines that may have no network
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if address is None or _loopback(address):
        # A one-machine instance listens on loopback only: Ray otherwise binds the node to
        # its outward address, and this is the switch that keeps it on 127.0.0.1.
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    import ray

    if ray.is_initialized():
        return False
    try:
        if address is None:
            ray.init(
                address="local",  # a new instance, whatever ray_current_cluster file is left
                num_cpus=num_cpus,
                include_dashboard=False,
                object_store_memory=256 * 1024**2,  # tasks return a few hundred bytes each
                configure_logging=False,
            )
        else:
            ray.init(address=address, configure_logging=False)
    except Exception as e:  # Ray raises ConnectionError, RuntimeError, ValueError, ...
        where = f"the Ray cluster at {address}" if address else "a local Ray instance"
        hint = ""
        if address and "RAY_AUTH_MODE" not in os.environ:
            hint = (
                " (a cluster with token authentication needs RAY_AUTH_MODE=token and "
                "RAY_AUTH_TOKEN or RAY_AUTH_TOKEN_PATH here too)"
            )
        raise JobError(f"cannot start or join {where}: {e}{hint}") from e
    return True


def cluster_cpus() -> int:
    """CPUs of the connected cluster: how many shard tasks can run at once."""
    import ray

    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def write_shard_task(
    out_dir: str,
    name: str,
    first: int,
    last: int,
    config: dict[str, Any],
    seed: int,
    fn_spec: str | SampleFn,
    zstd_level: int,
    metadata: dict[str, str],
) -> ShardInfo:
    """The body of one Ray task: samples first..last into the complete shard `name`."""
    fn = resolve_sample_fn(fn_spec)
    cfg = GeneratorConfig.from_dict(config)
    out = Path(out_dir)
    with writing(out):  # a full disk is DiskFullError, not the generator's error
        w = ShardWriter(out / name, metadata)
    try:
        for k in range(first, last + 1):
            encoded = make_encoded_sample(fn, cfg, seed, k, zstd_level)
            with writing(out):
                w.add(encoded)
        with writing(out):
            return w.close()
    finally:
        w.abort()  # nothing once closed; else the temporary file goes


def run_job_ray(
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
    address: str | None = None,
    max_retries: int = DEFAULT_MAX_RETRIES,
) -> JobResult:
    """`run_job`'s contract on Ray: same arguments, same directory, same bytes. `workers` bounds
    the shard tasks in flight (None = the cluster's CPUs); progress moves a shard at a time.
    Connects as `connect` does when Ray is not initialised yet, and then shuts it down."""
    started = connect(address, workers if isinstance(workers, int) else None)
    try:
        import ray

        budget = worker_budget(cluster_cpus() if workers is None else workers)
        check_job_args(n, shard_size, budget())
        want = new_manifest(n, config, seed, shard_size)
        task = ray.remote(
            num_cpus=1,
            max_retries=max_retries,
            retry_exceptions=False,  # a generator error is not cured by running it again
            max_calls=max(1, recycle_after // shard_size),  # recycle workers to bound memory
        )(write_shard_task)
        with open_job_dir(out_dir, want, log) as job:
            return _drive(
                job, task, max_retries + 1, budget, progress, should_stop, sample_fn, zstd_level
            )
    finally:
        if started:
            import ray

            ray.shutdown()


def _drive(
    job: JobDir,
    task: Any,
    attempts: int,
    budget: Callable[[], int],
    progress: Callable[[Progress], None] | None,
    should_stop: Callable[[], bool] | None,
    sample_fn: str | SampleFn,
    zstd_level: int,
) -> JobResult:
    import ray
    from ray.exceptions import RayError, RayTaskError

    m = job.manifest
    todo = job.todo()
    nxt = next(todo, None)
    pending: dict[Any, str] = {}
    generated = 0
    state = "succeeded"

    def report() -> None:
        if progress:
            progress(job.progress(generated))

    def finished(ref: Any, name: str) -> None:
        nonlocal generated
        try:
            info = ray.get(ref)
        except RayTaskError as e:
            if isinstance(getattr(e, "cause", None), DiskFullError):
                raise DiskFullError(str(e.cause)) from None
            raise JobError(f"{name} failed in the generator:\n{e}") from None
        except RayError as e:
            raise JobError(
                f"{name} failed after {attempts} attempts "
                f"({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})"
            ) from None
        with writing(job.out):
            job.record(name, info)
        generated += info.count
        report()

    report()
    try:
        while nxt is not None or pending:
            if should_stop and should_stop():
                state = "cancelled"
                break
            while nxt is not None and len(pending) < max(1, budget()):
                name, first, last = nxt
                nxt = next(todo, None)
                ref = task.remote(
                    str(job.out), name, first, last, m.config, m.seed, sample_fn,
                    zstd_level, job.metadata,
                )  # fmt: skip
                pending[ref] = name
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=0.2)
            for ref in ready:
                finished(ref, pending.pop(ref))
    finally:
        if pending:  # cancelled, or another shard failed: stop the rest, keep what completed
            for ref in pending:
                ray.cancel(ref, force=True)
            done, left = ray.wait(list(pending), num_returns=len(pending), timeout=CANCEL_WAIT)
            for ref in done:
                try:
                    info = ray.get(ref)
                except RayError:
                    continue
                with writing(job.out):
                    job.record(pending[ref], info)
                generated += info.count
            if not left:  # else one still runs somewhere: its temporary file is the next run's
                job.clean()
        else:
            job.clean()
    report()
    return JobResult(state, m, job.out, generated, time.monotonic() - job.started)
