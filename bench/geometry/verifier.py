"""Can a learned verifier pick a part's right class among the geometry branch's top three? It
reads what the branch saw (the part's and the tool's second-look vectors) and what a hypothesis
means for the pair (the rotation it gives the part, from the part's heading-aligned frame into
the tool's), and is trained on labels alone: whether the hypothesis is within 30 degrees of
the label, symmetry-aware, with the other part at its top class.

    # per sample on the labels' boxes: vectors, hypotheses and every combination's errors
    .venv/bin/python bench/geometry/verifier.py cache --ckpt C --shards S --limit N --out F.npz
    # fit on one cache (early-stopped on another), score on a third; with hypotheses.py's run
    # on the scored shards, also how many of its samples the chosen classes build
    .venv/bin/python bench/geometry/verifier.py fit --train A.npz --val B.npz --test C.npz \
        --inputs both [--builds hypotheses.json --shards S]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch
from hypotheses import top_classes
from scipy.spatial.transform import Rotation
from tcmodel.metrics import nearest_label
from tcmodel.predict import load
from tcrobot.trials import tasks_of
from two_stage import cache_and_fit, on_labels_boxes, right_ones_nll

K = 3  # hypotheses per part
GOOD_DEG = 30.0


def cache(a: argparse.Namespace) -> None:
    predictor = load(a.ckpt)
    rows: dict[str, list] = {k: [] for k in ("e_parts", "e_tool", "M", "logp", "rot", "task")}
    for n, s, out, order in on_labels_boxes(predictor, a.shards, a.limit):
        poses, tool = out.objects.part_poses, out.objects.tool_poses
        R_tool = out.objects.tool_rotations[0].double().numpy()
        hyps = [top_classes(poses, j, K) for j in order]
        rot = np.zeros((K, K, 2))
        for i in range(K):
            for j in range(K):
                Q = np.stack([R_tool @ hyps[0][0][i].T, R_tool @ hyps[1][0][j].T])
                match, _ = nearest_label(
                    s, [s.parts[m] for m in order], [0, 1], Rotation.from_matrix(Q).as_quat()
                )
                rot[i, j] = match.rot_deg
        tool_frame = tool.frames[0].double().numpy()
        part_frames = [poses.frames[j].double().numpy() for j in order]
        rows["M"].append(
            [
                [tool_frame.T @ R_tool @ hyps[m][0][h].T @ part_frames[m] for h in range(K)]
                for m in range(2)
            ]
        )
        rows["e_parts"].append([poses.embedding[j].float().numpy() for j in order])
        rows["e_tool"].append(tool.embedding[0].float().numpy())
        rows["logp"].append([hyps[m][2] for m in range(2)])
        rows["rot"].append(rot)
        rows["task"].append(n)
    np.savez_compressed(a.out, **{k: np.asarray(v, np.float32) for k, v in rows.items()})


def groups(path: str, inputs: str) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
    """(n, 2, K, F) features of each part's hypotheses, (n, 2, K) whether each is good, the
    samples' task numbers."""
    d = np.load(path)
    n = len(d["logp"])
    X, good = [], []
    for m in range(2):  # the other part at its top class
        rot = d["rot"][:, :, 0, 0] if m == 0 else d["rot"][:, 0, :, 1]
        per = []
        for h in range(K):
            f = [d["M"][:, m, h].reshape(n, 9), d["logp"][:, m, h : h + 1]]
            f.append(np.repeat(np.eye(K)[h][None], n, 0))
            if inputs in ("both", "part"):
                f.append(d["e_parts"][:, m])
            if inputs in ("both", "tool"):
                f.append(d["e_tool"])
            per.append(np.concatenate(f, 1))
        X.append(np.stack(per, 1))
        good.append(rot < GOOD_DEG)
    X_t = torch.tensor(np.stack(X, 1), dtype=torch.float32)
    return X_t, torch.tensor(np.stack(good, 1)), d["task"].astype(int)


def fit(a: argparse.Namespace) -> None:
    torch.manual_seed(a.seed)
    (Xtr, Ytr, _), (Xva, Yva, _), (Xte, Yte, tasks) = (
        groups(p, a.inputs) for p in (a.train, a.val, a.test)
    )
    F = Xtr.shape[-1]
    mean, std = Xtr.reshape(-1, F).mean(0), Xtr.reshape(-1, F).std(0) + 1e-4
    net = torch.nn.Sequential(
        torch.nn.Linear(F, 128),
        torch.nn.ReLU(),
        torch.nn.Dropout(0.3),
        torch.nn.Linear(128, 64),
        torch.nn.ReLU(),
        torch.nn.Linear(64, 1),
    )
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=1e-2)

    def choose(X: torch.Tensor) -> torch.Tensor:
        net.eval()
        with torch.no_grad():
            c = net((X - mean) / std).squeeze(-1).argmax(-1)
        net.train()
        return c

    def share(X: torch.Tensor, Y: torch.Tensor) -> float:
        return torch.gather(Y, 2, choose(X)[..., None]).float().mean().item()

    print(
        f"top class within {GOOD_DEG:.0f} deg: val {Yva[..., 0].float().mean():.3f}, test "
        f"{Yte[..., 0].float().mean():.3f}; best of {K}: val {Yva.any(-1).float().mean():.3f}, "
        f"test {Yte.any(-1).float().mean():.3f}"
    )
    best, state = -1.0, None
    for epoch in range(a.epochs):
        for batch in torch.randperm(len(Xtr)).split(64):
            s = net((Xtr[batch] - mean) / std).reshape(-1, K)
            y = Ytr[batch].reshape(-1, K)
            keep = y.any(1)  # the probability of the good hypotheses, together
            loss = right_ones_nll(s[keep], y[keep])
            opt.zero_grad()
            loss.backward()
            opt.step()
        val = share(Xva, Yva)
        if val > best:
            best, state = val, {k: v.clone() for k, v in net.state_dict().items()}
        if (epoch + 1) % 10 == 0:
            print(f"epoch {epoch + 1}: train {share(Xtr, Ytr):.3f}, val {val:.3f}")
    net.load_state_dict(state)
    print(
        f"[{a.inputs}] early-stopped: train {share(Xtr, Ytr):.3f}, val {share(Xva, Yva):.3f}, "
        f"test {share(Xte, Yte):.3f}"
    )
    if a.builds:
        with open(a.builds) as f:
            built = {
                (r["shard"], r["scene_index"]): {
                    tuple(c["classes"]): c["built"] for c in r["combinations"]
                }
                for r in json.load(f)["rows"]
            }
        order = list(tasks_of(a.shards, int(tasks.max()) + 1))
        chosen = choose(Xte)
        rows = [(built[order[t]], chosen[i]) for i, t in enumerate(tasks) if order[t] in built]
        print(
            f"builds of {len(rows)}: chosen {sum(b[(int(c[0]), int(c[1]))] for b, c in rows)}, "
            f"top classes {sum(b[(0, 0)] for b, _ in rows)}"
        )


def main() -> None:
    ap, _, _, f = cache_and_fit(__doc__.split("\n\n")[0])
    f.add_argument("--inputs", default="both", choices=["none", "part", "tool", "both"])
    f.add_argument("--epochs", type=int, default=60)
    f.add_argument("--builds", default=None, help="hypotheses.py's run on the test shards")
    f.add_argument("--shards", default=None, help="the test shards (with --builds)")
    a = ap.parse_args()
    torch.set_num_threads(1)
    cache(a) if a.command == "cache" else fit(a)


if __name__ == "__main__":
    main()
