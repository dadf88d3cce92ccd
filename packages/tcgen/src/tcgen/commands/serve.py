"""`tcgen serve`: the HTTP job service (see docs/http-api.md).

Every argument is checked before the server starts: a bad one, a data directory another
server holds, or a non-loopback address with no token (unless --insecure) exits with status 2.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from .shard import UsageError, positive

LOG_LEVELS = ("critical", "error", "warning", "info", "debug")


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "serve",
        help="run the HTTP job service (submit, follow and download generation jobs)",
        description="Serve the job API on HOST:PORT (OpenAPI at /docs). Jobs live in "
        "DATA/tcgen.db and their shards in DATA/jobs/<id>/; a server restarted on the same "
        "DATA resumes the jobs it was running.",
    )
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default loopback)")
    p.add_argument("--port", default="8000", help="port (default 8000)")
    p.add_argument("--data", type=Path, default=Path("tcgen-data"), help="data directory")
    p.add_argument(
        "--workers", default="auto", help="workers shared by running jobs ('auto' = cores)"
    )
    p.add_argument("--backend", default="local", help="local (default) or ray")
    p.add_argument("--ray-address", default=None, help="Ray cluster to join (default: start one)")
    p.add_argument("--token-file", type=Path, default=None, help="file holding the bearer token")
    p.add_argument(
        "--insecure", action="store_true", help="allow a non-loopback address without a token"
    )
    p.add_argument(
        "--allowed-host",
        action="append",
        default=[],
        metavar="NAME",
        help="a Host name to answer besides localhost and loopback addresses (repeatable); "
        "on a loopback address any other Host is refused, against DNS rebinding",
    )
    p.add_argument("--recycle-after", default="500", help="samples per worker before a fresh one")
    p.add_argument(
        "--log-level", default="info", choices=LOG_LEVELS, help="log level (default info)"
    )
    p.add_argument("--sample-fn", default=None, help=argparse.SUPPRESS)  # tests: module:function
    p.set_defaults(func=run)


def parse_args(args: argparse.Namespace) -> dict[str, Any]:
    """The server's settings, or UsageError naming the flag."""
    from ..jobs_ray import INSTALL_HINT, ray_available
    from ..service.auth import check_listen, load_token

    port = positive("--port", args.port)
    if port > 65535:
        raise UsageError("--port", f"{port} is not a port number")
    workers = None if args.workers == "auto" else positive("--workers", args.workers)
    if args.backend not in ("local", "ray"):
        raise UsageError("--backend", f"{args.backend!r} is not local or ray")
    if args.backend == "ray" and not ray_available():
        raise UsageError("--backend", INSTALL_HINT)
    if args.ray_address and args.backend != "ray":
        raise UsageError("--ray-address", "only with --backend ray")
    token = None
    if args.token_file is not None:
        try:
            token = load_token(args.token_file)
        except ValueError as e:
            raise UsageError("--token-file", str(e)) from None
    try:
        check_listen(args.host, token, args.insecure)
    except ValueError as e:
        raise UsageError("--host", str(e)) from None
    for name in args.allowed_host:
        if not name or any(c.isspace() or c in "/:@" for c in name):
            raise UsageError("--allowed-host", f"{name!r} is not a host name (no port, no scheme)")
    return {
        "port": port,
        "workers": workers,
        "token": token,
        "allowed_hosts": allowed_hosts(args.host, args.allowed_host),
        "recycle_after": positive("--recycle-after", args.recycle_after),
    }


def allowed_hosts(host: str, extra: list[str]) -> frozenset[str] | None:
    """The Host names to accept besides loopback ones; None (no check) for a non-loopback
    address without --allowed-host, where clients reach it by whatever name routes there."""
    from ..service.auth import is_loopback

    if not (is_loopback(host) or extra):
        return None
    return frozenset(h.lower() for h in extra)


def run(args: argparse.Namespace) -> int:
    from ..jobs import DEFAULT_SAMPLE_FN, JobError, check_out_dir
    from ..service import DataDirBusy, Settings, open_backend, serve
    from ..service.server import lock_data_dir

    try:
        opts = parse_args(args)
        check_out_dir(args.data)
        lock_data_dir(args.data).close()  # fail now, not after Ray has started
    except (UsageError, JobError, DataDirBusy) as e:
        print(f"tcgen serve: error: {e}", file=sys.stderr)
        return 2
    logging.basicConfig(
        level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    try:
        backend = open_backend(args.backend, opts["workers"], args.ray_address)
    except JobError as e:
        print(f"tcgen serve: error: {e}", file=sys.stderr)
        return 2
    settings = Settings(
        data_dir=args.data,
        backend=backend,
        token=opts["token"],
        allowed_hosts=opts["allowed_hosts"],
        sample_fn=args.sample_fn or DEFAULT_SAMPLE_FN,
        recycle_after=opts["recycle_after"],
    )
    try:
        serve(settings, args.host, opts["port"], args.log_level.lower())
    except DataDirBusy as e:
        print(f"tcgen serve: error: {e}", file=sys.stderr)
        return 2
    return 0
