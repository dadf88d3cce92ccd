"""Shard writer and reader: round trip, plain-MCAP readability, resolution of specs, and
corruption reported by file name. Uses the synthetic sample (no physics, no OpenGL) except
one round trip through the real generator."""

from __future__ import annotations

import json
import pickle
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import NonSeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory
from tcgen.config import GeneratorConfig
from tcgen.jobs import run_job
from tcgen.sample import SCHEMA_VERSION, Sample
from tcgen.shards import (
    SAMPLE_SCHEMA_NAME,
    TOPICS,
    Manifest,
    ManifestError,
    ShardError,
    ShardReader,
    encode_sample,
    open_shards,
    read_sample,
    resolve_shards,
    verify,
    write_shard,
)
from tcgen.shards.checks import check_sample
from tcgen.shards.fake import fake_sample
from tcgen.shards.validate import inspect

CONFIG = GeneratorConfig(resolution=(64, 48))
FAKE = "tcgen.shards.fake:fake_sample"


def samples(indices: range, seed: int = 0) -> list[Sample]:
    return [fake_sample(CONFIG, seed, k) for k in indices]


def shard(path: Path, indices: range, seed: int = 0) -> list[Sample]:
    ss = samples(indices, seed)
    write_shard(path, ss, CONFIG.to_dict(), seed)
    return ss


def test_round_trip_field_by_field(tmp_path: Path) -> None:
    ss = shard(tmp_path / "a.mcap", range(3, 8))
    with ShardReader(tmp_path / "a.mcap") as r:
        assert len(r) == 5 and r.scene_indices == [3, 4, 5, 6, 7]
        back = list(r)
        assert r.metadata["seed"] == 0 and r.metadata["schema_version"] == SCHEMA_VERSION
        assert r.metadata["config"] == CONFIG.to_dict() and r.metadata["generator"]
        for a, b in zip(ss, back, strict=True):
            assert a.equals(b)
            assert json.dumps(a.labels()) == json.dumps(b.labels())  # same order, same values
            for name, arr in a.images().items():
                got = b.images()[name]
                assert got.dtype == arr.dtype and got.shape == arr.shape
                np.testing.assert_array_equal(got, arr)
                assert got.flags.writeable
        assert r[6].equals(ss[3])  # random access by scene index, not position
        with pytest.raises(KeyError, match="no scene 2"):
            r[2]


def test_random_access_reads_one_chunk(tmp_path: Path) -> None:
    shard(tmp_path / "a.mcap", range(6))
    r = ShardReader(tmp_path / "a.mcap")
    reads: list[int] = []
    orig = r._pread
    r._pread = lambda size, off: reads.append(size) or orig(size, off)  # type: ignore[method-assign]
    r[4]
    assert len(reads) == 1 and reads[0] < r.size / 4


def test_readable_by_plain_mcap(tmp_path: Path) -> None:
    ss = shard(tmp_path / "a.mcap", range(4))
    with open(tmp_path / "a.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        names = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert names == {
            "/camera": "foxglove.CameraCalibration",
            "/tool/depth": "foxglove.RawImage",
            "/parts/depth": "foxglove.RawImage",
            "/tool/mask": "foxglove.RawImage",
            "/parts/mask": "foxglove.RawImage",
            "/tool/annotations": "foxglove.ImageAnnotations",
            "/parts/annotations": "foxglove.ImageAnnotations",
            "/sample": SAMPLE_SCHEMA_NAME,
        }
        schema = next(s for s in summary.schemas.values() if s.name == SAMPLE_SCHEMA_NAME)
        assert schema.encoding == "jsonschema" and json.loads(schema.data)["type"] == "object"
        topics: dict[int, list[str]] = defaultdict(list)
        for _sch, ch, msg, decoded in reader.iter_decoded_messages(
            topics=[t.name for t in TOPICS if t.name != "/sample"]
        ):
            topics[msg.log_time].append(ch.topic)
            if ch.topic == "/parts/depth":
                assert decoded.encoding == "16UC1" and decoded.width == 64
                arr = np.frombuffer(decoded.data, "<u2").reshape(decoded.height, decoded.width)
                np.testing.assert_array_equal(arr, ss[msg.log_time].parts_depth)
        for _, ch, msg in reader.iter_messages(topics=["/sample"]):
            assert ch.message_encoding == "json"
            assert json.loads(msg.data) == ss[msg.log_time].labels()
            topics[msg.log_time].append(ch.topic)
        assert {k: sorted(v) for k, v in topics.items()} == {
            k: sorted(t.name for t in TOPICS) for k in range(4)
        }
        assert [m["generator"] for m in (x.metadata for x in reader.iter_metadata())]
    with open(tmp_path / "a.mcap", "rb") as f:  # a streaming read checks every CRC
        assert sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages()) == 32


