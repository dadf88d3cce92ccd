"""MCAP shards of tcgen samples: writer, reader, manifest (see docs/shard-format.md).

This is the one API other packages read datasets through:

    from tcgen.shards import open_shards
    for sample in open_shards("out/job"):      # a shard, a job directory, a glob or a list
        sample.parts_depth                      # (H, W) uint16 millimetres
"""

from .errors import DatasetError, IncompleteJobError, ManifestError, ShardError
from .manifest import MANIFEST_NAME, Manifest, ShardEntry, plan_shards
from .reader import (
    IncompleteJobWarning,
    ShardReader,
    ShardSet,
    open_shards,
    read_sample,
    resolve_shards,
    sha256_file,
    verify,
)
from .schemas import SAMPLE_JSON_SCHEMA, SAMPLE_SCHEMA_NAME, TOPICS
from .writer import (
    DEFAULT_ZSTD_LEVEL,
    EncodedSample,
    ShardInfo,
    ShardWriter,
    encode_sample,
    shard_metadata,
    write_shard,
)

__all__ = [
    "DEFAULT_ZSTD_LEVEL",
    "MANIFEST_NAME",
    "SAMPLE_JSON_SCHEMA",
    "SAMPLE_SCHEMA_NAME",
    "TOPICS",
    "DatasetError",
    "EncodedSample",
    "IncompleteJobError",
    "IncompleteJobWarning",
    "Manifest",
    "ManifestError",
    "ShardEntry",
    "ShardError",
    "ShardInfo",
    "ShardReader",
    "ShardSet",
    "ShardWriter",
    "encode_sample",
    "open_shards",
    "plan_shards",
    "read_sample",
    "resolve_shards",
    "sha256_file",
    "shard_metadata",
    "verify",
    "write_shard",
]
