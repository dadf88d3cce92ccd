"""Shard reader: open a shard, a job directory, a glob or a list; iterate samples; fetch one by
scene index through the chunk index without reading the rest of the file.

Reads use `os.pread` on a file descriptor, so a reader shared by forked DataLoader workers or
threads never trips over a shared file offset. Every chunk is CRC-checked as it is read, the
summary when the file is opened, and a full iteration also checks the data section's CRC, so a
truncated or corrupt shard raises `ShardError` naming the file instead of yielding less.
"""

from __future__ import annotations

import contextlib
import glob as globmod
import hashlib
import io
import json
import os
import re
import struct
import warnings
import zlib
from collections import OrderedDict
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
)

from ..sample import READABLE_VERSIONS, Sample
from .errors import IncompleteJobError, ManifestError, ShardError
from .manifest import MANIFEST_NAME, Manifest, ShardEntry
from .schemas import IMAGE_TOPICS, METADATA_NAME, SCHEMAS, TOPIC_BY_ID, TOPICS, decode_image
from .writer import MAGIC

Note = Callable[[str], None] | None  # told when an allowed incomplete job is read
FOOTER_LEN = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc
_SUMMARY_RECORDS = {
    Opcode.SCHEMA: Schema,
    Opcode.CHANNEL: Channel,
    Opcode.STATISTICS: Statistics,
    Opcode.CHUNK_INDEX: ChunkIndex,
    Opcode.METADATA_INDEX: MetadataIndex,
}


def _records(data: bytes) -> Iterator[tuple[int, bytes]]:
    """(opcode, body) of each record in a byte string."""
    pos = 0
    while pos < len(data):
        if pos + 9 > len(data):
            raise ValueError("record header runs past the end")
        opcode, length = struct.unpack_from("<BQ", data, pos)
        end = pos + 9 + length
        if end > len(data):
            raise ValueError(f"record of opcode {opcode:#x} runs past the end")
        yield opcode, data[pos + 9 : end]
        pos = end


def _parse(cls: Any, body: bytes) -> Any:
    return cls.read(ReadDataStream(io.BytesIO(body)))


