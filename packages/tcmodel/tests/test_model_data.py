"""The shard stream: each sample once per epoch across workers and ranks, seeded, resumable;
encoding puts labels in the model's pair order and input pixels; bad shards say what is wrong."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest
import torch
from tcgen.shards import ShardReader
from tcmodel.data import DataError, DataState, ShardDataset, collate, encode, epoch_order
from torch.utils.data import DataLoader

SIZE = (128, 96)


def ids(batches):
    return [(m["job_seed"], m["scene_index"]) for b in batches for m in b.meta]


def loader(ds, workers=2, batch_size=2):
    return DataLoader(ds, batch_size=batch_size, num_workers=workers, collate_fn=collate)


def test_every_sample_once_per_epoch_across_2_workers_x_2_ranks(shard_dir):
    seen = []
    for rank in range(2):
        ds = ShardDataset(shard_dir, SIZE, epochs=1, rank=rank, world_size=2, buffer=4, seed=3)
        seen += ids(loader(ds))
    assert len(seen) == 24 and Counter(seen) == Counter((1, i) for i in range(24))


def test_ranks_get_equal_shares():
    for n, consumers in [(24, 4), (25, 4), (7, 3)]:
        sizes = [n // 2, n - n // 2]
        shares = [len(epoch_order(sizes, consumers, c, 0, 0, True, 8)) for c in range(consumers)]
        assert sum(shares) == n and max(shares) - min(shares) <= 1


def test_order_is_seeded_and_changes_per_epoch(shard_dir):
    a = ids(loader(ShardDataset(shard_dir, SIZE, epochs=2, seed=5), workers=0))
    b = ids(loader(ShardDataset(shard_dir, SIZE, epochs=2, seed=5), workers=0))
    c = ids(loader(ShardDataset(shard_dir, SIZE, epochs=2, seed=6), workers=0))
    assert a == b and a != c
    assert a[:24] != a[24:] and sorted(a[:24]) == sorted(a[24:])


def test_resume_continues_where_it_stopped(shard_dir):
    def dataset():
        return ShardDataset(shard_dir, SIZE, epochs=1, seed=1, buffer=6, rank=0, world_size=1)

    full = list(loader(dataset()))
    state = DataState()
    first = []
    for k, b in enumerate(loader(dataset())):
        if k == 5:
            break
        state.update(b.meta)
        first.append(b)
    resumed = dataset()
    resumed.resume(DataState.from_dict(state.to_dict()))  # through the checkpoint's format
    rest = list(loader(resumed))
    assert Counter(ids(first) + ids(rest)) == Counter(ids(full))  # nothing lost or repeated

    def per_consumer(batches):
        out: dict[int, list] = {}
        for b in batches:
            for m in b.meta:
                out.setdefault(m["stream"][0], []).append(m["scene_index"])
        return out

    full_c, first_c, rest_c = per_consumer(full), per_consumer(first), per_consumer(rest)
    for c, seq in full_c.items():  # each worker picks up exactly where it was
        assert first_c.get(c, []) + rest_c.get(c, []) == seq


def test_encode_reorders_pairs_and_scales_to_the_input(samples):
    s = samples[0]
    item = encode(s, SIZE, 0.05)
    t = item["target"]
    n = len(s.parts)
    assert item["tool"].shape == (1, SIZE[1], SIZE[0])
    assert t["fitness"].shape == (n * (n - 1) // 2,)
    sx = SIZE[0] / s.camera.width
    assert torch.allclose(t["part_boxes"][0], torch.tensor(s.parts[0].box, dtype=torch.float) * sx)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    i, j = pairs[int(t["target"])]
    assert sorted((s.parts[i].index, s.parts[j].index)) == sorted(s.target.parts)
    assert bool(t["geometry"][int(t["target"])])
    # shuffled parts: the same target, its geometry following its parts
    import numpy as np

    shuffled = encode(s, SIZE, 0.05, rng=np.random.default_rng(4), shuffle_parts=True)["target"]
    k = int(shuffled["target"])
    boxes = {tuple(b.tolist()) for b in shuffled["part_boxes"][list(pairs[k])]}
    assert boxes == {tuple(t["part_boxes"][i].tolist()), tuple(t["part_boxes"][j].tolist())}


def test_empty_glob_is_a_clear_error(tmp_path):
    with pytest.raises(DataError, match="no shards found"):
        ShardDataset(str(tmp_path / "*.mcap"), SIZE)


def test_shard_of_another_schema_version_is_a_clear_error(shard_dir, tmp_path):
    raw = (shard_dir / "shard-000000.mcap").read_bytes()
    key = b"schema_version\x01\x00\x00\x002"
    i = raw.index(key)
    bad = bytearray(raw)
    bad[i + len(key) - 1] = ord("9")
    path = tmp_path / "v9.mcap"
    path.write_bytes(bytes(bad))
    with pytest.raises(DataError, match="schema version 9"):
        ShardDataset(path, SIZE)


def test_reads_the_repository_sample_shard():
    path = Path(__file__).parents[3] / "datasets" / "samples" / "kinect-320x240"
    if not path.exists():
        pytest.skip("no sample shard in this checkout")
    ds = ShardDataset(path, SIZE, epochs=1, shuffle=False)
    item = next(iter(ds))
    assert item["tool"].shape == (1, SIZE[1], SIZE[0])
    assert len(ds) == sum(len(ShardReader(p)) for p in ds.paths)


def raised_extent(image: torch.Tensor, window: list[int] | None = None) -> list[int]:
    """x1 y1 x2 y2 (edges) of the pixels standing above the table, within `window` if given:
    in these synthetic samples an instance's mask is exactly where the depth is raised."""
    x0, y0 = (window[0], window[1]) if window else (0, 0)
    region = image[0] if window is None else image[0, window[1] : window[3], window[0] : window[2]]
    ys, xs = torch.nonzero(region > 0.1, as_tuple=True)  # half the lowest block's height
    return [int(xs.min()) + x0, int(ys.min()) + y0, int(xs.max()) + 1 + x0, int(ys.max()) + 1 + y0]


