"""Which end is the cut? A look at both ends: close-ups of the attach close-up's size centred on
the attach point of the second look's top face at either end, each turned onto that end's
heading, and a small network that tells which of the two is the cut face, trained on the
labels alone (the end whose point is nearer the label's, symmetry-aware).

    .venv/bin/python bench/geometry/end_look.py cache --ckpt C --shards S --limit N --out F.npz
    .venv/bin/python bench/geometry/end_look.py fit --train A.npz --val B.npz --test C.npz
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch
from hypotheses import builds as pair_builds
from tcgen.camera import depth_m
from tcgen.shards import ShardReader
from tcmodel.model.geometry import CropNet
from tcmodel.model.poses import CLASSES, ENDS, axis_angle, compose, yaw_of
from tcmodel.model.table import top_down
from tcmodel.model.table_geometry import TableGeometry
from tcmodel.predict import labelled_boxes, load
from tcmodel.symmetry import label_equivalents
from tcrobot.perception import PerceptionError, perceive
from tcrobot.prediction import oracle
from tcrobot.trials import rebuilt_scene, tasks_of
from two_stage import cache_and_fit

CELLS = 48
AMBIGUOUS_M = 0.01  # both ends this near each other's distance to the label: no answer
FAR_M = 0.04  # neither end this near the label's point: the face or heading is wrong, not the end


def both_ends(
    branch: TableGeometry, seen: dict
) -> tuple[np.ndarray, np.ndarray, np.ndarray, torch.Tensor]:
    """(N, 2, CELLS, CELLS) close-ups at either end of each part's top face, (N, 2, 3) those
    attach points (camera frame), (N, 2) the second look's log-probabilities of each end and
    (N,) that face (the most likely over both ends)."""
    poses, view, heights = seen["poses"], seen["view"], seen["heights"]
    K, owner, turned = seen["K"], seen["owner"], seen["turned"]
    logp = torch.log_softmax(poses.logits.flatten(1), -1).view(-1, poses.logits.shape[1], ENDS)
    face = logp.logsumexp(-1).argmax(-1)
    rows = torch.arange(len(face))
    tables = view.tables
    maps, points = [], []
    for end in range(ENDS):
        e = torch.full_like(face, end)
        yaw = yaw_of(axis_angle(poses.doubled[rows, face]), e)
        point = poses.points(face, e, yaw)
        normal = tables.normal[owner]
        lift = ((point - tables.origin[owner]) * normal).sum(-1, keepdim=True)
        centres = point - lift * normal
        maps.append(
            top_down(view, heights, K, owner, centres, turned + yaw, branch.refine_side, CELLS)
        )
        points.append(point)
    return (
        torch.stack(maps, 1)[:, :, 0].numpy().astype(np.float16),
        torch.stack(points, 1).double().numpy(),
        logp[rows, face].numpy(),
        face,
    )


def recording(ckpt: str):
    """The predictor, and the dict its parts' read fills as the close-up gets it."""
    predictor = load(ckpt)
    branch = predictor.model.geometry
    seen: dict = {}
    original = branch.refine

    def keep(poses, view, heights, K, owner, turned):
        seen.update(poses=poses, view=view, heights=heights, K=K, owner=owner, turned=turned)
        return original(poses, view, heights, K, owner, turned)

    branch.refine = keep
    return predictor, seen


