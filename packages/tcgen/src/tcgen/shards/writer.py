"""Shard writer: one MCAP file, one zstd chunk per sample, summary and indexes.

Why not `mcap.writer.Writer`: it cannot end a chunk on request nor pick the zstd level, and it
puts schemas in the first chunk. Here each sample is encoded and compressed on its own (in the
worker process that made it), so sample k is the same bytes in whatever shard it lands, and
the parent only appends ready chunks. The records themselves are `mcap.records`, so the file is
plain MCAP that any reader opens.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import struct
import zlib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zstandard
from mcap import __version__ as mcap_version
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from ..sample import SCHEMA_VERSION, Sample
from ..version import __version__
from .schemas import METADATA_NAME, PROFILE, SCHEMAS, TOPICS, encode_messages, schema_data

MAGIC = b"\x89MCAP0\r\n"
# zstd level 3 is zstd's own default and what `mcap` uses; see docs/shard-format.md for sizes.
DEFAULT_ZSTD_LEVEL = 3
FORMAT = "tcgen.shards/1"


@dataclass
class EncodedSample:
    """One sample as a compressed MCAP chunk body, ready to append to any shard."""

    scene_index: int
    compressed: bytes
    uncompressed_size: int
    uncompressed_crc: int
    message_offsets: list[tuple[int, int]]  # (channel id, offset in the uncompressed chunk)


def encode_sample(sample: Sample, zstd_level: int = DEFAULT_ZSTD_LEVEL) -> EncodedSample:
    """Serialise every topic of a sample into one chunk and compress it."""
    k = sample.scene_index
    rb = RecordBuilder()
    offsets = []
    for channel_id, data in encode_messages(sample):
        offsets.append((channel_id, rb.count))
        Message(channel_id=channel_id, sequence=0, log_time=k, publish_time=k, data=data).write(rb)
    raw = rb.end()
    compressed = zstandard.ZstdCompressor(level=zstd_level).compress(raw)
    return EncodedSample(k, compressed, len(raw), zlib.crc32(raw), offsets)


def shard_metadata(config: dict[str, Any], seed: int) -> dict[str, str]:
    """File metadata every shard carries (MCAP metadata values are strings)."""
    return {
        "format": FORMAT,
        "generator": __version__,
        "schema_version": str(SCHEMA_VERSION),
        "seed": str(seed),
        "config": json.dumps(config, separators=(",", ":")),
    }


@dataclass
class ShardInfo:
    """What a finished shard is: the manifest entry's facts."""

    path: Path
    first: int
    last: int
    count: int
    bytes: int
    sha256: str


@dataclass
class _Stats:
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    first: int | None = None
    last: int | None = None


