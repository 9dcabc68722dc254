"""Run a DVC stage script (``stages/<name>.py``) in-process, as ``dvc repro`` would run it."""

from __future__ import annotations

import importlib.util
import os
import socket
import subprocess
import sys
from pathlib import Path

STAGES = Path(__file__).resolve().parent.parent / "stages"


def run_stage(name: str, *argv: str) -> int:
    """``python stages/<name>.py ARGV...`` without a subprocess; returns the exit status."""
    spec = importlib.util.spec_from_file_location(f"stage_{name}", STAGES / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return int(module.main(list(argv)))


def torchrun(script: Path, *argv: str, nproc: int = 2) -> subprocess.CompletedProcess[str]:
    """``torchrun --nproc_per_node=nproc script ARGV...`` on a free local port, outside any torchrun environment."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if k not in ("WORLD_SIZE", "RANK", "LOCAL_RANK")}
    cmd = [os.path.abspath(sys.executable), "-m", "torch.distributed.run", f"--nproc_per_node={nproc}",
           f"--master_port={port}", str(script), *argv]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
