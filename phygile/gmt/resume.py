"""Checkpoints and exact resume of a tracker training run (:func:`phygile.gmt.train.train_gmt`).

* checkpoints are rsl-rl's own ``model_<it>.pt`` in ``out_dir/checkpoints`` (``it`` = index of the last
  completed iteration; :func:`chunks` cuts the run into ``learn`` calls that end on them), next to
  ``signature.json`` (:func:`run_signature`: the hash of every setting that shapes the run except
  ``iterations``, and of the training clips' content, :func:`clips_digest`);
* each checkpoint also holds the run state an exact resume needs (:func:`run_state`: RNGs, the logger's
  episode buffers, the sampler's, curriculum's and expert addition's records);
* :func:`resume_point` loads the newest readable checkpoint of the same signature inside the run's budget
  (``torch.load(weights_only=True)``: state dicts, tensors and numbers only); the others are set aside (:func:`set_aside`: ``superseded-<signature>/``, ``past-budget-<iterations>/``,
  ``unreadable/``), never deleted — except that the checkpoints made before Stage II still serve when only the
  Stage II settings changed;
* :func:`continue_from` seeds another run folder with Stage I's last checkpoint (DVC ``ablate_gmt@<variant>``
  after ``ablate_gmt_stage_one@<variant>``).
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import shutil
from collections import deque
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from rsl_rl.runners import OnPolicyRunner

from phygile.core.checkpoint import config_signature, content_digest
from phygile.core.io import atomic_path, write_json
from phygile.data.motion import MotionClip
from phygile.gmt.config import GMTConfig
from phygile.sim.randomization import DomainRandConfig

if TYPE_CHECKING:
    from phygile.gmt.train import GMTTrainConfig

_CKPT = re.compile(r"^model_(\d+)\.pt$")
log = logging.getLogger(__name__)

#: checkpoint layout version: part of the run signature (checkpoints of an older layout are superseded)
RESUME_FORMAT = 2


def run_state(runner: OnPolicyRunner) -> dict[str, Any]:
    """What besides the networks shapes the rest of a run (see :class:`ResumableRunner`)."""
    env, lg = runner.env, runner.logger
    state: dict[str, Any] = {
        "torch_rng": torch.get_rng_state(),
        "env_rng": env.generator.get_state(),
        "domain_rand_rng": env.domain_rand.gen.get_state(),
        "reset_noise_rng": env.domain_rand.reset_gen.get_state(),
        "rewbuffer": [float(v) for v in lg.rewbuffer],
        "lenbuffer": [float(v) for v in lg.lenbuffer],
    }
    if hasattr(env.sampler, "state_dict"):  # the adaptive sampler's file statistics
        state["sampler"] = env.sampler.state_dict()
    if getattr(runner, "curriculum", None) is not None:  # the level curriculum's schedule
        state["curriculum"] = runner.curriculum.state_dict()
    if getattr(runner, "expansion", None) is not None:  # Stage II's routing record and expert additions
        state["expansion"] = runner.expansion.state_dict()
    if torch.cuda.is_available() and torch.device(runner.device).type == "cuda":
        state["cuda_rng"] = torch.cuda.get_rng_state(torch.device(runner.device))
    return state


def restore_run_state(runner: OnPolicyRunner, state: dict[str, Any], stage_two: bool = True) -> None:
    """Inverse of :func:`run_state`. A checkpoint made before Stage II (not ``stage_two``) leaves the
    expert-addition record as built: Stage I never touches it, and a Stage I run without one serves too."""
    env, lg = runner.env, runner.logger
    torch.set_rng_state(state["torch_rng"])
    env.generator.set_state(state["env_rng"])
    env.domain_rand.gen.set_state(state["domain_rand_rng"])
    if "reset_noise_rng" in state:  # checkpoints of 2026-12-24 and later
        env.domain_rand.reset_gen.set_state(state["reset_noise_rng"])
    lg.rewbuffer = deque(state["rewbuffer"], maxlen=lg.rewbuffer.maxlen)
    lg.lenbuffer = deque(state["lenbuffer"], maxlen=lg.lenbuffer.maxlen)
    if hasattr(env.sampler, "load_state_dict"):
        if "sampler" not in state:
            raise ValueError("checkpoint has no adaptive sampler state (made without train_gmt.adaptive_sampling)")
        env.sampler.load_state_dict(state["sampler"])
    if getattr(runner, "curriculum", None) is not None:
        if "curriculum" not in state:
            raise ValueError("checkpoint has no curriculum state (made without train_gmt.curriculum)")
        runner.curriculum.load_state_dict(state["curriculum"])
    if getattr(runner, "expansion", None) is not None and stage_two:
        if "expansion" not in state:
            raise ValueError("checkpoint has no expert-addition state (made without post_training.expert_addition)")
        runner.expansion.load_state_dict(state["expansion"])
    if "cuda_rng" in state:
        torch.cuda.set_rng_state(state["cuda_rng"], torch.device(runner.device))


def chunks(start: int, total: int, save_interval: int) -> list[tuple[int, int]]:
    """(first, count) of the ``learn`` calls from iteration ``start`` to ``total - 1``: each ends on an
    iteration rsl-rl checkpoints (a multiple of ``save_interval``) or on the last one."""
    out, it = [], start
    while it < total:
        end = min(-(-it // save_interval) * save_interval, total - 1)
        out.append((it, end - it + 1))
        it = end + 1
    return out


def checkpoints(out_dir: str | Path) -> list[tuple[int, Path]]:
    """(iteration, path) of every rsl-rl ``model_<it>.pt`` in ``out_dir``, newest first."""
    d = Path(out_dir)
    found = [(int(m.group(1)), p) for p in d.glob("model_*.pt") if (m := _CKPT.match(p.name))] if d.is_dir() else []
    return sorted(found, reverse=True)


def latest_checkpoint(out_dir: str | Path) -> tuple[Path, int] | None:
    """(path, iteration) of the highest ``model_<it>.pt`` in ``out_dir``, or None."""
    found = checkpoints(out_dir)
    return (found[0][1], found[0][0]) if found else None


def clips_digest(clips: list[MotionClip]) -> str:
    """Content hash of the training clips (ids, frame rates and motion arrays)."""
    return content_digest(*(x for c in clips for x in (c.clip_id, repr(c.fps), c.root_pos, c.root_quat, c.dof_pos)))


def run_signature(cfg: GMTTrainConfig, gmt_cfg: GMTConfig, dr_cfg: DomainRandConfig, clip_ids: list[str],
                  stage_one: bool = False) -> str:
    """Hash of everything that shapes a training run except its length (``iterations``) and logging.

    ``save_interval`` is part of it: episodes restart and the termination curriculum steps at checkpoint
    intervals, so a run resumed with another interval would not equal an uninterrupted one. With
    ``stage_one``, the hash of what shapes the run **before** Stage II: everything but ``post_training``
    (Stage I never reads it: the expert-addition record starts untouched and the per-expert step sizes are all
    1 until Stage II), so a Stage I checkpoint serves every Stage II setting (:func:`resume_point`).
    """
    skip = {"iterations", "quiet", "eval_steps", "eval_envs", "nthread", "update_threads"}
    if stage_one:
        skip.add("post_training")
    train = {k: v for k, v in asdict(cfg).items() if k not in skip}
    return config_signature(train, asdict(gmt_cfg), asdict(dr_cfg), clip_ids, {"resume_format": RESUME_FORMAT})


def set_aside(ckpt_dir: Path, files: list[Path], folder: str) -> Path | None:
    """Move ``files`` into ``ckpt_dir/folder`` (never deleted: the user decides); returns the folder."""
    if not files:
        return None
    dest = ckpt_dir / folder
    dest.mkdir(parents=True, exist_ok=True)
    for f in files:
        os.replace(f, dest / f.name)
    return dest


def resume_point(ckpt_dir: Path, signature: str, tidy: bool = True, stage_one: str | None = None,
                  stage_two_from: int | None = None, iterations: int | None = None
                  ) -> tuple[dict[str, Any], int] | None:
    """(state, iteration) of the newest readable checkpoint of this signature, or None.

    With ``iterations`` (the run's budget), only checkpoints of the first ``iterations`` iterations serve
    (``model_<it>.pt`` with ``it < iterations``): a budget lowered after a longer run resumes from the last
    checkpoint inside it and ends exactly as a run of that length would. With ``tidy``, the later checkpoints
    are moved to ``past-budget-<iterations>/`` (kept: raising the budget again retrains the same iterations).

    A checkpoint of other settings still serves when only the Stage II settings differ: its run's
    ``stage_one`` signature equals this one's and it was made before either run's Stage II began
    (``stage_two_from``: ``post_training.start_iteration``, None for a run without Stage II). Only a run with a
    Stage II records its ``stage_one`` signature (a run without one writes the same ``signature.json`` as
    before Stage II existed, so its DVC outputs keep their hashes). With ``tidy``
    (rank 0), the checkpoints that do not serve are moved to ``superseded-<their signature>/`` (kept, never
    deleted), and unreadable ones to ``unreadable/``, each with a warning naming the files; the other ranks of a
    ``torchrun`` job only read.
    """
    sig_file = ckpt_dir / "signature.json"
    saved = json.loads(sig_file.read_text()) if sig_file.is_file() else {}
    old = saved.get("signature")
    if old != signature and not tidy:
        return None
    if old != signature:
        serves = stage_one is not None and saved.get("stage_one") == stage_one
        until = min(math.inf if v is None else v for v in (saved.get("stage_two_from"), stage_two_from))
        stale = [f for it, f in checkpoints(ckpt_dir) if not (serves and it < until)]
        moved = set_aside(ckpt_dir, stale, f"superseded-{str(old)[:12]}")
        if moved is not None:
            log.warning("train_gmt: checkpoints of other settings moved to %s (kept; delete them yourself)", moved)
        record = {"signature": signature}
        if stage_two_from is not None:  # a run with a Stage II: its Stage I checkpoints may serve other Stage II settings
            record.update(stage_one=stage_one, stage_two_from=stage_two_from)
        write_json(sig_file, record)
        if not serves:
            return None
    found = checkpoints(ckpt_dir)
    if iterations is not None:
        past = [f for it, f in found if it >= iterations]
        if tidy and (moved := set_aside(ckpt_dir, past, f"past-budget-{iterations}")) is not None:
            log.warning("train_gmt: checkpoints past train_gmt.iterations=%d moved to %s (kept)", iterations, moved)
        found = [(it, f) for it, f in found if it < iterations]
    for it, f in found:
        try:
            state = torch.load(f, map_location="cpu", weights_only=True)
            if "run" not in (state.get("infos") or {}):
                raise ValueError("no run state")
            return state, it
        except Exception as e:
            if not tidy:
                continue
            dest = set_aside(ckpt_dir, [f], "unreadable")
            log.warning("train_gmt: %s is unreadable (%s: %s); moved to %s, trying the previous one",
                        f, type(e).__name__, e, dest)
    return None


def continue_from(stage_one_dir: str | Path, out_dir: str | Path, iteration: int,
                  live: tuple[str | Path, str | Path] | None = None) -> bool:
    """Seed ``out_dir/checkpoints`` with Stage I's last checkpoint (``model_<iteration>.pt`` of
    ``stage_one_dir/checkpoints``) and its ``signature.json``, so that :func:`train_gmt` on ``out_dir`` resumes
    with Stage II (paper, Methods: global soft post-training after the curriculum).

    ``out_dir/checkpoints/stage_one.json`` records which Stage I checkpoint (by content digest) the folder
    descends from: while it is the same, the folder is kept (a killed Stage II resumes from its own last
    checkpoint); otherwise its checkpoints are set aside (``superseded-stage-one-<digest>/``, never deleted), the
    Stage I checkpoint is copied in and, with ``live`` = (Stage I's dvclive folder, this run's), the curves too,
    so the Stage II curves continue Stage I's. Returns whether the folder was seeded afresh. Raises
    :class:`FileNotFoundError` when Stage I has not reached ``iteration``.
    """
    src, dst = Path(stage_one_dir) / "checkpoints", Path(out_dir) / "checkpoints"
    last = latest_checkpoint(src)
    if last is None or last[1] != iteration or not (src / "signature.json").is_file():
        at = "no checkpoint" if last is None else f"its last checkpoint is model_{last[1]}.pt"
        raise FileNotFoundError(f"{src}: Stage I must end with model_{iteration}.pt ({at}): run Stage I first")
    path = last[0]
    lineage = {"checkpoint": path.name, "digest": content_digest(path),
               "signature": json.loads((src / "signature.json").read_text())}
    record = dst / "stage_one.json"
    if record.is_file() and json.loads(record.read_text()) == lineage:
        return False
    dst.mkdir(parents=True, exist_ok=True)
    old = json.loads(record.read_text()).get("digest", "") if record.is_file() else "none"
    moved = set_aside(dst, [f for _, f in checkpoints(dst)], f"superseded-stage-one-{old[:12]}")
    if moved is not None:
        log.warning("train_gmt: checkpoints of another Stage I moved to %s (kept; delete them yourself)", moved)
    for f in (path, src / "signature.json"):
        with atomic_path(dst / f.name) as tmp:
            shutil.copyfile(f, tmp)
    if live is not None and Path(live[0]).is_dir():  # the whole folder replaced at once
        with atomic_path(live[1]) as tmp:
            shutil.copytree(live[0], tmp)
    write_json(record, lineage)
    return True
