"""Memory of a huge job before and while it writes its first shards (docs/reliability.md).

    .venv/bin/python bench/memory_flat.py [--seconds 20]

1. `tcgen shard --n 10^12 --shard-size 2 --workers 1` at 160x120: the peak RSS of the tcgen
   process, and of it with its generator worker, and how many shards it wrote.
2. `tcgen serve --workers 1` with one job `{"n": 10^7, "shard_size": 1}` queued: the server
   process's RSS idle and at peak (its worker apart).
Each run is stopped after --seconds; nothing is kept.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "packages" / "tcgen" / "tests"))


def rss(pid: int) -> int:
    """Resident bytes of one process (0 once it is gone)."""
    try:
        return int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * os.sysconf("SC_PAGESIZE")
    except (OSError, IndexError):
        return 0


def session_rss(sid: int) -> int:
    """Resident bytes of every process in a session: a command and the workers it spawned."""
    total = 0
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if os.getsid(int(d.name)) == sid:
                    total += rss(int(d.name))
            except OSError:
                pass
    return total


def shard_run(seconds: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "job"
        cmd = [
            sys.executable,
            "-m",
            "tcgen.cli",
            "shard",
            "--n",
            str(10**12),
            "--shard-size",
            "2",
            "--resolution",
            "160x120",
            "--workers",
            "1",
            "--out",
            str(out),
            "--quiet",
        ]
        p = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL)
        own = tree = 0
        end = time.monotonic() + seconds
        while time.monotonic() < end and p.poll() is None:
            own, tree = max(own, rss(p.pid)), max(tree, session_rss(p.pid))
            time.sleep(0.25)
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
        shards = len(list(out.glob("shard-*.mcap")))
        print(
            f"tcgen shard --n 10^12: peak RSS {own / 1e6:.0f} MB (with its worker "
            f"{tree / 1e6:.0f} MB); {shards} shards written in {seconds:.0f} s"
        )


def serve_run(seconds: float) -> None:
    from service_helpers import Server

    with tempfile.TemporaryDirectory() as tmp:
        server = Server(Path(tmp) / "data", workers=1).start()
        try:
            assert server.proc is not None
            idle = rss(server.proc.pid)
            job = server.submit(10_000_000, shard_size=1)
            peak = 0
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                peak = max(peak, rss(server.proc.pid))
                time.sleep(0.25)
            done = server.job(job)["progress"]["done"]
        finally:
            server.stop()
    print(
        f"tcgen serve, a 10^7-sample job of 1-sample shards: RSS {idle / 1e6:.0f} MB idle, "
        f"{peak / 1e6:.0f} MB at peak; {done} samples done in {seconds:.0f} s"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20)
    args = parser.parse_args()
    shard_run(args.seconds)
    serve_run(args.seconds)


if __name__ == "__main__":
    main()
