"""`python -m rig.capture.timing`: the time per image, the rig opened through the wiring point."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_capture_timing_turns_three_times_and_prints_the_time_per_image(tmp_path):
    out = subprocess.run([sys.executable, "-m", "rig.capture.timing", "--step", "160", "--settle", "0",
                          "--data", str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    labels = [line.split(":")[0] for line in out.stdout.splitlines()]
    assert labels == ["overlapped, 1 saver", "overlapped, 2 savers", "sequential"]
    for line in out.stdout.splitlines():
        assert re.search(r": \d+\.\d{3} s per image over 3 images \(move ", line), line
    assert not any(tmp_path.iterdir())          # each run's frames went with its temporary folder
