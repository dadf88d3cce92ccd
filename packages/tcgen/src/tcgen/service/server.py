"""Running the app: one server per data directory (a lock file says so), on uvicorn."""

from __future__ import annotations

import fcntl
from pathlib import Path
from typing import TextIO

import uvicorn

from .app import Settings, create_app

LOCK_NAME = ".tcgen-serve.lock"


class DataDirBusy(RuntimeError):
    """Another `tcgen serve` holds this data directory: two would run the same jobs twice."""


def lock_data_dir(data_dir: Path) -> TextIO:
    """Hold the data directory's lock for the life of the returned file object."""
    data_dir.mkdir(parents=True, exist_ok=True)
    f = open(data_dir / LOCK_NAME, "a")  # noqa: SIM115 (held while the server runs)
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise DataDirBusy(f"{data_dir} is in use by another tcgen serve") from None
    return f


def serve(settings: Settings, host: str, port: int, log_level: str = "info") -> None:
    """Serve until SIGINT/SIGTERM; running jobs then stop and resume at the next start."""
    lock = lock_data_dir(settings.data_dir)
    try:
        config = uvicorn.Config(
            create_app(settings),
            host=host,
            port=port,
            log_level=log_level,
            timeout_graceful_shutdown=10,
        )
        uvicorn.Server(config).run()
    finally:
        lock.close()
