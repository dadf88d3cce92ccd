"""Memory does not grow with a job's size: shards are planned lazily, so a job of 10^12 samples
writes its first shards in as little memory as a job of ten (it took gigabytes, then a
MemoryError, before its first sample)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

from tcgen.shards import Manifest, plan_shards
from tcgen.shards.manifest import shard_count

LIMIT_MB = 300
SCRIPT = """
import resource, sys
resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))  # the old plan died here at once
from tcgen.config import GeneratorConfig
from tcgen.jobs import run_job
seen = []
result = run_job(
    sys.argv[1], 10**12, GeneratorConfig(resolution=(64, 48)), shard_size=2, workers=1,
    sample_fn="tcgen.shards.fake:fake_sample", progress=seen.append,
    should_stop=lambda: bool(seen) and seen[-1].shards_done >= 3,
)
# VmHWM: this process's peak RSS (ru_maxrss would carry over the forking parent's across exec)
peak = next(line for line in open("/proc/self/status") if line.startswith("VmHWM")).split()[1]
print(result.state, len(result.manifest.shards), peak)
"""


def test_plan_is_lazy() -> None:
    plan = plan_shards(10**12, 7)
    assert next(plan) == ("shard-000000.mcap", 0, 6) and next(plan)[0] == "shard-000001.mcap"
    assert shard_count(10**12, 7) == 142857142858
    assert list(plan_shards(5, 2)) == [
        ("shard-000000.mcap", 0, 1), ("shard-000001.mcap", 2, 3), ("shard-000002.mcap", 4, 4),
    ]  # fmt: skip


def test_a_job_of_a_trillion_samples_starts_in_flat_memory(tmp_path: Path) -> None:
    job = tmp_path / "job"
    run = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(SCRIPT), str(job)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    state, shards, max_rss_kb = run.stdout.split()
    assert state == "cancelled" and int(shards) >= 3
    assert int(max_rss_kb) < LIMIT_MB * 1000, f"peak RSS {int(max_rss_kb) // 1000} MB"
    m = Manifest.load(job)
    assert m is not None and m.n == 10**12 and not m.complete
