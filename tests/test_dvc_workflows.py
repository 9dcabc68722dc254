"""The DVC workflows docs/scale.md documents, with the pinned DVC (issue #13): a shared remote (push → a fresh
clone pulls the artifacts instead of recomputing them) and queued parameter sweeps (``dvc exp run --queue`` +
``dvc queue start``). A tiny repository of the project's shape: a params file, a stage script, a cached output."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

PY = os.path.abspath(sys.executable)
DVC = [PY, "-m", "dvc"]
STAGE = """\
import json, sys
import yaml
p = yaml.safe_load(open("params.yaml"))["train"]
json.dump({"y": p["x"] * 2}, open("metrics.json", "w"))
open("model.bin", "w").write("weights " * p["x"])
"""
DVC_YAML = """\
stages:
  train:
    cmd: python stage.py
    deps: [stage.py]
    params: [train.x]
    outs: [model.bin]
    metrics: [{metrics.json: {cache: false}}]
"""


def _run(cmd: list[str], cwd: Path) -> str:
    env = {**os.environ, "PATH": f"{Path(PY).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, f"{' '.join(cmd)}:\n{out.stdout[-2000:]}\n{out.stderr[-2000:]}"
    return out.stdout


@pytest.fixture
def repo(tmp_path: Path) -> Path:
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    r = tmp_path / "repo"
    r.mkdir()
    for cmd in (["git", "init", "-q"], ["git", "config", "user.email", "ci@example.org"],
                ["git", "config", "user.name", "ci"]):
        _run(cmd, r)
    _run([*DVC, "init", "-q"], r)
    (r / "params.yaml").write_text("train:\n  x: 1\n")
    (r / "stage.py").write_text(STAGE)
    (r / "dvc.yaml").write_text(DVC_YAML)
    _run([*DVC, "repro", "-q"], r)
    _run(["git", "add", "-A"], r)
    _run(["git", "commit", "-qm", "pipeline"], r)
    return r


def test_shared_remote_push_then_pull_in_a_fresh_clone(repo: Path, tmp_path: Path) -> None:
    remote = tmp_path / "remote"
    _run([*DVC, "remote", "add", "-d", "shared", str(remote)], repo)
    _run(["git", "commit", "-qam", "remote"], repo)
    _run([*DVC, "push", "-q"], repo)
    clone = tmp_path / "clone"
    _run(["git", "clone", "-q", str(repo), str(clone)], tmp_path)
    assert not (clone / "model.bin").exists()
    _run([*DVC, "pull", "-q"], clone)
    assert (clone / "model.bin").read_text() == "weights "
    status = _run([*DVC, "status"], clone)
    assert "up to date" in status  # pulled, not recomputed: the lock matches


def test_queued_parameter_sweep_runs_each_experiment(repo: Path) -> None:
    for x in (2, 3):
        _run([*DVC, "exp", "run", "--queue", "-S", f"train.x={x}", "-n", f"x{x}"], repo)
    _run([*DVC, "queue", "start", "-j", "1"], repo)
    deadline = time.monotonic() + 180
    while True:
        status = _run([*DVC, "queue", "status"], repo)
        if "Queued" not in status and "Running" not in status:
            break
        assert time.monotonic() < deadline, status
        time.sleep(1.0)
    show = json.loads(_run([*DVC, "exp", "show", "--json"], repo))
    exps = {e["name"]: e["revs"][0]["data"] for row in show for e in (row.get("experiments") or [])}
    assert {n: d["metrics"]["metrics.json"]["data"]["y"] for n, d in exps.items()} == {"x2": 4, "x3": 6}
    assert json.loads((repo / "metrics.json").read_text()) == {"y": 2}  # the workspace is untouched
