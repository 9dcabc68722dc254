"""Stage ``evaluate``: can the robot execute what the model generated? The final report of the pipeline.

**Protocol.** Test pairs: every captioned test clip (its first whole-clip caption, its difficulty level),
length L = min(clip duration, ``seconds``). Trackers: the trained GMT (``train_gmt``) and the fine-tuned
one (``finetune_gmt``). Rows of the **execution table** (all tracked deterministically in MuJoCo, no domain
randomization):

* **GT clips** — the test clip's first L seconds, tracked from its first frame (reference state init);
* **Ours w/o prefix guidance** — one motion of L seconds generated in one shot from the caption, made
  trackable like the loop's references (low-pass, :func:`~phygile.finetune.horizon.condition_reference`)
  and tracked once from its first frame;
* **Ours** — the receding-horizon generate–simulate–select loop (:func:`~phygile.finetune.horizon.perform`)
  with the trained tracker (generator frozen);
* **Ours [Fine-tuned]** — the same loop with the fine-tuned tracker;
* with a fine-tuned generator (stage ``finetune_gen``, :mod:`phygile.finetune.generator`): its one-shot motion
  (**w/o prefix guidance**) and the loop (**Ours [Fine-tuned + generator]**), both with the fine-tuned tracker.

A motion counts as **executed** when it was tracked to its requested end without a failure termination
(the paper's: pelvis z, anchor gravity, end-effector z) and with mean MPJPE ≤ ``perform.tolerance_m``; for
the loop rows that is "every segment accepted". Reported per row and per difficulty level: executed share,
executed seconds (mean), MPJPE (m, mean over what was executed), candidates simulated per prompt.

**Generation table** (the paper's, with the *Ours [Fine-tuned]* row): the evaluator's FID, R@1/2/3, MM-Dist,
Diversity and the physical metrics (penetration, floating, skating from FK) on the same test pairs, one seed:
GT (the test windows), GT clips (executed): the test windows as the fine-tuned tracker executed them (what
tracking alone does to every column, the reference for the executed rows), Ours (one-shot generation, the
motion ``phygile generate --raw`` gives), and Ours [Fine-tuned] — the motion the fine-tuned tracker *executed* in the loop, resampled to the generator's rate
(for a prompt that failed, what was executed before the failure); with a fine-tuned generator also its one-shot
motion and what the loop with it executed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from phygile.core.params import bounded, from_params
from phygile.core.progress import progress
from phygile.core.stats import percent_interval, wilson_interval
from phygile.data.ingest import resample
from phygile.data.motion import MotionClip, read_motions
from phygile.eval.evaluator import Evaluator
from phygile.eval.generation import load_test_pairs
from phygile.eval.metrics import PHYSICAL_COLUMNS, TEXT_COLUMNS, diversity, fid, mm_dist, physical_metrics, r_precision
from phygile.eval.representation import representation_from_clip, representation_from_features
from phygile.features.inverse import features_to_motion
from phygile.finetune.execute import Execution, Tracker
from phygile.finetune.horizon import Performance, PerformConfig, condition_reference, perform
from phygile.gen.inference import TextToMotion
from phygile.gmt.config import GMTConfig
from phygile.robot.g1 import G1

ROWS = ("gt", "no_prefix", "ours", "ours_ft")
LABELS = {"gt": "GT clips", "no_prefix": "Ours w/o prefix guidance", "ours": "Ours",
          "ours_ft": "Ours [Fine-tuned]"}


@dataclass
class EvaluateConfig:
    """``params.yaml: evaluate``."""

    seconds: float = bounded(3.0, gt=0)  # cap on the length of every test pair
    max_pairs: int | None = bounded(None, ge=1)  # first N test pairs (None: all)
    min_frames: int = bounded(16, ge=2)
    r_batch: int = bounded(32, ge=2)
    diversity_pairs: int = bounded(300, ge=1)
    mcap_prompts: int = bounded(4, ge=0)  # loop rollouts written to MCAP per tracker
    seed: int = 0
    threads: int = bounded(2, ge=1)

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> EvaluateConfig:
        return from_params(cls, p, "evaluate")


@dataclass
class Pair:
    clip_id: str
    text: str
    level: str
    seconds: float


def test_pairs(cfg: EvaluateConfig, features_dir: Path, motions: Path, difficulty: Path) -> tuple[list[Pair],
                                                                                                   list[MotionClip]]:
    """The test pairs and their GT clips (see the module docstring)."""
    pairs = load_test_pairs(features_dir, motions, cfg.min_frames)
    if cfg.max_pairs is not None:
        pairs = pairs[: cfg.max_pairs]
    clips = {c.clip_id: c for c in read_motions(motions, [p.clip_id for p in pairs])}
    level = pd.read_parquet(difficulty, columns=["clip_id", "level"]).set_index("clip_id")["level"]
    out, gt = [], []
    for p in pairs:
        c = clips[p.clip_id]
        secs = min(cfg.seconds, c.duration)
        out.append(Pair(p.clip_id, p.captions[0], str(int(level[p.clip_id])) if p.clip_id in level.index else "–",
                        secs))
        gt.append(c.slice_frames(0, round(secs * c.fps) + 1, c.clip_id, list(c.captions)))
    return out, gt


def _executed(run: Execution, tol: float) -> bool:
    return run.success and run.mpjpe <= tol


def one_shot(gen: TextToMotion, robot: G1, pairs: list[Pair], cfg: PerformConfig, seed: int) -> tuple[
        list[np.ndarray], list[MotionClip]]:
    """Generated features of each pair in one shot, and their trackable reference clips (world = canonical)."""
    lengths = [round(p.seconds * gen.fps) + 1 for p in pairs]
    feats = gen.generate([p.text for p in pairs], lengths, negative=cfg.negative, guidance=cfg.guidance,
                         steps=cfg.steps, seed=seed)
    clips = []
    for p, f in zip(pairs, feats, strict=True):
        pos, quat, dof = features_to_motion(robot, f, gen.fps, clamp=True)
        q = np.concatenate([pos, quat, dof], axis=1)
        q = condition_reference(q, q[0], 0, cfg.smooth_s * gen.fps, 0.0, robot)
        clips.append(MotionClip(p.clip_id, gen.fps, q[:, :3], q[:, 3:7], q[:, 7:], "phygile evaluate"))
    return feats, clips


def execution_row(pairs: list[Pair], executed: list[bool], seconds: list[float], mpjpe: list[float],
                  tries: list[float] | None = None) -> dict[str, Any]:
    """Aggregates overall and per level of one execution-table row (the executed count, its rate and the rate's
    Wilson 95 % interval over the pairs)."""
    def agg(idx: list[int]) -> dict[str, Any]:
        done = sum(bool(executed[i]) for i in idx)
        return {"pairs": len(idx), "executed": done / len(idx), "executed_count": done,
                "executed_ci95": list(wilson_interval(done, len(idx))),
                "executed_s": float(np.mean([seconds[i] for i in idx])),
                "mpjpe_m": float(np.mean([mpjpe[i] for i in idx])),
                **({"tries": float(np.mean([tries[i] for i in idx]))} if tries is not None else {})}

    levels = sorted({p.level for p in pairs}, key=lambda v: (not v.isdigit(), int(v) if v.isdigit() else 0))
    return {"overall": agg(list(range(len(pairs)))),
            "per_level": {lv: agg([i for i, p in enumerate(pairs) if p.level == lv]) for lv in levels}}


def _runs_row(pairs: list[Pair], runs: list[Execution], tol: float) -> dict[str, Any]:
    """The execution-table row of references tracked once (GT clips, one-shot motion)."""
    return execution_row(pairs, [_executed(r, tol) for r in runs], [r.steps / r.fps for r in runs],
                         [r.mpjpe for r in runs])


def _loop_row(pairs: list[Pair], res: list[Performance]) -> dict[str, Any]:
    """The execution-table row of the generate–simulate–select loop."""
    return execution_row(pairs, [p.success for p in res], [p.generated_executed_s for p in res],
                         [p.mpjpe for p in res], [float(p.tries) for p in res])


def _gen_row(robot: G1, ev: Evaluator, reps: list[np.ndarray], qpos: list[np.ndarray], texts: list[str],
             ref: np.ndarray, fps: float, cfg: EvaluateConfig) -> dict[str, float]:
    rng = np.random.default_rng([cfg.seed, 1])
    m, t = ev.embed_motion(reps), ev.embed_text(texts)
    rp = r_precision(t, m, batch=min(cfg.r_batch, len(reps)), rng=rng)
    phys = physical_metrics(robot, qpos, fps)
    return {"fid": fid(ref, m), **{f"r_precision_{k}": v for k, v in rp.items()}, "mm_dist": mm_dist(t, m),
            "diversity": diversity(m, n_pairs=cfg.diversity_pairs, rng=rng),
            **{k: v for k, v in phys.items() if k != "num_clips"}}


def evaluate(cfg: EvaluateConfig, perform_cfg: PerformConfig, gmt_cfg: GMTConfig, robot: G1, evaluator: Path,
             generator: Path, trackers: dict[str, Path], features_dir: Path, motions: Path, difficulty: Path,
             progress_bar: bool = True, finetuned_generator: Path | None = None
             ) -> tuple[dict[str, Any], dict[str, list[Performance]]]:
    """The execution and generation tables (see the module docstring); ``trackers``: ``trained`` and
    ``finetuned`` policy files. Returns (result, the loop's performances per tracker — and ``finetuned_generator``
    for the loop with the fine-tuned generator —, for rollouts)."""
    torch.set_num_threads(cfg.threads)
    pairs, gt_clips = test_pairs(cfg, features_dir, motions, difficulty)
    gen = TextToMotion(generator)
    tol = perform_cfg.tolerance_m
    trk = {name: Tracker(robot, path, gmt_cfg, nthread=perform_cfg.nthread) for name, path in trackers.items()}
    texts, secs = [p.text for p in pairs], [p.seconds for p in pairs]
    bar = progress(desc="evaluate", total=2 + 2 * len(trk) + 2 * (finetuned_generator is not None), unit="part",
                   disable=not progress_bar)
    feats, shots = one_shot(gen, robot, pairs, perform_cfg, cfg.seed)
    bar.update(1)
    execution: dict[str, dict[str, Any]] = {}
    performances: dict[str, list[Performance]] = {}
    gt_runs: dict[str, list[Execution]] = {}
    for name, tr in trk.items():
        gt_runs[name] = tr.execute(gt_clips)
        execution[f"gt/{name}"] = _runs_row(pairs, gt_runs[name], tol)
        execution[f"no_prefix/{name}"] = _runs_row(pairs, tr.execute(shots), tol)
        bar.update(1)
        performances[name] = perform(gen, tr, texts, secs, perform_cfg)
        execution["ours" if name == "trained" else "ours_ft"] = _loop_row(pairs, performances[name])
        bar.update(1)
    ft = "finetuned" if "finetuned" in performances else next(iter(performances))
    one_shots = {"ours": feats}
    if finetuned_generator is not None:
        gen_ft = TextToMotion(finetuned_generator)
        one_shots["ours_gft"], shots_gft = one_shot(gen_ft, robot, pairs, perform_cfg, cfg.seed)
        execution["no_prefix_gft/finetuned"] = _runs_row(pairs, trk[ft].execute(shots_gft), tol)
        bar.update(1)
        performances["finetuned_generator"] = perform(gen_ft, trk[ft], texts, secs, perform_cfg)
        execution["ours_gft"] = _loop_row(pairs, performances["finetuned_generator"])
        bar.update(1)
    # generation table on the same pairs
    ev = Evaluator.load(evaluator)
    fps = gen.fps
    gt30 = [resample(c, fps) for c in gt_clips]
    gt_reps = [representation_from_clip(c) for c in gt30]
    ref = ev.embed_motion(gt_reps)
    generation = {"gt": _gen_row(robot, ev, gt_reps, [c.qpos for c in gt30], texts, ref, fps, cfg)}
    gt_exec30 = [resample(_executed_clip(r), fps) for r in gt_runs[ft]]  # the evaluator's view of tracking itself
    generation["gt_executed"] = _gen_row(robot, ev, [representation_from_clip(c) for c in gt_exec30],
                                         [c.qpos for c in gt_exec30], texts, ref, fps, cfg)
    for row, fs in one_shots.items():  # one-shot, raw features inverse
        reps = [representation_from_features(robot, f, fps, clamp=True) for f in fs]
        generation[row] = _gen_row(robot, ev, reps, [np.asarray(r, np.float64) for r in reps], texts, ref, fps, cfg)
    for row, runs in (("ours_ft", performances[ft]), ("ours_gft_executed", performances.get("finetuned_generator"))):
        if runs is not None:  # what the loop executed, after the standing start
            executed30 = [resample(_after_start(p), fps) for p in runs]
            generation[row] = _gen_row(robot, ev, [representation_from_clip(c) for c in executed30],
                                       [c.qpos for c in executed30], texts, ref, fps, cfg)
    bar.update(1)
    bar.close()
    result = {"protocol": {"pairs": len(pairs), "seconds_cap": cfg.seconds, "tolerance_m": tol,
                           "perform": perform_cfg.__dict__, "trackers": {k: str(v) for k, v in trackers.items()},
                           "generator": str(generator), "fps": fps,
                           **({"finetuned_generator": str(finetuned_generator)} if finetuned_generator else {})},
              "execution": execution, "generation": generation,
              "pairs": [{**p.__dict__, **{f"{n}_success": performances[n][i].success for n in performances}}
                        for i, p in enumerate(pairs)]}
    return result, performances


def _executed_clip(run: Execution) -> MotionClip:
    """What the tracker executed of a reference (≥ 2 frames: a run that fell at once keeps its start)."""
    if run.steps >= 1:
        return run.clip("executed")
    q = np.repeat(run.qpos[:1], 2, axis=0)
    return MotionClip("executed", run.fps, q[:, :3], q[:, 3:7], q[:, 7:], "phygile execute")


def _after_start(p: Performance) -> MotionClip:
    """The executed motion after the standing start (what was generated and executed); ≥ 2 frames."""
    start = p.executions[0].steps if p.executions else 0
    e = p.executed
    a = min(start, e.num_frames - 2)
    return e.slice_frames(a, e.num_frames, e.clip_id, list(e.captions))


EXEC_LABELS = {"gt/trained": "GT clips (trained GMT)", "gt/finetuned": "GT clips (fine-tuned GMT)",
               "no_prefix/trained": "Ours w/o prefix guidance (trained GMT)",
               "no_prefix/finetuned": "Ours w/o prefix guidance (fine-tuned GMT)",
               "ours": "Ours (trained GMT)", "ours_ft": "Ours [Fine-tuned] (fine-tuned GMT)",
               "no_prefix_gft/finetuned": "Fine-tuned generator w/o prefix guidance (fine-tuned GMT)",
               "ours_gft": "Ours [Fine-tuned + generator] (fine-tuned GMT)"}
GEN_COLUMNS = (*TEXT_COLUMNS, *PHYSICAL_COLUMNS)
GEN_LABELS = {"gt": "GT (test windows)", "gt_executed": "GT clips (executed by the fine-tuned GMT)", "ours": "Ours",
              "ours_ft": "Ours [Fine-tuned] (executed)",
              "ours_gft": "Fine-tuned generator (one-shot)",
              "ours_gft_executed": "Ours [Fine-tuned + generator] (executed)"}


def markdown_report(result: dict[str, Any], tracking_md: str | None = None) -> str:
    """``metrics/report.md``: execution table (overall and per level), generation table, tracking table."""
    p = result["protocol"]
    ex = result["execution"]
    levels = sorted({lv for r in ex.values() for lv in r["per_level"]},
                    key=lambda v: (not v.isdigit(), int(v) if v.isdigit() else 0))
    lines = ["# PhyGile report (test split)", "",
             "## Execution: can the robot execute what the model generated?", "",
             f"{p['pairs']} test captions (one per captioned test clip), each at the length of its clip capped at "
             f"{p['seconds_cap']:g} s. *Executed*: tracked to the end without a failure termination and with MPJPE "
             f"≤ {p['tolerance_m']} m (loop rows: every segment accepted). Loop: {p['perform']['segment_s']:g} s "
             f"segments, {p['perform']['candidates']} candidates × ≤ {p['perform']['max_tries']} rounds per segment.",
             "", "| Method | Executed (%, 95 % CI) ↑ | Executed (s) ↑ | MPJPE (mm) ↓ | Candidates / prompt | "
             + " | ".join(f"L{lv} (%)" for lv in levels) + " |",
             "|" + "---|" * (5 + len(levels))]
    for key, label in EXEC_LABELS.items():
        if key not in ex:
            continue
        o = ex[key]["overall"]
        cells = [f"{100 * ex[key]['per_level'][lv]['executed']:.0f}" if lv in ex[key]["per_level"] else "–"
                 for lv in levels]
        tries = f"{o['tries']:.1f}" if "tries" in o else "–"
        lines.append(f"| {label} | {percent_interval(o['executed_count'], o['pairs'])} | {o['executed_s']:.2f} | "
                     f"{1000 * o['mpjpe_m']:.0f} | {tries} | " + " | ".join(cells) + " |")
    counts = {lv: next(r["per_level"][lv]["pairs"] for r in ex.values() if lv in r["per_level"]) for lv in levels}
    lines += ["", "In brackets: the Wilson 95 % interval of the executed share over the prompts (one seed). Pairs per "
              "level: " + ", ".join(f"L{lv}: {n}" for lv, n in counts.items()) + ".", "",
              "## Generation (the paper's table, with the fine-tuned row)", "",
              "| Method | " + " | ".join(c for _, c in GEN_COLUMNS) + " |", "|" + "---|" * (len(GEN_COLUMNS) + 1)]
    for key, label in GEN_LABELS.items():
        row = result["generation"].get(key)
        if row is not None:
            lines.append(f"| {label} | " + " | ".join(f"{row[k]:.3f}" for k, _ in GEN_COLUMNS) + " |")
    lines += ["", "GT clips (executed): the test windows as the fine-tuned tracker executed them from their first frame "
              "(for a clip it fell on, what was executed before the fall): what tracking alone does to every column, "
              "the reference for the executed rows below. "
              "Ours: one-shot generation, raw features inverse (no floor alignment). Ours [Fine-tuned]: the motion "
              "the fine-tuned tracker executed in the generate–simulate–select loop (after the standing start; for a "
              "prompt that failed, what was executed before the failure). Fine-tuned generator: the generator after "
              "`finetune_gen` (fine-tuned on the motions the fine-tuned tracker executed; an extension of the paper), "
              "one-shot and raw like Ours; Ours [Fine-tuned + generator]: the loop with it and the fine-tuned tracker. "
              "One generation seed.", ""]
    if tracking_md:
        lines += ["## Tracking (test clips, eval_tracking protocol)", "", tracking_md.strip(), ""]
    return "\n".join(lines) + "\n"


def plot_rows(result: dict[str, Any]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Rows of the two ``dvc plots`` CSVs: executed share per level and row; physics before / after."""
    per_level = [{"level": lv, "method": EXEC_LABELS[k], "executed": v["executed"]}
                 for k, r in result["execution"].items() if k in EXEC_LABELS for lv, v in r["per_level"].items()]
    physics = [{"method": GEN_LABELS[k], "metric": m, "value": result["generation"][k][m]}
               for k in GEN_LABELS if k in result["generation"] for m in ("skating_ratio", "penetration_mm")]
    return per_level, physics