class ShardReader:
    """One shard. `len`, iteration in scene order, `reader[scene_index]`, `.metadata`."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._fd = os.open(self.path, os.O_RDONLY)
        except FileNotFoundError:
            raise FileNotFoundError(f"{self.path}: no such shard") from None
        self._pid = os.getpid()
        try:
            self._open()
        except ShardError:
            self.close()
            raise
        except (McapError, ValueError, struct.error, KeyError, UnicodeDecodeError) as e:
            self.close()
            raise ShardError(self.path, f"unreadable summary ({e or type(e).__name__})") from e

    # --- opening -------------------------------------------------------------------------

    def _pread(self, size: int, offset: int) -> bytes:
        if os.getpid() != self._pid:  # forked: a private descriptor is cheap and safe
            self._fd = os.open(self.path, os.O_RDONLY)
            self._pid = os.getpid()
        data = os.pread(self._fd, size, offset)
        if len(data) != size:
            raise ShardError(self.path, f"truncated: wanted {size} bytes at offset {offset}")
        return data

    def _open(self) -> None:
        size = os.fstat(self._fd).st_size
        self.size = size
        if size < 2 * len(MAGIC) + FOOTER_LEN:
            raise ShardError(self.path, f"truncated or not an MCAP file ({size} bytes)")
        if self._pread(len(MAGIC), 0) != MAGIC:
            raise ShardError(self.path, "not an MCAP file (bad magic at the start)")
        tail = self._pread(FOOTER_LEN + len(MAGIC), size - FOOTER_LEN - len(MAGIC))
        if tail[FOOTER_LEN:] != MAGIC:
            raise ShardError(
                self.path, "truncated: no MCAP magic at the end (an unfinished write?)"
            )
        opcode, length, summary_start, _summary_offsets, summary_crc = struct.unpack(
            "<BQQQI", tail[:FOOTER_LEN]
        )
        footer_pos = size - FOOTER_LEN - len(MAGIC)
        if opcode != Opcode.FOOTER or length != 20 or not (0 < summary_start <= footer_pos):
            raise ShardError(self.path, "corrupt footer")
        summary = self._pread(footer_pos - summary_start, summary_start)
        crc = zlib.crc32(summary + tail[: FOOTER_LEN - 4])
        if summary_crc != 0 and crc != summary_crc:
            raise ShardError(self.path, "corrupt summary (CRC mismatch)")
        self._summary_start = summary_start
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        chunks: list[ChunkIndex] = []
        meta_index: list[MetadataIndex] = []
        stats: Statistics | None = None
        for op, body in _records(summary):
            cls = _SUMMARY_RECORDS.get(op)
            if cls is None:
                continue
            rec = _parse(cls, body)
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, ChunkIndex):
                chunks.append(rec)
            elif isinstance(rec, MetadataIndex):
                meta_index.append(rec)
            else:
                stats = rec
        self._check_layout(schemas, channels)
        self.metadata = self._read_metadata(meta_index)
        self._chunks = chunks
        self.scene_indices: list[int] = [c.message_start_time for c in chunks]
        self._by_scene = {k: i for i, k in enumerate(self.scene_indices)}
        if any(c.message_start_time != c.message_end_time for c in chunks) or any(
            a >= b for a, b in zip(self.scene_indices, self.scene_indices[1:], strict=False)
        ):
            raise ShardError(self.path, "chunks are not one sample each in increasing scene order")
        count = int(self.metadata.get("count", len(chunks)))
        if stats is None or stats.chunk_count != len(chunks) or count != len(chunks):
            raise ShardError(self.path, f"index lists {len(chunks)} samples, metadata says {count}")

    def _check_layout(self, schemas: Mapping[int, Schema], channels: Mapping[int, Channel]) -> None:
        sample_schema = next((s for s in schemas.values() if s.name == SCHEMAS[4][0]), None)
        if sample_schema is None:
            raise ShardError(self.path, "not a tcgen shard (no tcgen.Sample schema)")
        for t in TOPICS:
            ch = channels.get(t.channel_id)
            want = SCHEMAS[t.schema_id]
            sc = schemas.get(ch.schema_id) if ch else None
            if ch is None or ch.topic != t.name or sc is None or (sc.name, sc.encoding) != want[:2]:
                raise ShardError(
                    self.path, f"not a tcgen shard (topic {t.name} missing or retyped)"
                )

    def _read_metadata(self, indexes: list[MetadataIndex]) -> dict[str, Any]:
        idx = next((m for m in indexes if m.name == METADATA_NAME), None)
        if idx is None:
            raise ShardError(self.path, "not a tcgen shard (no tcgen metadata)")
        raw = self._pread(idx.length, idx.offset)
        if raw[0] != Opcode.METADATA:
            raise ShardError(self.path, "corrupt metadata index")
        meta = dict(_parse(Metadata, raw[9:]).metadata)
        version = meta.get("schema_version")
        if version not in {str(v) for v in READABLE_VERSIONS}:
            raise ShardError(
                self.path,
                f"sample schema version {version} is not supported "
                f"(this tcgen reads versions {', '.join(map(str, READABLE_VERSIONS))})",
            )
        out: dict[str, Any] = dict(meta)
        out["schema_version"] = int(version)
        out["seed"] = int(meta["seed"])
        out["config"] = json.loads(meta["config"])
        if "scenes" in meta:
            out["scenes"] = json.loads(meta["scenes"])
        if "count" in meta:
            out["count"] = int(meta["count"])
        return out

    # --- samples -------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self._chunks)

    def __contains__(self, scene_index: object) -> bool:
        return scene_index in self._by_scene

    def __getitem__(self, scene_index: int) -> Sample:
        """The sample with this scene index (not position): one chunk read, nothing else."""
        i = self._by_scene.get(scene_index)
        if i is None:
            first, last = (self.scene_indices[0], self.scene_indices[-1]) if self else (None, None)
            raise KeyError(f"{self.path}: no scene {scene_index} (holds {first}..{last})")
        ci = self._chunks[i]
        return self._decode(ci, self._pread(ci.chunk_length, ci.chunk_start_offset))

    def __iter__(self) -> Iterator[Sample]:
        """Every sample in scene order; checks the data section's CRC on the way."""
        crc = 0
        pos = 0
        for ci in self._chunks:
            if ci.chunk_start_offset > pos:
                crc = zlib.crc32(self._pread(ci.chunk_start_offset - pos, pos), crc)
            raw = self._pread(ci.chunk_length, ci.chunk_start_offset)
            crc = zlib.crc32(raw, crc)
            pos = ci.chunk_start_offset + ci.chunk_length
            yield self._decode(ci, raw)
        crc = self._check_data_end(pos, crc)

    def _check_data_end(self, pos: int, crc: int) -> int:
        rest = self._pread(self._summary_start - pos, pos)
        data_end_len = 9 + 4
        crc = zlib.crc32(rest[:-data_end_len], crc)
        tail = rest[-data_end_len:]
        if tail[0] != Opcode.DATA_END:
            raise ShardError(self.path, "corrupt: no DataEnd record before the summary")
        expected = _parse(DataEnd, tail[9:]).data_section_crc
        if expected != 0 and expected != crc:
            raise ShardError(self.path, "corrupt data section (CRC mismatch outside the samples)")
        return crc

    def _decode(self, ci: ChunkIndex, raw: bytes) -> Sample:
        k = ci.message_start_time
        try:
            if raw[0] != Opcode.CHUNK or struct.unpack_from("<Q", raw, 1)[0] != len(raw) - 9:
                raise ValueError("chunk record header does not match the index")
            chunk: Chunk = _parse(Chunk, raw[9:])
            if chunk.compression != "zstd":
                raise ValueError(f"compression {chunk.compression!r}")
            data = zstandard.ZstdDecompressor().decompress(
                chunk.data, max_output_size=chunk.uncompressed_size
            )
            if len(data) != chunk.uncompressed_size or zlib.crc32(data) != chunk.uncompressed_crc:
                raise ValueError("CRC mismatch")
            payloads: dict[str, bytes] = {}
            for op, body in _records(data):
                if op != Opcode.MESSAGE:
                    continue
                msg = Message.read(ReadDataStream(io.BytesIO(body)), len(body))
                topic = TOPIC_BY_ID[msg.channel_id].name
                if msg.log_time != k or topic in payloads:
                    raise ValueError(f"stray message on {topic} at log time {msg.log_time}")
                payloads[topic] = msg.data
            missing = [t.name for t in TOPICS if t.name not in payloads]
            if missing:
                raise ValueError(f"missing topics {missing}")
            labels = json.loads(payloads["/sample"])
            if labels.get("schema_version") != self.metadata["schema_version"]:
                raise ShardError(
                    self.path,
                    f"scene {k}: sample schema version {labels.get('schema_version')} is not "
                    f"the shard's {self.metadata['schema_version']}",
                )
            if labels.get("scene_index") != k:
                raise ValueError(f"labels say scene {labels.get('scene_index')}")
            images = {name: decode_image(payloads[t], t) for t, name in IMAGE_TOPICS.items()}
            return Sample.from_labels(labels, **images)
        except ShardError:
            raise
        except (
            McapError,
            zstandard.ZstdError,
            ValueError,
            KeyError,
            TypeError,
            struct.error,
            IndexError,
            UnicodeDecodeError,
        ) as e:
            raise ShardError(self.path, f"scene {k} is corrupt ({e or type(e).__name__})") from e

    # --- lifetime ------------------------------------------------------------------------

    def close(self) -> None:
        if getattr(self, "_fd", None) is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> ShardReader:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def __del__(self) -> None:
        with contextlib.suppress(OSError):
            self.close()

    def __reduce__(self) -> tuple[type, tuple[Path]]:
        return (ShardReader, (self.path,))

    def __repr__(self) -> str:
        return f"ShardReader({str(self.path)!r}, {len(self)} samples)"


