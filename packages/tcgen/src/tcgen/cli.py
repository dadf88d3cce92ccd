"""`tcgen` command line: one subcommand per module in `tcgen.commands`.

Each command module defines `add_parser(subparsers)` which registers its arguments and sets
`func(args) -> int`. Bad arguments exit with status 2 and a message naming the argument.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = ("shard", "inspect", "preview", "serve", "jobs")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tcgen", description="Tool-construction dataset generator."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"tcgen.commands.{name}")
        except ModuleNotFoundError as e:
            if e.name != f"tcgen.commands.{name}":
                raise
            continue
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
