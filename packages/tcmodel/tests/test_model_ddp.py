"""DDP: `torchrun --nproc-per-node 2` trains a few steps on the CPU with gloo, and both ranks end
with identical weights (each rank's weight fingerprint is gathered into train_summary.json)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_torchrun_two_ranks_stay_in_step(shard_dir, tmp_path):
    out = tmp_path / "ddp"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc-per-node",
        "2",
        "-m",
        "tcmodel.cli",
        "train",
        "--shards",
        str(shard_dir),
        "--out",
        str(out),
        "--preset",
        "tiny",
        "--steps",
        "4",
        "--batch-size",
        "2",
        "--device",
        "cpu",
        "--no-progress",
        "--ckpt-every",
        "2",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "train_summary.json").read_text())
    assert summary["world_size"] == 2 and summary["steps"] == 4
    a, b = summary["rank_fingerprints"]
    assert a == b, f"ranks diverged: {a} vs {b}"

    import torch

    ckpt = torch.load(out / "last.pt", weights_only=True)
    # both ranks' stream positions are kept: 2 ranks x 4 steps x batch 2
    assert sum(p for _, p in ckpt["data_state"].values()) == 16
    # and each rank's random state, which --resume puts back on that rank
    assert len(ckpt["rng_states"]) == 2
    assert all(s["cpu"].dtype == torch.uint8 for s in ckpt["rng_states"])
