"""The job manifest: the completion record of a job directory.

A shard is listed only once it is complete (fsynced and renamed), and the manifest itself is
replaced atomically, so after any crash it names exactly the shards that can be trusted. The
local runner, the HTTP service and a Ray driver all resume from it.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ManifestError

MANIFEST_NAME = "manifest.json"
MANIFEST_VERSION = 1
SHARD_PATTERN = "shard-{:06d}.mcap"


@dataclass
class ShardEntry:
    """One finished shard: name, scene range [first, last], sample count, bytes, sha256."""

    name: str
    scenes: tuple[int, int]
    count: int
    bytes: int
    sha256: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "scenes": list(self.scenes),
            "count": self.count,
            "bytes": self.bytes,
            "sha256": self.sha256,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ShardEntry:
        first, last = d["scenes"]
        return cls(
            str(d["name"]),
            (int(first), int(last)),
            int(d["count"]),
            int(d["bytes"]),
            str(d["sha256"]),
        )


@dataclass
class Manifest:
    """What a job is (the identity a resume must match) and which shards are done."""

    generator: str
    schema_version: int
    seed: int
    n: int
    shard_size: int
    config: dict[str, Any]
    shards: list[ShardEntry] = field(default_factory=list)

    IDENTITY = ("generator", "schema_version", "seed", "n", "shard_size", "config")

    @property
    def done(self) -> int:
        return sum(e.count for e in self.shards)

    @property
    def complete(self) -> bool:
        return self.done == self.n

    def identity(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.IDENTITY}

    def differences(self, other: Manifest) -> list[str]:
        """'field: ours vs theirs' for each identity field that differs."""
        a, b = self.identity(), other.identity()
        return [
            f"{k}: {json.dumps(a[k])} vs {json.dumps(b[k])}" for k in self.IDENTITY if a[k] != b[k]
        ]

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": "tcgen.job",
            "manifest_version": MANIFEST_VERSION,
            **self.identity(),
            "done": self.done,
            "complete": self.complete,
            "shards": [e.to_dict() for e in sorted(self.shards, key=lambda e: e.scenes)],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Manifest:
        if d.get("manifest_version") != MANIFEST_VERSION:
            raise ValueError(
                f"manifest_version {d.get('manifest_version')!r} is not {MANIFEST_VERSION}"
            )
        return cls(
            generator=str(d["generator"]),
            schema_version=int(d["schema_version"]),
            seed=int(d["seed"]),
            n=int(d["n"]),
            shard_size=int(d["shard_size"]),
            config=dict(d["config"]),
            shards=[ShardEntry.from_dict(e) for e in d["shards"]],
        )

    @staticmethod
    def path_in(directory: str | Path) -> Path:
        return Path(directory) / MANIFEST_NAME

    @classmethod
    def load(cls, directory: str | Path) -> Manifest | None:
        """The manifest of a job directory, None if it has none; ManifestError if unreadable."""
        path = cls.path_in(directory)
        try:
            text = path.read_text()
        except FileNotFoundError:
            return None
        except OSError as e:
            raise ManifestError(path, f"unreadable ({e.strerror})") from e
        try:
            return cls.from_dict(json.loads(text))
        except (ValueError, KeyError, TypeError) as e:
            raise ManifestError(path, f"not a valid tcgen job manifest ({e})") from e

    def save(self, directory: str | Path) -> None:
        """Replace the manifest atomically (temporary file, fsync, rename, fsync dir)."""
        from .writer import fsync_dir

        path = self.path_in(directory)
        tmp = path.with_name(f".{MANIFEST_NAME}.{os.getpid()}.tmp")
        with open(tmp, "w") as f:
            json.dump(self.to_dict(), f, indent=1)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        fsync_dir(path.parent)

    def plan(self) -> Iterator[tuple[str, int, int]]:
        """(name, first, last) of every shard the job has when complete, lazily."""
        return plan_shards(self.n, self.shard_size)


def plan_shards(n: int, shard_size: int) -> Iterator[tuple[str, int, int]]:
    """Shard i holds scenes [i * shard_size, min((i + 1) * shard_size, n) - 1].

    A generator, never a list: a job of 10^12 samples has 10^10 shards, and planning them all
    up front took gigabytes before the first sample."""
    for i, first in enumerate(range(0, n, shard_size)):
        yield SHARD_PATTERN.format(i), first, min(first + shard_size, n) - 1


def shard_count(n: int, shard_size: int) -> int:
    """How many shards `plan_shards` yields, without yielding them."""
    return -(-n // shard_size)
