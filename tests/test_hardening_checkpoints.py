"""Hardening of the generator / evaluator checkpoints (issue #14): an unreadable ``ckpt.pt`` is reported with
its path, moved aside to ``ckpt.pt.corrupt`` and training restarts from scratch instead of crashing forever."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
from test_eval_metrics import KIND_CAPTIONS, make_clip, tiny_train_cfg

from phygile.core.checkpoint import load_checkpoint, save_checkpoint
from phygile.data.motion import write_motions
from phygile.eval.train_evaluator import train_evaluator
from phygile.features import layout as L
from phygile.features.dataset import write_feature_dataset
from phygile.robot import G1

SIG = "sig-1"


class NotATensor:
    """Something ``torch.load(weights_only=True)`` must refuse to unpickle."""


def truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def garbage(path: Path) -> None:
    path.write_bytes(b"\x00not a zip file at all" * 10)


def empty(path: Path) -> None:
    path.write_bytes(b"")


def not_a_dict(path: Path) -> None:
    torch.save([1, 2, 3], path)


def unsafe_pickle(path: Path) -> None:
    torch.save({"signature": SIG, "step": 1, "payload": NotATensor()}, path)


CORRUPTIONS: dict[str, Callable[[Path], None]] = {
    "truncated": truncate, "garbage": garbage, "empty": empty, "not_a_dict": not_a_dict,
    "unsafe_pickle": unsafe_pickle,
}


@pytest.mark.parametrize("corrupt", CORRUPTIONS.values(), ids=CORRUPTIONS.keys())
def test_unreadable_checkpoint_is_moved_aside(tmp_path: Path, caplog: pytest.LogCaptureFixture,
                                              corrupt: Callable[[Path], None]) -> None:
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, {"signature": SIG, "step": 7, "w": torch.arange(1000.0)})
    corrupt(path)
    bad = path.read_bytes()
    caplog.set_level(logging.WARNING)
    assert load_checkpoint(path, SIG) is None  # start from scratch
    assert not path.exists()
    assert (tmp_path / "ckpt.pt.corrupt").read_bytes() == bad
    assert str(path) in caplog.text and "ckpt.pt.corrupt" in caplog.text
    # the next save and load work normally
    save_checkpoint(path, {"signature": SIG, "step": 8})
    assert load_checkpoint(path, SIG)["step"] == 8


def test_good_and_foreign_checkpoints_are_unchanged(tmp_path: Path) -> None:
    path = tmp_path / "ckpt.pt"
    assert load_checkpoint(path, SIG) is None  # none yet
    save_checkpoint(path, {"signature": SIG, "step": 3, "w": torch.ones(2)})
    assert load_checkpoint(path, SIG)["step"] == 3
    assert load_checkpoint(path, "other-sig") is None and path.exists()  # another run's file is left alone
    assert not (tmp_path / "ckpt.pt.corrupt").exists()


@pytest.fixture(scope="module")
def eval_data(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    robot, rng = G1(), np.random.default_rng(5)
    root = tmp_path_factory.mktemp("evaldata")
    clips = [make_clip(robot, rng, rng.uniform(1.2, 2.0), kind, f"clip{i:02d}", KIND_CAPTIONS[kind])
             for i, kind in enumerate(list(KIND_CAPTIONS) * 6)]
    write_motions(root / "motions.parquet", clips)
    write_feature_dataset(root / "features", {c.clip_id: np.zeros((c.num_frames, L.DIM), np.float32) for c in clips})
    return root / "motions.parquet", root / "features"


def test_evaluator_restarts_after_corrupt_checkpoint(tmp_path: Path, eval_data: tuple[Path, Path],
                                                     caplog: pytest.LogCaptureFixture) -> None:
    motions, features = eval_data
    run = tmp_path / "run"
    assert train_evaluator(tiny_train_cfg(), None, motions, features, run, seed=3, progress=False,
                           max_steps=2)["stopped_at"] == 2
    truncate(run / "ckpt.pt")
    caplog.set_level(logging.WARNING)
    metrics = train_evaluator(tiny_train_cfg(), None, motions, features, run, seed=3, progress=False)
    assert metrics["resumed_from"] == 0 and metrics["steps"] == 6
    assert str(run / "ckpt.pt") in caplog.text
    assert (run / "ckpt.pt.corrupt").exists() and (run / "evaluator.pt").exists()

    fresh = tmp_path / "fresh"
    train_evaluator(tiny_train_cfg(), None, motions, features, fresh, seed=3, progress=False)
    a = torch.load(run / "evaluator.pt", weights_only=True)
    b = torch.load(fresh / "evaluator.pt", weights_only=True)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)  # the same as a clean run
