"""Training steps/s and inference fps of TC-GRCNN for each preset on this machine.

    .venv/bin/python bench/model_speed.py                      # every preset, CPU
    .venv/bin/python bench/model_speed.py --preset paper --device cuda

Inputs are synthetic samples (tcmodel.synthetic) at 640x480, resized by the model as real
shards would be. A training step is forward + backward + SGD step at --batch-size; fps is whole
predictions at batch 1 (prepare both depth maps, forward, map back), as `tcmodel eval` counts it.
The paper reports 7.2 fps for TC-GRCNN(SR) (ResNet-101, 640x480, on its GPU).
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import torch
from tcmodel.config import PRESETS, model_config
from tcmodel.data import collate, encode
from tcmodel.model import TCGRCNN
from tcmodel.predict import Predictor
from tcmodel.synthetic import make_sample


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def bench(preset: str, variant: str, device: torch.device, batch: int, steps: int, preds: int):
    cfg = model_config(variant, preset)
    samples = [make_sample(0, i, size=(640, 480)) for i in range(max(batch, 4))]
    model = TCGRCNN(cfg).to(device)
    opt = torch.optim.SGD(model.parameters(), lr=1e-3, momentum=0.9)
    items = [
        encode(s, cfg.input_size, cfg.depth_scale, holes_on_table=cfg.holes_on_table)
        for s in samples[:batch]
    ]
    b = collate(items).to(device)
    model.train()

    def step() -> None:
        out = model(b.tool, b.parts, b.targets, views=b.views)
        loss = torch.stack(list(out.losses.values())).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()

    for _ in range(2):
        step()
    sync(device)
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    sync(device)
    train_s = (time.perf_counter() - t0) / steps

    predictor = Predictor(model, cfg, device)
    for s in samples[:3]:
        predictor.predict_sample(s)
    sync(device)
    t0 = time.perf_counter()
    for k in range(preds):
        predictor.predict_sample(samples[k % len(samples)])
    sync(device)
    fps = preds / (time.perf_counter() - t0)
    return {
        "preset": preset,
        "variant": variant,
        "device": str(device),
        "input": f"{cfg.input_size[0]}x{cfg.input_size[1]}",
        "params_m": round(sum(p.numel() for p in model.parameters()) / 1e6, 2),
        "batch": batch,
        "train_step_s": round(train_s, 4),
        "train_steps_per_s": round(1 / train_s, 2),
        "inference_fps": round(fps, 2),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--preset", nargs="+", default=list(PRESETS), choices=list(PRESETS))
    p.add_argument("--variant", default="tc-grcnn-sr")
    p.add_argument("--device", default="cpu")
    p.add_argument("--batch-size", type=int, default=2)
    p.add_argument("--steps", type=int, default=0, help="timed steps (default: by preset)")
    p.add_argument("--preds", type=int, default=0, help="timed predictions (default: by preset)")
    args = p.parse_args()
    device = torch.device(args.device)
    print(
        f"# {platform.processor() or platform.machine()}, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads, device {device}"
    )
    for preset in args.preset:
        heavy = preset == "paper" and device.type == "cpu"
        steps = args.steps or (3 if heavy else 20)
        preds = args.preds or (5 if heavy else 50)
        print(json.dumps(bench(preset, args.variant, device, args.batch_size, steps, preds)))


if __name__ == "__main__":
    main()