def cache(a: argparse.Namespace) -> None:
    predictor, seen = recording(a.ckpt)
    branch = predictor.model.geometry
    out: dict[str, list] = {k: [] for k in ("maps", "logp", "label", "task")}
    levels = branch.levels.numpy()  # the maps' units (depth_scale), as the branch reads them
    readers: dict[str, ShardReader] = {}
    start = time.perf_counter()
    for n, (shard, k) in enumerate(tasks_of(a.shards, a.limit)):
        s = readers.setdefault(shard, ShardReader(shard))[k]
        with torch.no_grad():
            predictor.outputs(s.tool_depth, s.parts_depth, s.camera, labelled_boxes(s))
            maps, points, logp, _ = both_ends(branch, seen)
        position = {p.index: j for j, p in enumerate(s.parts)}
        for m, (_, _, xyz) in enumerate(label_equivalents(s, s.target)):
            j = position[s.target.parts[m]]
            d = np.linalg.norm(points[j][:, None] - xyz[None], axis=-1).min(1)  # (2,)
            label = int(np.argmin(d)) if abs(d[0] - d[1]) > AMBIGUOUS_M and d.min() < FAR_M else -1
            out["maps"].append(maps[j])
            out["logp"].append(logp[j])
            out["label"].append(label)
            out["task"].append(n)
        if (n + 1) % 100 == 0:
            print(f"{n + 1} samples ({time.perf_counter() - start:.0f} s)", flush=True)
    np.savez_compressed(a.out, levels=levels, **{k: np.asarray(v) for k, v in out.items()})