# --- many shards -------------------------------------------------------------------------


def _natural(path: Path) -> list[Any]:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(path))]


def _shards_in_dir(d: Path, allow_incomplete: bool, note: Note) -> list[Path]:
    manifest = Manifest.load(d)
    if manifest is not None:
        if not manifest.complete:
            error = IncompleteJobError(d / MANIFEST_NAME, manifest.done, manifest.n)
            if not allow_incomplete:
                raise error
            (note or _warn)(
                f"{d}: reading an incomplete job, {manifest.done} of its {manifest.n} samples"
            )
        paths = [d / e.name for e in manifest.shards]
        missing = [p for p in paths if not p.exists()]
        if missing:
            raise ManifestError(d / MANIFEST_NAME, f"lists {missing[0].name}, which is missing")
        return paths
    return sorted((p for p in d.glob("*.mcap") if not p.name.startswith(".")), key=_natural)


def _warn(message: str) -> None:
    warnings.warn(message, IncompleteJobWarning, stacklevel=4)


class IncompleteJobWarning(UserWarning):
    """An incomplete job is being read because the caller allowed it."""


def resolve_shards(
    spec: str | Path | Sequence[str | Path],
    *,
    allow_incomplete: bool = False,
    note: Note = None,
) -> list[Path]:
    """Shard paths for a file, a directory (its shards in scene order, per its manifest when it
    has one), a glob, or a list of any of these; FileNotFoundError if nothing matches.

    A job directory whose manifest is not complete raises IncompleteJobError (listed and
    expected sample counts) unless `allow_incomplete`; then `note` (default: a warning) is
    told, so the reader says it works on part of a job."""
    if isinstance(spec, Sequence) and not isinstance(spec, str | bytes):
        out: list[Path] = []
        for item in spec:
            found = resolve_shards(item, allow_incomplete=allow_incomplete, note=note)
            out.extend(p for p in found if p not in out)
        if not out:
            raise FileNotFoundError(f"no shards in {list(map(str, spec))!r}")
        return out
    path = Path(spec)
    if path.is_file():
        return [path]
    if path.is_dir():
        found = _shards_in_dir(path, allow_incomplete, note)
    else:
        found = []
        for m in sorted(globmod.glob(str(spec), recursive=True), key=_natural):
            p = Path(m)
            if p.is_dir():
                found.extend(_shards_in_dir(p, allow_incomplete, note))
            elif p.is_file() and not p.name.startswith("."):
                found.append(p)
    if not found:
        raise FileNotFoundError(f"no shards match {str(spec)!r}")
    return found


