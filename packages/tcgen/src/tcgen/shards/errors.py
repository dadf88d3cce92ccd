"""Errors about dataset files: each names the file, so a broken shard in a job of thousands is
found at once."""

from __future__ import annotations

from pathlib import Path


class DatasetError(Exception):
    """Something is wrong with one dataset file; the message starts with its path."""

    def __init__(self, path: str | Path, reason: str) -> None:
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


class ShardError(DatasetError):
    """A shard is truncated, corrupt, not a tcgen shard, or of a schema version we cannot read."""


class ManifestError(DatasetError):
    """A job manifest is unreadable or disagrees with the shards beside it."""
