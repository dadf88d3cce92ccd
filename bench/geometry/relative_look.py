"""Can the part's rotation be read as a relation between two surfaces rather than as two poses?
The branch reads each part's face and end against the object's own frame, from the part's map
alone, and the tool's pose from the tool's map alone; both are often wrong about the face. Here
one network reads the part's second-look map (turned onto its heading) beside the tool's (turned
onto the tool's) and names the rotation between the two heading-aligned frames, one of the 24
turns of the cube (`Rotation.create_group("O")`): whether the part's seen surface is the
surface the tool shows where the part sits, or its other side, is then a comparison of what
both depth images show. Labels: every turn's rotation error against the label (symmetry-aware,
the other part at the branch's top class), a turn within 30 degrees being right.

Two probes of what hides the face use the same caches: `--alone` asks for the part's own pose
(the turn from its heading-aligned frame into its axes, scored with the labels' tool rotation)
from its map alone, and `--underside` adds the part seen from below the table (`underside.py`),
the side a part lies on, which no view from above shows.

    # per sample on the labels' boxes: both maps of each target part and every turn's error
    .venv/bin/python bench/geometry/relative_look.py cache --ckpt C --shards S --limit N \
        --out F.npz [--underside]
    # fit on one cache (early-stopped on another), score on a third, against the branch
    .venv/bin/python bench/geometry/relative_look.py fit --train A.npz --val B.npz --test C.npz \
        [--alone] [--underside]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
import torch.nn.functional as F
from hypotheses import top_classes
from scipy.spatial.transform import Rotation
from tcgen.config import GeneratorConfig
from tcgen.shards import ShardReader
from tcmodel.metrics import nearest_label
from tcmodel.model.geometry import CROP, CropNet
from tcmodel.predict import load
from tcrobot.trials import tasks_of
from two_stage import cache_and_fit, on_labels_boxes, right_ones_nll
from underside import underside_maps, underside_points

TURNS = Rotation.create_group("O").as_matrix()  # (24, 3, 3)
HALF_Z = np.diag([-1.0, -1.0, 1.0])  # a heading's other way
K = 3  # the branch's hypotheses per part, scored beside
GOOD_DEG = 30.0


def turn_index(M: np.ndarray) -> int:
    """The cube turn nearest the rotation M."""
    return int(np.argmax(np.einsum("kij,ij->k", TURNS, M)))


# M' = M Rz(pi) when the part's map is turned a half turn, Rz(pi)^T M for the tool's
PART_FLIP = np.array([turn_index(T @ HALF_Z) for T in TURNS])
TOOL_FLIP = np.array([turn_index(HALF_Z.T @ T) for T in TURNS])


def recorded_maps(geometry) -> dict:
    """Wrap the branch's `look` so that each forward leaves the second looks' height maps of the
    parts and the tool in the returned dict."""
    seen: dict = {}
    look = geometry.look

    def recording(maps, net):
        if net is geometry.part_net:
            seen["parts"] = maps
        elif net is geometry.tool_net:
            seen["tool"] = maps
        return look(maps, net)

    geometry.look = recording
    return seen


def to_crop(maps: torch.Tensor) -> np.ndarray:
    """(N, 1, c, c) height maps -> (N, CROP, CROP) float16, by the highest point per cell."""
    if maps.shape[-1] != CROP:
        maps = F.adaptive_max_pool2d(maps, CROP)
    return maps[:, 0].half().numpy()


def error(s, parts: list, top: list[np.ndarray], m: int, Q: np.ndarray) -> float:
    """Part m's rotation error at Q (camera frame) against the label, symmetry-aware, the
    other part at `top` (its branch's top class)."""
    pair = [Q, top[1]] if m == 0 else [top[0], Q]
    match, _ = nearest_label(s, parts, [0, 1], Rotation.from_matrix(pair).as_quat())
    return float(match.rot_deg[m])


def cache(a: argparse.Namespace) -> None:
    predictor = load(a.ckpt)
    geometry = predictor.model.geometry
    seen = recorded_maps(geometry)
    keys = ("part", "tool", "err", "hyp", "logp", "task", "err_abs", "hyp_abs")
    keys += ("under",) if a.underside else ()
    rows: dict[str, list] = {k: [] for k in keys}
    shard_of = [shard for shard, _ in tasks_of(a.shards, a.limit)]
    configs = {
        p: GeneratorConfig.from_dict(ShardReader(p).metadata["config"]) for p in set(shard_of)
    }
    differ = 0
    for n, s, out, order in on_labels_boxes(predictor, a.shards, a.limit):
        poses, tool = out.objects.part_poses, out.objects.tool_poses
        frames = poses.frames[order].double().numpy()
        if a.underside:  # the scene made again and seen from below
            points = underside_points(
                configs[shard_of[n]], s.job_seed, s.scene_index, s.parts_depth
            )
            if points is None:  # not the sample's scene (another generator): left out
                differ += 1
                continue
            under = underside_maps(
                points,
                frames,
                poses.centres[order].double().numpy(),
                geometry.part_side,
                CROP,
            )
            under[:, 0] /= geometry.depth_scale
            rows["under"].append(under.astype(np.float16))
        R_tool = out.objects.tool_rotations[0].double().numpy()
        tool_frame = tool.frames[0].double().numpy()
        parts = [s.parts[m] for m in order]
        tops = [top_classes(poses, j, K) for j in order]
        hyps = [t[0] for t in tops]
        top = [R_tool @ hyps[m][0].T for m in range(2)]

        rows["err"].append(
            [
                [error(s, parts, top, m, tool_frame @ T @ frames[m].T) for T in TURNS]
                for m in range(2)
            ]
        )
        rows["hyp"].append(
            [
                [turn_index(tool_frame.T @ R_tool @ hyps[m][h].T @ frames[m]) for h in range(K)]
                for m in range(2)
            ]
        )
        # the part alone: the turn from its heading-aligned frame into its own (the tool's) axes,
        # scored with the labels' tool rotation, so that only the part's pose is asked for
        R_label = Rotation.from_quat(s.tool.pose.orientation).as_matrix()
        top_abs = [R_label @ hyps[m][0].T for m in range(2)]
        rows["err_abs"].append(
            [
                [error(s, parts, top_abs, m, R_label @ T @ frames[m].T) for T in TURNS]
                for m in range(2)
            ]
        )
        rows["hyp_abs"].append(
            [[turn_index(hyps[m][h].T @ frames[m]) for h in range(K)] for m in range(2)]
        )
        rows["logp"].append([t[2] for t in tops])
        rows["part"].append(to_crop(seen["parts"][order]))
        rows["tool"].append(to_crop(seen["tool"])[0])
        rows["task"].append(n)
    arrays = {k: np.asarray(v) for k, v in rows.items()}
    if a.underside:
        print(f"{differ} samples left out: their scene made again is not the shard's")
    np.savez_compressed(a.out, levels=geometry.levels.numpy(), **arrays)


def flat(path: str, underside: bool = False, alone: bool = False) -> dict[str, torch.Tensor]:
    """A cache's parts, one row each: maps (n, 2, CROP, CROP) (the part's and the tool's; the
    part's alone (n, 1, CROP, CROP) with `alone`), role, each turn's error (n, 24), the branch's
    hypotheses as turns (n, K), the sample's task number, and with `underside` the part's
    underside map and where it was seen (n, 2, CROP, CROP). With `alone` the turns are the
    part's own pose, scored with the labels' tool rotation."""
    d = np.load(path)
    n = len(d["task"])
    for key, flag, want in (("under", underside, "--underside"), ("err_abs", alone, "")):
        if flag and key not in d:
            raise SystemExit(f"{path} has no {key!r}: cache it again {want}".rstrip())
    extra = {}
    if underside:
        extra["under"] = torch.tensor(d["under"].reshape(-1, 2, CROP, CROP), dtype=torch.float32)
    maps = [d["part"].reshape(-1, CROP, CROP)] + ([] if alone else [np.repeat(d["tool"], 2, 0)])
    suffix = "_abs" if alone else ""
    return extra | {
        "maps": torch.tensor(np.stack(maps, 1), dtype=torch.float32),
        "role": torch.arange(2 * n) % 2,  # the target's first part, then its second
        "err": torch.tensor(d["err" + suffix].reshape(2 * n, -1), dtype=torch.float32),
        "hyp": torch.tensor(d["hyp" + suffix].reshape(2 * n, -1)),
        "logp": torch.tensor(d["logp"].reshape(2 * n, -1), dtype=torch.float32),
        "task": torch.tensor(np.repeat(d["task"], 2)),
        "levels": torch.tensor(d["levels"], dtype=torch.float32),
    }


class RelativeLook(torch.nn.Module):
    """Both height maps and their "higher than" masks (and `extra` channels read as they are:
    the part's underside), and the part's role -> 24 turn logits."""

    def __init__(self, levels: torch.Tensor, width: int, maps: int = 2, extra: int = 0) -> None:
        super().__init__()
        self.register_buffer("levels", levels.view(1, 1, -1, 1, 1))
        channels = maps * (1 + len(levels)) + extra
        self.net = CropNet(24 * 2, "batch", width=width, channels=channels)

    def forward(self, maps: torch.Tensor, role: torch.Tensor, extra=None) -> torch.Tensor:
        masks = (maps[:, :, None] > self.levels).flatten(1, 2).to(maps)
        inputs = [maps, masks] if extra is None else [maps, masks, extra]
        logits = self.net(torch.cat(inputs, 1)).view(len(maps), 2, 24)
        return logits[torch.arange(len(maps)), role]


def flipped(maps, err, part: torch.Tensor, tool: torch.Tensor, under=None):
    """The maps with the part's (and its underside's) and/or the tool's turned a half turn, and
    the errors moved to the turns that name the same rotation."""
    maps = maps.clone()
    err = err.clone()
    for which, flips, table in ((0, part, PART_FLIP), (1, tool, TOOL_FLIP))[: maps.shape[1]]:
        maps[flips, which] = maps[flips, which].flip(-1, -2)
        err[flips] = err[flips][:, np.argsort(table)]
    if under is not None:
        under = under.clone()
        under[part] = under[part].flip(-1, -2)
    return maps, err, under


def fit(a: argparse.Namespace) -> None:
    torch.manual_seed(a.seed)
    tr, va, te = (flat(p, a.underside, a.alone) for p in (a.train, a.val, a.test))
    if a.train_parts:  # the first of them, for a curve of accuracy against training parts
        tr = {k: v if k == "levels" else v[: a.train_parts] for k, v in tr.items()}
    net = RelativeLook(tr["levels"], a.width, tr["maps"].shape[1], 2 if a.underside else 0)
    opt = torch.optim.AdamW(net.parameters(), lr=a.lr, weight_decay=1e-2)
    steps = a.epochs * -(-len(tr["maps"]) // a.batch)  # batches of a.batch, the last short
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, a.lr, total_steps=steps)

    def logits_of(d: dict) -> torch.Tensor:
        net.eval()
        with torch.no_grad():
            chunks = [d[k].split(256) for k in ("maps", "role")]
            unders = d["under"].split(256) if "under" in d else [None] * len(chunks[0])
            logits = torch.cat([net(*mr, u) for *mr, u in zip(*chunks, unders, strict=True)])
        net.train()
        return logits.log_softmax(1)

    def shares(d: dict, weight: float = 0.0) -> tuple[float, float]:
        """Within 30 degrees: the net's turn, and the branch's hypothesis that the net's
        log-probability plus `weight` times the branch's prefers."""
        logits = logits_of(d)
        turn = logits.argmax(1)
        pick = (torch.gather(logits, 1, d["hyp"]) + weight * d["logp"]).argmax(1)
        good = d["err"] < GOOD_DEG
        by_hyp = torch.gather(good, 1, d["hyp"])
        return (
            round(good[torch.arange(len(turn)), turn].float().mean().item(), 3),
            round(by_hyp[torch.arange(len(pick)), pick].float().mean().item(), 3),
        )

    for name, d in (("train", tr), ("val", va), ("test", te)):
        good = d["err"] < GOOD_DEG
        branch = torch.gather(good, 1, d["hyp"])
        print(
            f"{name}: {len(good)} parts; branch's top within {GOOD_DEG:.0f} deg "
            f"{branch[:, 0].float().mean():.3f}, best of its {K} {branch.any(1).float().mean():.3f}"
            f", best turn (the ceiling) {good.any(1).float().mean():.3f}"
        )
    seen = {k: v[:2000] if v.ndim else v for k, v in tr.items()}  # the training share, cheaply
    best, state = -1.0, None
    for epoch in range(a.epochs):
        for batch in torch.randperm(len(tr["maps"])).split(a.batch):
            flips = torch.rand(2, len(batch)) < 0.5
            under = tr["under"][batch] if "under" in tr else None
            maps, err, under = flipped(tr["maps"][batch], tr["err"][batch], *flips, under)
            logits = net(maps, tr["role"][batch], under)
            good = err < GOOD_DEG
            keep = good.any(1)  # the probability of the right turns, together
            loss = right_ones_nll(logits[keep], good[keep])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
        val = shares(va)
        if val[0] > best:
            best, state = val[0], {k: v.clone() for k, v in net.state_dict().items()}
        print(f"epoch {epoch + 1}: loss {loss.item():.3f}, train {shares(seen)}, val {val}")
    net.load_state_dict(state)
    print(
        "early-stopped (the net's turn, the branch's hypothesis it prefers): "
        f"train {shares(tr)}, val {shares(va)}, test {shares(te)}"
    )
    weights = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 1e3)
    weight = max(weights, key=lambda w: shares(va, w)[1])
    print(
        f"with the branch's log-probabilities x {weight} (fitted on val): "
        f"val {shares(va, weight)[1]}, test {shares(te, weight)[1]}"
    )


def main() -> None:
    ap, _, c, f = cache_and_fit(__doc__.split("\n\n")[0])
    c.add_argument(
        "--underside", action="store_true", help="also each target part's map seen from below"
    )
    f.add_argument("--epochs", type=int, default=20)
    f.add_argument("--batch", type=int, default=64)
    f.add_argument("--lr", type=float, default=2e-3)
    f.add_argument("--width", type=int, default=32)
    f.add_argument("--underside", action="store_true", help="the part's underside maps as well")
    f.add_argument("--train-parts", type=int, default=0, help="train on the first N parts only")
    f.add_argument(
        "--alone", action="store_true", help="the part's own pose from its maps alone, no tool"
    )
    a = ap.parse_args()
    torch.set_num_threads(1)
    cache(a) if a.command == "cache" else fit(a)


if __name__ == "__main__":
    main()
