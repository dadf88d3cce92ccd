"""Can the part's rotation be read as a relation between two surfaces rather than as two poses?
The branch reads each part's face and end against the object's own frame, from the part's map
alone, and the tool's pose from the tool's map alone; both are often wrong about the face. Here
one network reads the part's second-look map (turned onto its heading) beside the tool's (turned
onto the tool's) and names the rotation between the two heading-aligned frames, one of the 24
turns of the cube (`Rotation.create_group("O")`): whether the part's seen surface is the
surface the tool shows where the part sits, or its other side, is then a comparison of what
both depth images show. Labels: every turn's rotation error against the label (symmetry-aware,
the other part at the branch's top class), a turn within 30 degrees being right.

    # per sample on the labels' boxes: both maps of each target part and every turn's error
    .venv/bin/python bench/geometry/relative_look.py cache --ckpt C --shards S --limit N --out F.npz
    # fit on one cache (early-stopped on another), score on a third, against the branch
    .venv/bin/python bench/geometry/relative_look.py fit --train A.npz --val B.npz --test C.npz
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
import torch.nn.functional as F
from hypotheses import top_classes
from scipy.spatial.transform import Rotation
from tcmodel.metrics import nearest_label
from tcmodel.model.geometry import CROP, CropNet
from tcmodel.predict import load
from two_stage import cache_and_fit, on_labels_boxes, right_ones_nll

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
    keys = ("part", "tool", "err", "hyp", "logp", "task")
    rows: dict[str, list] = {k: [] for k in keys}
    for n, s, out, order in on_labels_boxes(predictor, a.shards, a.limit):
        poses, tool = out.objects.part_poses, out.objects.tool_poses
        R_tool = out.objects.tool_rotations[0].double().numpy()
        tool_frame = tool.frames[0].double().numpy()
        parts = [s.parts[m] for m in order]
        tops = [top_classes(poses, j, K) for j in order]
        hyps = [t[0] for t in tops]
        frames = [poses.frames[j].double().numpy() for j in order]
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
        rows["logp"].append([t[2] for t in tops])
        rows["part"].append(to_crop(seen["parts"][order]))
        rows["tool"].append(to_crop(seen["tool"])[0])
        rows["task"].append(n)
    arrays = {k: np.asarray(v) for k, v in rows.items()}
    np.savez_compressed(a.out, levels=geometry.levels.numpy(), **arrays)


def flat(path: str) -> dict[str, torch.Tensor]:
    """A cache's parts, one row each: maps (n, 2, CROP, CROP), role, each turn's error (n, 24),
    the branch's hypotheses as turns (n, K), and the sample's task number."""
    d = np.load(path)
    n = len(d["task"])
    return {
        "maps": torch.tensor(
            np.stack([d["part"].reshape(-1, CROP, CROP), np.repeat(d["tool"], 2, 0)], 1),
            dtype=torch.float32,
        ),
        "role": torch.arange(2 * n) % 2,  # the target's first part, then its second
        "err": torch.tensor(d["err"].reshape(2 * n, -1), dtype=torch.float32),
        "hyp": torch.tensor(d["hyp"].reshape(2 * n, -1)),
        "logp": torch.tensor(d["logp"].reshape(2 * n, -1), dtype=torch.float32),
        "task": torch.tensor(np.repeat(d["task"], 2)),
        "levels": torch.tensor(d["levels"], dtype=torch.float32),
    }


class RelativeLook(torch.nn.Module):
    """Both height maps and their "higher than" masks, and the part's role -> 24 turn logits."""

    def __init__(self, levels: torch.Tensor, width: int) -> None:
        super().__init__()
        self.register_buffer("levels", levels.view(1, 1, -1, 1, 1))
        self.net = CropNet(24 * 2, "batch", width=width, channels=2 * (1 + len(levels)))

    def forward(self, maps: torch.Tensor, role: torch.Tensor) -> torch.Tensor:
        masks = (maps[:, :, None] > self.levels).flatten(1, 2).to(maps)
        logits = self.net(torch.cat([maps, masks], 1)).view(len(maps), 2, 24)
        return logits[torch.arange(len(maps)), role]


def flipped(maps: torch.Tensor, err: torch.Tensor, part: torch.Tensor, tool: torch.Tensor):
    """The maps with the part's and/or the tool's turned a half turn, and the errors moved to
    the turns that name the same rotation."""
    maps = maps.clone()
    err = err.clone()
    for which, flips, table in ((0, part, PART_FLIP), (1, tool, TOOL_FLIP)):
        maps[flips, which] = maps[flips, which].flip(-1, -2)
        err[flips] = err[flips][:, np.argsort(table)]
    return maps, err


def fit(a: argparse.Namespace) -> None:
    torch.manual_seed(a.seed)
    tr, va, te = (flat(p) for p in (a.train, a.val, a.test))
    net = RelativeLook(tr["levels"], a.width)
    opt = torch.optim.AdamW(net.parameters(), lr=a.lr, weight_decay=1e-2)
    steps = a.epochs * -(-len(tr["maps"]) // a.batch)  # batches of a.batch, the last short
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, a.lr, total_steps=steps)

    def logits_of(d: dict) -> torch.Tensor:
        net.eval()
        with torch.no_grad():
            logits = torch.cat(
                [net(m, r) for m, r in zip(d["maps"].split(256), d["role"].split(256), strict=True)]
            )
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
            maps, err = flipped(tr["maps"][batch], tr["err"][batch], *flips)
            logits = net(maps, tr["role"][batch])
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
    ap, _, _, f = cache_and_fit(__doc__.split("\n\n")[0])
    f.add_argument("--epochs", type=int, default=20)
    f.add_argument("--batch", type=int, default=64)
    f.add_argument("--lr", type=float, default=2e-3)
    f.add_argument("--width", type=int, default=32)
    a = ap.parse_args()
    torch.set_num_threads(1)
    cache(a) if a.command == "cache" else fit(a)


if __name__ == "__main__":
    main()
