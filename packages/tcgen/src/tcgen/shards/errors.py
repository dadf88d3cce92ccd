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

    def __reduce__(self) -> tuple[type, tuple[Path, str]]:
        # pickle calls cls(*args): without this it would pass the one formatted message,
        # and a process pool's result thread dies on the TypeError (the run then hangs)
        return (type(self), (self.path, self.reason))


class ShardError(DatasetError):
    """A shard is truncated, corrupt, not a tcgen shard, or of a schema version we cannot read."""


class ManifestError(DatasetError):
    """A job manifest is unreadable or disagrees with the shards beside it."""


class IncompleteJobError(ManifestError):
    """A job directory whose manifest lists fewer samples than the job has: an interrupted or
    still running job, which a reader must not take for the whole dataset."""

    def __init__(self, path: str | Path, listed: int, expected: int) -> None:
        self.listed = listed
        self.expected = expected
        super().__init__(
            path,
            f"incomplete job: the manifest lists {listed} of its {expected} samples (run the "
            f"same `tcgen shard` again to finish it, or pass --allow-incomplete, "
            f"allow_incomplete=True in Python, to read the {listed} there)",
        )

    def __reduce__(self) -> tuple[type, tuple[Path, int, int]]:  # type: ignore[override]
        return (type(self), (self.path, self.listed, self.expected))
