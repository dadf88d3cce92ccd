"""`tcgen preview`: a picture of a sample, generated on the fly or read from a shard."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
from tcgen.generate import generate_sample
from tcgen.preview import GREEN, draw_sample
from tcgen.shards import read_sample

SAMPLES = Path(__file__).parents[3] / "datasets" / "samples" / "kinect-320x240"


def _tcgen(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "tcgen.cli", *args], capture_output=True, text=True, timeout=120
    )


def test_preview_from_a_generated_sample_draws_the_target_in_green(tmp_path):
    out = tmp_path / "p.png"
    result = _tcgen("preview", "--seed", "2", "--index", "1", "--resolution", "160x120",
                    "--out", str(out))  # fmt: skip
    assert result.returncode == 0, result.stderr
    image = cv2.imread(str(out))
    assert image.shape[1] == 2 * 160 * 4  # both scenes side by side, scaled up to 480 rows
    assert (np.abs(image.astype(int) - GREEN).sum(axis=2) == 0).sum() > 100


def test_preview_from_a_shard_matches_the_sample_it_reads(tmp_path):
    out = tmp_path / "p.png"
    result = _tcgen("preview", str(SAMPLES), "--index", "4", "--out", str(out))
    assert result.returncode == 0, result.stderr
    expected = draw_sample(read_sample(SAMPLES, 4))
    assert np.array_equal(cv2.imread(str(out)), expected)


def test_preview_of_a_missing_index_or_bad_option_exits_2_naming_it(tmp_path):
    missing = _tcgen("preview", str(SAMPLES), "--index", "999", "--out", str(tmp_path / "a.png"))
    assert missing.returncode == 2 and "999" in missing.stderr
    bad = _tcgen("preview", "--resolution", "0x0", "--out", str(tmp_path / "b.png"))
    assert bad.returncode == 2 and "resolution" in bad.stderr
    assert not any(tmp_path.iterdir())


def test_drawing_does_not_change_the_sample():
    from tcgen import GeneratorConfig

    sample = generate_sample(GeneratorConfig(resolution=(160, 120)), 0, 0)
    before = sample.parts_depth.copy()
    draw_sample(sample)
    assert np.array_equal(sample.parts_depth, before)