def fit(a: argparse.Namespace) -> None:
    torch.manual_seed(a.seed)

    def data(path: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        d = np.load(path)
        levels = torch.tensor(d["levels"])[None, None, :, None, None]
        keep = d["label"] >= 0
        maps = torch.tensor(d["maps"][keep].astype(np.float32))[:, :, None]  # (n, 2, 1, c, c)
        x = torch.cat([maps, (maps > levels).float()], 2)
        return x, torch.tensor(d["logp"][keep]), torch.tensor(d["label"][keep])

    (Xtr, Ptr, Ytr), (Xva, Pva, Yva), (Xte, Pte, Yte) = (data(p) for p in (a.train, a.val, a.test))
    net = CropNet(1, "group", width=a.width, channels=Xtr.shape[2], cells=CELLS)
    opt = torch.optim.AdamW(net.parameters(), lr=a.lr, weight_decay=1e-4)

    def logits(x: torch.Tensor) -> torch.Tensor:
        return net(x.flatten(0, 1)).view(-1, 2)

    def accuracy(X, P, Y) -> tuple[float, float]:
        net.eval()
        with torch.no_grad():
            s = torch.cat([logits(x) for x in X.split(256)])
        net.train()
        return float(((s.argmax(-1)) == Y).float().mean()), float(
            ((s + P).argmax(-1) == Y).float().mean()
        )

    for name, (P, Y) in (("train", (Ptr, Ytr)), ("val", (Pva, Yva)), ("test", (Pte, Yte))):
        right = float((P.argmax(-1) == Y).float().mean())
        print(f"{name}: {len(Y)} parts with an answer; the second look's end right {right:.3f}")
    best, state = -1.0, None
    for step in range(a.steps):
        batch = torch.randint(len(Xtr), (a.batch,))
        x = Xtr[batch]
        if torch.rand(()) < 0.5:  # a mirror across the part's axis: the same end either side up
            x = x.flip(-2)
        loss = torch.nn.functional.cross_entropy(logits(x), Ytr[batch])
        opt.zero_grad()
        loss.backward()
        opt.step()
        if (step + 1) % 250 == 0:
            val, both = accuracy(Xva, Pva, Yva)
            print(
                f"step {step + 1}: loss {loss.item():.3f}, val end right {val:.3f} "
                f"(with the second look's {both:.3f})",
                flush=True,
            )
            if both > best:
                best, state = both, {k: v.clone() for k, v in net.state_dict().items()}
    net.load_state_dict(state)
    if a.save:
        torch.save(state, a.save)
    for name, (X, P, Y) in (("val", (Xva, Pva, Yva)), ("test", (Xte, Pte, Yte))):
        alone, both = accuracy(X, P, Y)
        print(f"{name}: end look alone {alone:.3f}, with the second look's {both:.3f}")


def one_hot_logits(face: torch.Tensor, end: torch.Tensor) -> torch.Tensor:
    """(N, CLASSES, ENDS) logits whose top class is (face, end): the close-up then looks there."""
    logits = torch.zeros(len(face), CLASSES, ENDS)
    logits[torch.arange(len(face)), face, end] = 1.0
    return logits


def plannable(sample) -> bool:
    """Whether perception finds a table and objects in both images (as `tcrobot sim` needs)."""
    try:
        perceive(depth_m(sample.parts_depth), sample.camera)
        perceive(depth_m(sample.tool_depth), sample.camera)
    except PerceptionError:
        return False
    return True


def builds(a: argparse.Namespace) -> None:
    """The target pair on the labels' boxes planned and executed twice: with the model's own
    classes and with each part's end chosen by the second look's and the end look's logits
    together (its rotation at that end, its attach point from the close-up there)."""
    predictor, seen = recording(a.ckpt)
    branch = predictor.model.geometry
    end_net = CropNet(1, "group", width=a.width, channels=1 + len(branch.levels), cells=CELLS)
    end_net.load_state_dict(torch.load(a.end_look))
    end_net.eval()
    readers: dict[str, ShardReader] = {}
    counts = {"samples": 0, "model": 0, "end look": 0, "ends changed": 0}
    for n, (shard, k) in enumerate(tasks_of(a.shards, a.limit)):
        reader = readers.setdefault(shard, ShardReader(shard))
        s = reader[k]
        with torch.no_grad():
            out, _ = predictor.outputs(s.tool_depth, s.parts_depth, s.camera, labelled_boxes(s))
            maps, _, logp, face = both_ends(branch, seen)
            x = torch.tensor(maps.astype(np.float32))[:, :, None]
            x = torch.cat([x, (x > branch.levels.view(1, 1, -1, 1, 1)).float()], 2)
            chosen = (end_net(x.flatten(0, 1)).view(-1, 2) + torch.tensor(logp)).argmax(-1)
            poses = seen["poses"]
            final = out.objects.part_poses  # with the close-up's points
            R_model, face_model, end_model, yaw_model = final.answer()
            rows = torch.arange(len(face))
            yaw = yaw_of(axis_angle(poses.doubled[rows, face]), chosen)
            R_end = poses.frames @ compose(face, yaw, poses.tilt[rows, face])
            point = poses.points(face, chosen, yaw)
            with_end = dataclasses.replace(poses, logits=one_hot_logits(face, chosen))
            context = (seen[k] for k in ("view", "heights", "K", "owner", "turned"))
            refined = branch.refine(with_end, *context).refined
        position = {p.index: j for j, p in enumerate(s.parts)}
        order = [position[i] for i in s.target.parts]
        R_tool = out.objects.tool_rotations[0].double().numpy()
        model_xyz = final.refined
        if model_xyz is None:
            model_xyz = final.points(face_model, end_model, yaw_model)
        ways = {
            "model": (R_model, model_xyz),
            "end look": (R_end, refined if refined is not None else point),
        }
        if not plannable(s):
            continue
        scene, base = rebuilt_scene(reader, s), oracle(s)
        results = {
            w: pair_builds(
                s, scene, base, R_tool @ R[order].double().numpy().transpose(0, 2, 1),
                xyz[order].double().numpy(),
            )
            for w, (R, xyz) in ways.items()
        }  # fmt: skip
        counts["samples"] += 1
        changed = (chosen[order] != end_model[order]) | (face[order] != face_model[order])
        counts["ends changed"] += int(changed.any())
        for w, ok in results.items():
            counts[w] += int(ok)
        if (n + 1) % 50 == 0:
            print(f"{n + 1}: {counts}", flush=True)
    print(counts)


def main() -> None:
    ap, sub, _, f = cache_and_fit(__doc__.split("\n\n")[0])
    f.add_argument("--steps", type=int, default=3000)
    f.add_argument("--batch", type=int, default=32)
    f.add_argument("--lr", type=float, default=1e-3)
    f.add_argument("--width", type=int, default=16)
    f.add_argument("--save", default=None, help="the fitted end look's weights")
    b = sub.add_parser("builds")
    b.add_argument("--ckpt", required=True)
    b.add_argument("--end-look", required=True, help="fit --save's weights")
    b.add_argument("--width", type=int, default=16)
    b.add_argument("--shards", required=True)
    b.add_argument("--limit", type=int, default=500)
    a = ap.parse_args()
    torch.set_num_threads(1)
    {"cache": cache, "fit": fit, "builds": builds}[a.command](a)


if __name__ == "__main__":
    main()