def test_augmentation_moves_each_images_labels_with_that_image(samples):
    """The tool image and the parts image are zoomed independently; the tool's box must follow
    the tool image's zoom and the parts' boxes and attach points the parts image's, each box
    still framing its own instance."""
    import numpy as np
    from tcmodel.data import Augment

    for s in samples[:4]:
        plain = encode(s, SIZE, 0.05)
        for seed in range(3):
            aug = encode(s, SIZE, 0.05, Augment(noise=0.0, zoom=0.15), np.random.default_rng(seed))
            assert not torch.equal(aug["parts"], plain["parts"])
            t = aug["target"]
            tool_box = t["tool_box"][0].tolist()
            assert tool_box == pytest.approx(raised_extent(aug["tool"]), abs=1.5), (seed, "tool")
            w, h = SIZE
            for box in t["part_boxes"].tolist():
                window = [
                    max(0, int(box[0]) - 4),
                    max(0, int(box[1]) - 4),
                    min(w, int(box[2]) + 5),
                    min(h, int(box[3]) + 5),
                ]
                assert box == pytest.approx(raised_extent(aug["parts"], window), abs=1.5), seed
            # the attach points moved with the parts' boxes: same place relative to the box
            k = int(t["target"])
            i, j = [(a, b) for a in range(len(s.parts)) for b in range(a + 1, len(s.parts))][k]
            for m, part in enumerate((i, j)):
                before, after = plain["target"]["part_boxes"][part], t["part_boxes"][part]
                rel = (plain["target"]["attach_uv"][k, m] + 0.5 - before[:2]) / (
                    before[2:] - before[:2]
                )
                rel_aug = (t["attach_uv"][k, m] + 0.5 - after[:2]) / (after[2:] - after[:2])
                assert torch.allclose(rel, rel_aug, atol=0.05), (seed, m)
    assert ShardDataset.__init__.__kwdefaults__["augment"] is None  # off unless asked


def test_targets_list_each_parts_equivalent_labels_the_label_first(samples):
    """A block's label has four equivalents (its three half turns); the first is the label, in
    input pixels, and they follow their part when the parts are shuffled or the image zoomed."""
    import numpy as np
    from tcmodel.data import Augment

    s = samples[0]
    t = encode(s, SIZE, 0.05)["target"]
    k = int(t["target"])
    assert t["equiv_uv"].shape[:3] == (len(t["fitness"]), 2, 4)
    assert t["equiv_valid"][k].all() and not t["equiv_valid"][~t["geometry"]].any()
    assert torch.equal(t["equiv_uv"][k, :, 0], t["attach_uv"][k])
    assert torch.equal(t["equiv_q"][k, :, 0], t["quaternions"][k])
    assert t["tool_turns"].tolist() == [[0.0, 0.0, 0.0, 1.0]]  # the tool's symmetry: unknown
    # the vertical half turn moves the attach point to the block's other end: another pixel
    assert (t["equiv_uv"][k, 0] - t["equiv_uv"][k, 0, :1]).abs().sum(-1).max() > 5
    for seed in range(3):
        rng = np.random.default_rng(seed)
        u = encode(s, SIZE, 0.05, Augment(noise=0.0), rng, shuffle_parts=True)["target"]
        k = int(u["target"])
        assert torch.allclose(u["equiv_uv"][k, :, 0], u["attach_uv"][k])
        assert torch.equal(u["equiv_q"][k, :, 0], u["quaternions"][k])
