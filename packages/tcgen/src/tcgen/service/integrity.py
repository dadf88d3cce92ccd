"""Serve a shard only while it is the file its manifest entry describes.

A listed shard can be truncated, overwritten or deleted on disk after the job finished (a full
disk, a careless `rm`, a bad sector); streaming it anyway would hand a client corrupt bytes
under a 200. So every download first checks the size and the sha256 against the manifest.
Hashing a shard on every request would be slow, so a verdict is cached against the file's
(inode, size, mtime): any write to the file changes them and the next request hashes it again.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

from ..shards import ShardEntry, sha256_file
from .errors import ApiError

_Stamp = tuple[int, int, int]  # inode, size, mtime in ns


class ShardVerifier:
    """`check(path, entry)` returns when the file matches its entry, else raises ApiError:
    410 when the file is gone, 409 when its bytes differ."""

    def __init__(self) -> None:
        self._good: dict[Path, tuple[_Stamp, str]] = {}
        self._lock = threading.Lock()

    def check(self, path: Path, entry: ShardEntry, job_id: str) -> None:
        try:
            st = os.stat(path)
        except FileNotFoundError:
            raise ApiError(
                410, f"job {job_id}: shard {entry.name} is listed but gone from the disk", "name"
            ) from None
        if st.st_size != entry.bytes:
            raise ApiError(
                409,
                f"job {job_id}: shard {entry.name} is damaged on disk ({st.st_size} bytes, the "
                f"manifest says {entry.bytes})",
                "name",
            )
        stamp = (st.st_ino, st.st_size, st.st_mtime_ns)
        with self._lock:
            cached = self._good.get(path)
        if cached == (stamp, entry.sha256):
            return
        digest = sha256_file(path)
        if digest != entry.sha256:
            raise ApiError(
                409,
                f"job {job_id}: shard {entry.name} is damaged on disk (its sha256 is not the "
                "manifest's)",
                "name",
            )
        with self._lock:
            self._good[path] = (stamp, digest)