class ShardSet:
    """Every sample of several shards: iterate them all, or `get(scene_index)`."""

    def __init__(self, shards: Sequence[Path], max_open: int = 8) -> None:
        self.shards = list(shards)
        self._scenes: dict[Path, list[int]] = {}
        self._open: OrderedDict[Path, ShardReader] = OrderedDict()
        self._max_open = max_open
        self._where: dict[int, list[Path]] | None = None

    def reader(self, path: Path) -> ShardReader:
        """An open reader of one of the shards (a few are kept open)."""
        r = self._open.pop(path, None) or ShardReader(path)
        self._open[path] = r
        self._scenes.setdefault(path, r.scene_indices)
        while len(self._open) > self._max_open:
            self._open.popitem(last=False)[1].close()
        return r

    def scene_indices(self, path: Path) -> list[int]:
        if path not in self._scenes:
            self.reader(path)
        return self._scenes[path]

    def __len__(self) -> int:
        return sum(len(self.scene_indices(p)) for p in self.shards)

    def __iter__(self) -> Iterator[Sample]:
        for p in self.shards:
            with ShardReader(p) as r:
                self._scenes.setdefault(p, r.scene_indices)
                yield from r

    def get(self, scene_index: int) -> Sample:
        """The sample with this scene index; ValueError if two shards hold it (mixed jobs)."""
        if self._where is None:
            where: dict[int, list[Path]] = {}
            for p in self.shards:
                for k in self.scene_indices(p):
                    where.setdefault(k, []).append(p)
            self._where = where
        paths = self._where.get(scene_index)
        if not paths:
            raise KeyError(f"no scene {scene_index} in {len(self.shards)} shard(s)")
        if len(paths) > 1:
            raise ValueError(f"scene {scene_index} is in several shards: {[str(p) for p in paths]}")
        return self.reader(paths[0])[scene_index]

    def close(self) -> None:
        while self._open:
            self._open.popitem()[1].close()

    def __enter__(self) -> ShardSet:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


def open_shards(
    spec: str | Path | Sequence[str | Path], *, allow_incomplete: bool = False, note: Note = None
) -> ShardSet:
    """A `ShardSet` over whatever `resolve_shards` finds (an incomplete job only if allowed)."""
    return ShardSet(resolve_shards(spec, allow_incomplete=allow_incomplete, note=note))


def read_sample(path: str | Path, scene_index: int) -> Sample:
    """One sample by scene index from a shard, a job directory or a glob; a job need not be
    complete (the sample is there, or it is a KeyError)."""
    with open_shards(path, allow_incomplete=True, note=lambda _: None) as s:
        return s.get(scene_index)


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(1 << 20):
            h.update(block)
    return h.hexdigest()


def verify(path: str | Path, manifest_entry: ShardEntry | Mapping[str, Any]) -> None:
    """Check a shard's size and sha256 against its manifest entry; ShardError if they differ."""
    entry = (
        manifest_entry
        if isinstance(manifest_entry, ShardEntry)
        else ShardEntry.from_dict(dict(manifest_entry))
    )
    path = Path(path)
    if not path.exists():
        raise ShardError(path, "missing")
    size = path.stat().st_size
    if size != entry.bytes:
        raise ShardError(path, f"{size} bytes, the manifest says {entry.bytes} (truncated?)")
    digest = sha256_file(path)
    if digest != entry.sha256:
        raise ShardError(
            path, f"sha256 {digest[:12]}… does not match the manifest's {entry.sha256[:12]}…"
        )
