"""`tcgen preview`: draw one sample as a PNG, from a shard or generated on the fly."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..config import ConfigError
from .options import add_generator_options, config_from_args


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "preview",
        help="draw one sample (both depth maps, boxes, target pair, attach points) as a PNG",
        description="Draw sample INDEX of SHARD, or, without SHARD, generate sample "
        "(--seed, --index) with the generator options and draw it.",
    )
    p.add_argument("shard", nargs="?", type=Path, help="an MCAP shard (omit to generate)")
    p.add_argument("--index", type=int, default=0, help="scene index (default 0)")
    p.add_argument("--seed", type=int, default=0, help="job seed when generating (default 0)")
    p.add_argument("--out", type=Path, default=Path("preview.png"), help="PNG to write")
    add_generator_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..preview import write_preview

    if args.shard is not None:
        from ..shards import ShardError, read_sample

        try:
            sample = read_sample(args.shard, args.index)
        except (ShardError, FileNotFoundError, KeyError) as e:
            print(f"tcgen preview: {e}", file=sys.stderr)
            return 2
    else:
        from ..generate import generate_sample

        try:
            config = config_from_args(args)
        except ConfigError as e:
            print(f"tcgen preview: --{e.field}: {e}", file=sys.stderr)
            return 2
        if args.index < 0 or args.seed < 0:
            print("tcgen preview: --seed and --index must be >= 0", file=sys.stderr)
            return 2
        sample = generate_sample(config, args.seed, args.index)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_preview(sample, args.out)
    print(f"wrote {args.out}")
    return 0
