"""`tcgen jobs submit|status|wait|download|cancel`: drive a `tcgen serve` without curl loops.

The server is --url (or $TCGEN_URL, default http://127.0.0.1:8000), its token the file
--token-file (or $TCGEN_TOKEN_FILE). Exit status: 0 when done, 1 when the job failed or was
cancelled (wait) or the server cannot be reached, 2 for bad input, the server's 4xx included.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from .options import add_generator_options
from .shard import UsageError, generator_config, job_size


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "jobs",
        help="submit, follow, download or cancel jobs of a tcgen serve",
        description="Talk to a running `tcgen serve`.",
    )
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--url",
        default=os.environ.get("TCGEN_URL", "http://127.0.0.1:8000"),
        help="server URL (default $TCGEN_URL or http://127.0.0.1:8000)",
    )
    common.add_argument(
        "--token-file",
        type=Path,
        default=os.environ.get("TCGEN_TOKEN_FILE"),
        help="file holding the bearer token (default $TCGEN_TOKEN_FILE)",
    )
    sub = p.add_subparsers(dest="jobs_command", required=True, metavar="ACTION")

    s = sub.add_parser("submit", parents=[common], help="queue a job and print its id")
    s.add_argument("--n", required=True, help="number of samples")
    s.add_argument("--shard-size", default="100", help="samples per shard (default 100)")
    s.add_argument("--seed", default="0", help="job seed (default 0)")
    add_generator_options(s)
    s.add_argument("--wait", action="store_true", help="then wait for it, with a progress bar")
    s.set_defaults(func=submit)

    st = sub.add_parser("status", parents=[common], help="one job's status, or every job")
    st.add_argument("id", nargs="?", help="job id (omit to list all jobs)")
    st.add_argument("--json", action="store_true", help="print the server's JSON")
    st.set_defaults(func=status)

    w = sub.add_parser("wait", parents=[common], help="wait for a job, with a progress bar")
    w.add_argument("id")
    w.add_argument("--timeout", type=float, default=None, help="give up after this many seconds")
    w.add_argument("--poll", type=float, default=1.0, help="seconds between polls (default 1)")
    w.add_argument("--quiet", action="store_true", help="no progress bar")
    w.set_defaults(func=wait)

    d = sub.add_parser("download", parents=[common], help="fetch a job's shards and manifest")
    d.add_argument("id")
    d.add_argument("--out", required=True, type=Path, help="directory to fill (resumable)")
    d.set_defaults(func=download)

    c = sub.add_parser("cancel", parents=[common], help="cancel a queued or running job")
    c.add_argument("id")
    c.set_defaults(func=cancel)


def _client(args: argparse.Namespace) -> Any:
    from ..client import Client
    from ..service.auth import load_token

    token = None
    if args.token_file:
        try:
            token = load_token(args.token_file)
        except ValueError as e:
            raise UsageError("--token-file", str(e)) from None
    return Client(args.url, token)


def _guard(fn: Any) -> Any:
    """Turn the errors a user can cause into a message and an exit status."""

    def run(args: argparse.Namespace) -> int:
        from ..client import APIError

        try:
            return int(fn(args))
        except UsageError as e:
            print(f"tcgen jobs: error: {e}", file=sys.stderr)
            return 2
        except APIError as e:
            print(f"tcgen jobs: {e}", file=sys.stderr)
            return 2 if 400 <= e.status < 500 else 1
        except TimeoutError as e:
            print(f"tcgen jobs: {e}", file=sys.stderr)
            return 1

    return run


def _line(s: dict[str, Any]) -> str:
    p = s["progress"]
    return (
        f"{s['id']}  {s['state']:<9}  {p['done']}/{p['total']} samples  "
        f"{p['shards_done']}/{p['shards_total']} shards  created {s['created']}"
    )


@_guard
def submit(args: argparse.Namespace) -> int:
    n, shard_size, seed = job_size(args)
    config = generator_config(args).to_dict()
    client = _client(args)
    job = client.submit(n, shard_size=shard_size, seed=seed, config=config)
    print(job["id"])
    if args.wait:
        return _wait(client, job["id"], None, 1.0, quiet=False)
    return 0


@_guard
def status(args: argparse.Namespace) -> int:
    client = _client(args)
    got: Any = client.status(args.id) if args.id else client.jobs()
    if args.json:
        print(json.dumps(got, indent=1))
    elif args.id:
        print(_line(got))
        if got.get("error"):
            print(f"error: {got['error']}")
    else:
        for s in got:
            print(_line(s))
    return 0


def _wait(client: Any, job_id: str, timeout: float | None, poll: float, quiet: bool) -> int:
    from tqdm import tqdm

    bar: Any = None

    def show(s: dict[str, Any]) -> None:
        nonlocal bar
        if quiet:
            return
        p = s["progress"]
        if bar is None:
            bar = tqdm(total=p["total"], unit="sample", desc=job_id, dynamic_ncols=True)
        bar.set_postfix(state=s["state"], shards=f"{p['shards_done']}/{p['shards_total']}")
        bar.update(p["done"] - bar.n)

    try:
        final = client.wait(job_id, poll=poll, timeout=timeout, progress=show)
    finally:
        if bar is not None:
            bar.close()
    print(_line(final))
    if final["state"] != "succeeded":
        if final.get("error"):
            print(f"error: {final['error']}", file=sys.stderr)
        return 1
    return 0


@_guard
def wait(args: argparse.Namespace) -> int:
    return _wait(_client(args), args.id, args.timeout, args.poll, args.quiet)


@_guard
def download(args: argparse.Namespace) -> int:
    m = _client(args).download(args.id, args.out)
    state = "complete" if m.complete else f"incomplete: {m.done}/{m.n} samples so far"
    size = sum(e.bytes for e in m.shards)
    print(f"{args.out}: {len(m.shards)} shards, {size / 1e6:.2f} MB ({state})")
    return 0


@_guard
def cancel(args: argparse.Namespace) -> int:
    s = _client(args).cancel(args.id)
    print(_line(s) + ("  (stopping)" if s["state"] == "running" else ""))
    return 0