def test_same_sample_same_bytes_in_any_shard(tmp_path: Path) -> None:
    s = fake_sample(CONFIG, 0, 7)
    a, b = encode_sample(s), encode_sample(fake_sample(CONFIG, 0, 7))
    assert a.compressed == b.compressed


def test_resolve_and_open_shards(tmp_path: Path) -> None:
    run_job(tmp_path / "job", 10, CONFIG, seed=1, shard_size=3, workers=1, sample_fn=FAKE)
    job = tmp_path / "job"
    paths = resolve_shards(job)
    assert [p.name for p in paths] == [f"shard-00000{i}.mcap" for i in range(4)]
    assert resolve_shards(str(job / "*.mcap")) == paths
    assert resolve_shards([paths[2], paths[0], paths[2]]) == [paths[2], paths[0]]
    assert resolve_shards(paths[1]) == [paths[1]]
    with pytest.raises(FileNotFoundError, match="nothing-here"):
        resolve_shards(tmp_path / "nothing-here*.mcap")
    with open_shards(job) as s:
        assert len(s) == 10 and s.shards == paths
        got = list(s)
        assert [x.scene_index for x in got] == list(range(10))
        assert s.get(7).equals(fake_sample(CONFIG, 1, 7))
        with pytest.raises(KeyError):
            s.get(10)
    assert read_sample(job, 4).equals(got[4])
    assert read_sample(paths[1], 4).equals(got[4])


def test_reader_pickles(tmp_path: Path) -> None:
    shard(tmp_path / "a.mcap", range(2))
    r = pickle.loads(pickle.dumps(ShardReader(tmp_path / "a.mcap")))
    assert r[1].equals(fake_sample(CONFIG, 0, 1))


def _flip(path: Path, offset: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))


