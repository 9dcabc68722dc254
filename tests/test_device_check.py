"""``bench/device_check.py`` (issue #13) at toy sizes on the CPU (Warp's CPU device), so the prepared GPU check
cannot rot while no GPU is lent: every row it prints is produced and positive."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

from phygile.sim.warp_backend import available

ok, why = available()
BENCH = Path(__file__).resolve().parents[1] / "bench"


@pytest.mark.skipif(not ok, reason=why)
def test_device_check_runs_at_toy_size_on_the_cpu(capsys: pytest.CaptureFixture[str]) -> None:
    sys.path.insert(0, str(BENCH))
    try:
        import device_check
    finally:
        sys.path.remove(str(BENCH))
    device_check.main(["--device", "cpu", "--envs", "4", "--steps", "2", "--iterations", "1", "--rollout", "4",
                       "--gen-steps", "1", "--gen-batch", "2", "--gen-frames", "16", "--params", "params.yaml"])
    out = capsys.readouterr().out
    row = re.search(r"^\s+4((?:\s+[\d.]+(?:\s+\(\d+ s\))?)+)", out, re.M)
    assert row, out
    figures = [float(v) for v in row.group(1).split()[:7]]
    assert len(figures) == 7 and all(v > 0 for v in figures), out
    assert re.search(r"generator [\d.]+ M params, batch 2 x 16 frames: [\d.]+ train steps/s", out), out
    assert re.search(r"DDIM \d+ steps: [\d.]+ s/motion \(batch 1\)", out), out