class ShardWriter:
    """Writes one shard to a hidden temporary name; `close()` fsyncs and renames it into place,
    so a shard file that exists is complete. Use as a context manager: an exception removes
    the temporary file and leaves no shard."""

    def __init__(self, path: str | Path, metadata: dict[str, str]) -> None:
        self.path = Path(path)
        self.tmp_path = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        self._metadata = dict(metadata)
        self._file = open(self.tmp_path, "wb")  # noqa: SIM115 (closed in close/abort)
        self._sha = hashlib.sha256()
        self._crc = 0
        self._pos = 0
        self._in_data = True
        self._stats = _Stats()
        self._closed = False
        rb = RecordBuilder()
        Header(profile=PROFILE, library=f"tcgen/{__version__} mcap-python/{mcap_version}").write(rb)
        for schema_id in SCHEMAS:
            self._schema(schema_id).write(rb)
        for channel in self._channels():
            channel.write(rb)
        self._write(MAGIC + rb.end())

    @staticmethod
    def _schema(schema_id: int) -> Schema:
        name, encoding, _ = SCHEMAS[schema_id]
        return Schema(id=schema_id, name=name, encoding=encoding, data=schema_data(schema_id))

    @staticmethod
    def _channels() -> list[Channel]:
        return [
            Channel(
                id=t.channel_id,
                topic=t.name,
                message_encoding=SCHEMAS[t.schema_id][2],
                schema_id=t.schema_id,
                metadata={},
            )
            for t in TOPICS
        ]

    def _write(self, data: bytes) -> None:
        self._file.write(data)
        self._sha.update(data)
        if self._in_data:
            self._crc = zlib.crc32(data, self._crc)
        self._pos += len(data)

    def add(self, sample: Sample | EncodedSample, zstd_level: int = DEFAULT_ZSTD_LEVEL) -> None:
        """Append one sample; scene indices must increase."""
        enc = sample if isinstance(sample, EncodedSample) else encode_sample(sample, zstd_level)
        k = enc.scene_index
        st = self._stats
        if st.last is not None and k <= st.last:
            raise ValueError(f"{self.path}: scene {k} after scene {st.last}; indices must increase")
        st.first = k if st.first is None else st.first
        st.last = k
        rb = RecordBuilder()
        Chunk(
            compression="zstd",
            data=enc.compressed,
            message_start_time=k,
            message_end_time=k,
            uncompressed_crc=enc.uncompressed_crc,
            uncompressed_size=enc.uncompressed_size,
        ).write(rb)
        chunk_bytes = rb.end()
        chunk_start = self._pos
        index_start = chunk_start + len(chunk_bytes)
        offsets: dict[int, int] = {}
        for channel_id, offset in enc.message_offsets:
            offsets[channel_id] = index_start + rb.count
            MessageIndex(channel_id=channel_id, records=[(k, offset)]).write(rb)
        index_bytes = rb.end()
        self._write(chunk_bytes + index_bytes)
        st.chunk_indexes.append(
            ChunkIndex(
                message_start_time=k,
                message_end_time=k,
                chunk_start_offset=chunk_start,
                chunk_length=len(chunk_bytes),
                message_index_offsets=offsets,
                message_index_length=len(index_bytes),
                compression="zstd",
                compressed_size=len(enc.compressed),
                uncompressed_size=enc.uncompressed_size,
            )
        )

    def close(self) -> ShardInfo:
        """Write metadata, summary and footer, fsync, rename into place; return its facts."""
        if self._closed:
            raise ValueError(f"{self.path}: already closed")
        st = self._stats
        if st.first is None or st.last is None:
            self.abort()
            raise ValueError(f"{self.path}: a shard needs at least one sample")
        count = len(st.chunk_indexes)
        meta = {**self._metadata, "scenes": json.dumps([st.first, st.last]), "count": str(count)}
        rb = RecordBuilder()
        metadata_start = self._pos
        Metadata(name=METADATA_NAME, metadata=meta).write(rb)
        metadata_index = MetadataIndex(offset=metadata_start, length=rb.count, name=METADATA_NAME)
        self._write(rb.end())
        DataEnd(data_section_crc=self._crc).write(rb)
        self._write(rb.end())
        self._in_data = False

        summary_start = self._pos
        summary = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records: Iterable[Any]) -> None:
            start = summary.count
            for r in records:
                r.write(summary)
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=summary_start + start,
                    group_length=summary.count - start,
                )
            )

        n_topics = len(TOPICS)
        stats = Statistics(
            message_count=count * n_topics,
            schema_count=len(SCHEMAS),
            channel_count=n_topics,
            attachment_count=0,
            metadata_count=1,
            chunk_count=count,
            message_start_time=st.first,
            message_end_time=st.last,
            channel_message_counts={t.channel_id: count for t in TOPICS},
        )
        group(Opcode.SCHEMA, [self._schema(i) for i in SCHEMAS])
        group(Opcode.CHANNEL, self._channels())
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, st.chunk_indexes)
        group(Opcode.METADATA_INDEX, [metadata_index])
        summary_offset_start = summary_start + summary.count
        for o in offsets:
            o.write(summary)
        summary_data = summary.end()
        crc = zlib.crc32(summary_data)
        crc = zlib.crc32(
            struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), crc
        )
        Footer(
            summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc
        ).write(rb)
        self._write(summary_data + rb.end() + MAGIC)

        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.replace(self.tmp_path, self.path)
        fsync_dir(self.path.parent)
        self._closed = True
        return ShardInfo(self.path, st.first, st.last, count, self._pos, self._sha.hexdigest())

    def abort(self) -> None:
        """Drop the temporary file: no shard appears."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(OSError):  # flushing a full disk's buffer fails again
            self._file.close()
        self.tmp_path.unlink(missing_ok=True)

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, exc_type: object, *_: object) -> None:
        if exc_type is not None:
            self.abort()
        elif not self._closed:
            self.close()


def fsync_dir(path: Path) -> None:
    """Make a rename in `path` durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_shard(
    path: str | Path,
    samples: Iterable[Sample | EncodedSample],
    config: dict[str, Any],
    seed: int,
    zstd_level: int = DEFAULT_ZSTD_LEVEL,
) -> ShardInfo:
    """Write samples (in increasing scene order) into one complete shard."""
    with ShardWriter(path, shard_metadata(config, seed)) as w:
        for s in samples:
            w.add(s, zstd_level)
        return w.close()