def test_truncated_and_flipped_are_named(tmp_path: Path) -> None:
    for name in ("t.mcap", "f.mcap", "h.mcap"):
        shard(tmp_path / name, range(4))
    t, f, h = tmp_path / "t.mcap", tmp_path / "f.mcap", tmp_path / "h.mcap"
    t.write_bytes(t.read_bytes()[:-5])
    with pytest.raises(ShardError, match=r"t.mcap.*truncated") as e:
        ShardReader(t)
    assert e.value.path == t
    _flip(f, f.stat().st_size // 2)  # inside a sample's chunk
    with ShardReader(f) as r, pytest.raises(ShardError, match=r"f.mcap"):
        list(r)
    _flip(h, 20)  # in the header: no sample is touched, the data-section CRC catches it
    with ShardReader(h) as r, pytest.raises(ShardError, match=r"h.mcap.*CRC"):
        list(r)
    report = inspect(str(tmp_path / "*.mcap"))
    assert not report.ok
    assert {Path(p.split(":")[0]).name for p in report.problems} == {"t.mcap", "f.mcap", "h.mcap"}


def test_every_single_byte_flip_is_caught(tmp_path: Path) -> None:
    shard(tmp_path / "a.mcap", range(2))
    good = (tmp_path / "a.mcap").read_bytes()
    rng = np.random.default_rng(0)
    for off in rng.choice(len(good), 60, replace=False):
        bad = bytearray(good)
        bad[off] ^= 1 << int(rng.integers(8))
        (tmp_path / "b.mcap").write_bytes(bytes(bad))
        with pytest.raises(ShardError, match=r"b\.mcap"), ShardReader(tmp_path / "b.mcap") as r:
            list(r)


def test_verify_against_manifest(tmp_path: Path) -> None:
    result = run_job(tmp_path / "job", 4, CONFIG, shard_size=2, workers=1, sample_fn=FAKE)
    entry = result.manifest.shards[1]
    path = tmp_path / "job" / entry.name
    verify(path, entry)
    verify(path, entry.to_dict())
    _flip(path, 100)
    with pytest.raises(ShardError, match=f"{entry.name}.*sha256"):
        verify(path, entry)
    assert Manifest.load(tmp_path / "job") is not None


def test_wrong_schema_version(tmp_path: Path) -> None:
    path = tmp_path / "v2.mcap"
    data = bytearray()
    shard(path, range(1))
    raw = path.read_bytes()
    key = b"schema_version\x01\x00\x00\x002"  # prefixed-string value "2" in the metadata record
    i = raw.index(key)
    data = bytearray(raw)
    data[i + len(key) - 1] = ord("9")
    path.write_bytes(bytes(data))
    with pytest.raises(ShardError, match="schema version 9"):
        ShardReader(path)


def test_labels_must_survive_json(tmp_path: Path) -> None:
    s = fake_sample(CONFIG, 0, 0)
    s.tool.box = tuple(s.tool.box)  # type: ignore[assignment]
    with pytest.raises(ValueError, match=r"tool\.box"):
        write_shard(tmp_path / "x.mcap", [s], CONFIG.to_dict(), 0)
    assert not list(tmp_path.iterdir())  # no shard, no temporary file


def test_not_a_shard(tmp_path: Path) -> None:
    (tmp_path / "junk.mcap").write_bytes(b"hello" * 20)
    with pytest.raises(ShardError, match=r"junk.mcap"):
        ShardReader(tmp_path / "junk.mcap")


def test_real_generator_round_trip(tmp_path: Path) -> None:
    from tcgen.generate import generate_sample

    config = GeneratorConfig(resolution=(160, 120))
    ss = [generate_sample(config, 3, k) for k in range(3)]
    write_shard(tmp_path / "g.mcap", ss, config.to_dict(), 3)
    with ShardReader(tmp_path / "g.mcap") as r:
        back = list(r)
    assert all(a.equals(b) for a, b in zip(ss, back, strict=True))
    report = inspect(str(tmp_path / "g.mcap"))
    assert report.ok, report.problems


SCHEMA_1 = Path(__file__).parent / "data" / "schema1-64x48.mcap"  # written by tcgen 0.1.0


def test_a_schema_1_shard_reads_with_its_symmetry_unknown() -> None:
    with ShardReader(SCHEMA_1) as r:
        assert r.metadata["schema_version"] == 1
        samples = list(r)
    assert len(samples) == 2
    for s in samples:
        assert s.schema_version == 1 and s.framing is None
        assert s.tool.symmetry is None and all(p.symmetry is None for p in s.parts)
        assert check_sample(s, r.metadata) == []
    report = inspect(SCHEMA_1)
    assert report.ok and any("symmetry is unknown" in w for w in report.warnings)


@pytest.mark.parametrize("cls", [ShardError, ManifestError])
def test_errors_pickle(cls: type) -> None:
    """A process pool sends a worker's exception back pickled: one that cannot be rebuilt
    kills the pool's result thread, and the run hangs."""
    back = pickle.loads(pickle.dumps(cls("a/b.mcap", "corrupt")))
    assert type(back) is cls and back.path == Path("a/b.mcap") and back.reason == "corrupt"
    assert str(back) == "a/b.mcap: corrupt"
