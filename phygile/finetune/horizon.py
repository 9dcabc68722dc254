"""Receding-horizon generate–simulate–select (paper, Methods "Physics-Prefix-Guided Motion Generation Fine-tuning").

For each prompt, starting from an executable prefix (the robot standing, executed by the tracker for
``stand_s``, or a given executed start):

1. **Prefix** x^prefix: the last ``prefix_s`` of the *executed* motion (what the simulated robot did),
   resampled to the generator's rate on a grid that ends at the current instant, as 262-D features
   (:func:`phygile.features.extract.extract_features`), canonical at the window's first frame.
2. **Generate** ``candidates`` continuations of ``segment_s`` (paper: 1 s) conditioned on the text and the
   prefix, inpainted as known frames (paper eq. x_{1:T} ~ p_θ(x | x^prefix, x^target)); the last segment
   also clamps a terminal target frame (``terminal: stand``: the standing pose).
3. **Simulate**: each window's motion is recovered by the features inverse, put back in the world at the
   executed prefix's first frame (heading and xy), low-pass filtered and joined without a step to the robot's
   current state (:func:`condition_reference`), and its continuation — from the junction frame on — is tracked by the GMT from the robot's current simulator state (:meth:`~phygile.finetune.execute.Tracker.execute`).
   Continuing from the saved state equals simulating the concatenated window end to end (the policy is
   deterministic and has no memory beyond its last action, which is restored).
4. **Select**: candidates that fell (a termination) or whose MPJPE exceeds ``tolerance_m`` are rejected; the
   lowest-MPJPE survivor is accepted, its executed continuation appended to the prefix. Candidates are
   generated and simulated ``lookahead_s`` past the segment, judged over the whole window, and only the
   segment is kept (receding horizon: a segment that ends in a state the robot cannot continue from is
   rejected before it is committed). With none, another
   round of candidates is drawn, at most ``max_tries`` rounds; then the prompt ends with a failure record
   (which segment, how many candidates, the best MPJPE and how many fell) — never an endless loop.

Prompts run batched: every round generates and simulates the candidates of all still-active prompts at once.
Output per prompt (:class:`Performance`): the executed motion (50 Hz, world), the accepted references, per-segment
records and the totals (success, MPJPE, tries).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from phygile.core.params import bounded, from_params
from phygile.core.rotations import quat_conj, quat_mul, quat_rotate, quat_slerp, quat_yaw, yaw_quat
from phygile.data.ingest import resample
from phygile.data.motion import Caption, MotionClip
from phygile.features.extract import FeatureConfig, extract_features
from phygile.features.inverse import features_to_motion
from phygile.finetune.execute import Execution, SimStart, Tracker
from phygile.gen.inference import TextToMotion
from phygile.robot.g1 import G1

TERMINALS = ("stand", "none")


@dataclass
class PerformConfig:
    """``params.yaml: perform`` — the generate–simulate–select loop (shared by the CLI, fine-tuning, evaluate)."""

    segment_s: float = bounded(1.0, gt=0)  # length of each generated continuation (paper: 1 s)
    lookahead_s: float = bounded(0.5, ge=0)  # generated and simulated past the segment, not kept (receding horizon)
    prefix_s: float = bounded(0.5, gt=0)  # executed motion fed back as the inpainted prefix
    stand_s: float = bounded(0.5, gt=0)  # the standing start, executed by the tracker before the first segment
    candidates: int = bounded(4, ge=1)  # continuations generated and simulated together per round
    max_tries: int = bounded(3, ge=1)  # rounds per segment before the prompt ends as failed
    tolerance_m: float = bounded(0.15, gt=0)  # MPJPE (m) above which a continuation is rejected
    smooth_s: float = bounded(0.067, ge=0)  # Gaussian low-pass (σ, s) of the recovered reference (0: off)
    blend_s: float = bounded(0.2, ge=0)  # the junction offset to the executed state fades out over this time
    terminal: str = bounded("stand", choices=TERMINALS)  # known target frame of the last segment
    guidance: float = bounded(2.5, ge=0)
    steps: int = bounded(10, ge=1)  # DDIM steps
    negative: str | None = None  # negative prompt
    seed: int = 0
    nthread: int = bounded(0, ge=0)  # MuJoCo batch threads (0: all CPUs)

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> PerformConfig:
        cfg = from_params(cls, p, "perform")
        if cfg.stand_s + 1e-9 < cfg.prefix_s:
            from phygile.core.params import ParamsError

            raise ParamsError(f"params perform.stand_s: {cfg.stand_s} must be >= perform.prefix_s ({cfg.prefix_s})")
        return cfg


@dataclass
class Segment:
    """One receding-horizon step of a prompt."""

    index: int
    tries: int  # candidates simulated for this segment
    accepted: bool
    mpjpe: float  # of the accepted candidate, else of the best rejected one (m)
    fell: int  # candidates that ended in a termination
    seconds: float


@dataclass
class Performance:
    """The result of :func:`perform` for one prompt."""

    text: str
    seconds: float  # requested length (after the standing start)
    executed: MotionClip  # 50 Hz, world frame: standing start + every accepted continuation
    reference: MotionClip  # the references the tracker was given (standing start + accepted continuations)
    segments: list[Segment] = field(default_factory=list)
    failure: str = ""  # empty on success
    executions: list[Execution] = field(default_factory=list)  # standing start, then each accepted segment
    rejected: MotionClip | None = None  # the failed segment's best candidate reference (50 Hz, junction first)

    def training_reference(self) -> MotionClip:
        """The references of this prompt for tracker fine-tuning: the accepted ones, then the rejected segment's
        best candidate (what the tracker could not yet execute)."""
        if self.rejected is None:
            return self.reference
        r, x = self.reference, self.rejected
        cat = lambda a, b: np.concatenate([a, b[1:]])  # noqa: E731
        return MotionClip("training", r.fps, cat(r.root_pos, x.root_pos), cat(r.root_quat, x.root_quat),
                          cat(r.dof_pos, x.dof_pos), r.source, r.captions)

    @property
    def success(self) -> bool:
        return not self.failure

    @property
    def generated_executed_s(self) -> float:
        """Seconds of generated motion executed (after the standing start or the given start)."""
        return sum(e.steps for e in self.executions[1:]) / self.executed.fps

    @property
    def tries(self) -> int:
        return sum(s.tries for s in self.segments)

    @property
    def mpjpe(self) -> float:
        """Step-weighted MPJPE (m) of everything executed after the standing start."""
        steps = [e.mpjpe_steps for e in self.executions[1:]]
        return float(np.concatenate(steps).mean()) if steps and sum(map(len, steps)) else 0.0

    def record(self) -> dict[str, Any]:
        return {"text": self.text, "success": self.success, "failure": self.failure, "seconds": self.seconds,
                "executed_s": (self.executed.num_frames - 1) / self.executed.fps,  # the standing start included
                "generated_executed_s": self.generated_executed_s, "mpjpe_m": self.mpjpe,
                "tries": self.tries, "segments": [s.__dict__ for s in self.segments]}


def _qpos_clip(qpos: np.ndarray, fps: float, clip_id: str = "w") -> MotionClip:
    return MotionClip(clip_id, fps, qpos[:, :3], qpos[:, 3:7], qpos[:, 7:], source="phygile")


def tail_window(qpos: np.ndarray, fps: float, out_fps: float, frames: int) -> np.ndarray:
    """The last ``frames`` frames at ``out_fps`` of a qpos track at ``fps``, on a grid that ends exactly at its
    last sample (resampled backwards in time: the reversed track's grid starts at 0)."""
    need = min(len(qpos), int(np.ceil((frames - 1) * fps / out_fps)) + 2)
    rev = _qpos_clip(qpos[::-1][:need].copy(), fps)
    back = resample(rev, out_fps)
    q = np.concatenate([back.root_pos, back.root_quat, back.dof_pos], axis=1)[:frames][::-1]
    if len(q) < frames:
        raise ValueError(f"executed motion of {len(qpos)} frames is shorter than a {frames}-frame prefix")
    return np.ascontiguousarray(q)


def to_world(root_pos: np.ndarray, root_quat: np.ndarray, anchor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Canonical motion (frame 0 at the origin, heading 0) → world, frame 0 at the anchor qpos's xy and heading."""
    q = yaw_quat(quat_yaw(anchor[3:7]))
    pos = quat_rotate(np.broadcast_to(q, root_quat.shape), root_pos)
    pos[:, :2] += anchor[:2]
    quat = quat_mul(np.broadcast_to(q, root_quat.shape), root_quat)
    return pos, quat / np.linalg.norm(quat, axis=-1, keepdims=True)


def condition_reference(q: np.ndarray, now: np.ndarray, junction: int, sigma: float, blend: float,
                        robot: G1) -> np.ndarray:
    """The trackable reference of a generated window (qpos (T, 36), world): low-pass filtered (Gaussian, σ =
    ``sigma`` frames; generated joint angles carry frame-to-frame jitter a PD loop cannot follow), cut at the
    ``junction`` frame, and offset so it starts exactly at the robot's current qpos ``now`` — the offset fading
    linearly to 0 over ``blend`` frames (no step at the junction). Joint angles stay within their limits."""
    from scipy.ndimage import gaussian_filter1d

    q = np.array(q, dtype=np.float64)
    if sigma > 0 and len(q) > 1:
        q = gaussian_filter1d(q, sigma, axis=0, mode="nearest")
    q = q[junction:]
    q[:, 3:7] /= np.linalg.norm(q[:, 3:7], axis=1, keepdims=True)
    n = len(q)
    w = np.clip(1.0 - np.arange(n) / blend, 0.0, 1.0)[:, None] if blend > 0 else (np.arange(n) == 0)[:, None] * 1.0
    delta = np.asarray(now, dtype=np.float64) - q[0]
    q[:, :3] += w * delta[:3]
    q[:, 7:] += w * delta[7:]
    q0 = q[0, 3:7]
    dq = quat_mul(now[3:7], quat_conj(q0))  # rotation taking the reference's first orientation to the robot's
    for i in np.flatnonzero(w[:, 0] > 0):
        q[i, 3:7] = quat_mul(quat_slerp(np.array([1.0, 0, 0, 0]), dq, float(w[i, 0])), q[i, 3:7])
    lo, hi = robot.model.jnt_range[1:, 0], robot.model.jnt_range[1:, 1]
    q[:, 7:] = np.clip(q[:, 7:], lo, hi)
    return q


@dataclass
class _Prompt:
    text: str
    seconds: float
    history: list[np.ndarray]  # executed qpos chunks (50 Hz), first = standing start
    refs: list[np.ndarray]
    state: SimStart
    executions: list[Execution]
    segments: list[Segment] = field(default_factory=list)
    steps_left: int = 0  # control steps still to execute
    done_s: float = 0.0
    tries: int = 0  # rounds used on the current segment
    best: tuple[float, int] = (np.inf, 0)  # best rejected MPJPE, falls on the current segment
    best_clip: MotionClip | None = None  # the reference of that best rejected candidate
    failure: str = ""
    finished: bool = False


def perform(gen: TextToMotion, tracker: Tracker, texts: Sequence[str], seconds: float | Sequence[float],
            cfg: PerformConfig, feature_cfg: FeatureConfig | None = None,
            starts: Sequence[Execution] | None = None) -> list[Performance]:
    """Generate–simulate–select every prompt to ``seconds`` (see the module docstring).

    ``starts``: an executed start per prompt (e.g. a clip prefix the tracker executed) instead of the standing one.
    """
    robot = tracker.robot
    fcfg = feature_cfg or FeatureConfig(fps=gen.fps)
    if abs(fcfg.fps - gen.fps) > 1e-9:
        raise ValueError(f"features fps {fcfg.fps} != generator fps {gen.fps}")
    secs = [float(seconds)] * len(texts) if isinstance(seconds, (int, float)) else [float(s) for s in seconds]
    if len(secs) != len(texts):
        raise ValueError(f"{len(secs)} lengths for {len(texts)} prompts")
    if starts is None:
        stand = tracker.execute([tracker.standing(cfg.stand_s)])[0]
        if not stand.success:
            raise RuntimeError(f"{tracker.path}: the tracker cannot hold the standing pose for {cfg.stand_s} s "
                               f"({stand.end}); train it longer (stage train_gmt)")
        starts = [stand] * len(texts)
    fps_exec = tracker.gmt_cfg.motion.fps
    prompts = [_Prompt(t, s, [st.qpos], [st.ref_qpos], st.end_state, [st], steps_left=max(1, round(s * fps_exec)))
               for t, s, st in zip(texts, secs, starts, strict=True)]
    p_frames = max(2, round(cfg.prefix_s * gen.fps) + 1)
    stand_feat = extract_features(robot, resample(tracker.standing(0.2), gen.fps), fcfg)[-1]
    round_no = 0
    while active := [p for p in prompts if not p.finished]:
        clips, meta, keep = _generate_round(gen, active, p_frames, stand_feat, cfg, fcfg, round_no, robot, fps_exec)
        starts_ = [active[k].state for k, _ in meta]
        runs = tracker.execute(clips, starts_, seed=cfg.seed + round_no)
        for k, p in enumerate(active):
            mine = [(r, clips[j]) for j, ((kk, _), r) in enumerate(zip(meta, runs, strict=True)) if kk == k]
            _select(p, mine, keep[k], cfg)
        round_no += 1
    fps = tracker.gmt_cfg.motion.fps
    out = []
    for p in prompts:
        q = np.concatenate([p.history[0], *[h[1:] for h in p.history[1:]]])
        r = np.concatenate([p.refs[0], *[h[1:] for h in p.refs[1:]]])
        cap = [Caption(p.text)]
        out.append(Performance(p.text, p.seconds, MotionClip("executed", fps, q[:, :3], q[:, 3:7], q[:, 7:],
                                                             "phygile perform", cap),
                               MotionClip("reference", fps, r[:, :3], r[:, 3:7], r[:, 7:], "phygile perform", cap),
                               p.segments, p.failure, p.executions,
                               None if p.best_clip is None or not p.failure else resample(p.best_clip, fps)))
    return out


def _generate_round(gen: TextToMotion, active: list[_Prompt], p_frames: int, stand_feat: np.ndarray,
                    cfg: PerformConfig, fcfg: FeatureConfig, round_no: int, robot: G1, fps_exec: float
                    ) -> tuple[list[MotionClip], list[tuple[int, int]], list[int]]:
    """Candidate continuations of every active prompt as world-frame reference clips (junction frame first)."""
    groups: dict[bool, list[int]] = {True: [], False: []}
    prefixes, anchors, ends, seg_frames, keep = [], [], [], [], []
    seg_steps = max(1, round(cfg.segment_s * fps_exec))
    for k, p in enumerate(active):
        hist = np.concatenate([p.history[0], *[h[1:] for h in p.history[1:]]])
        win = tail_window(hist, fps_exec, gen.fps, p_frames)
        anchors.append(win[0])
        ends.append(hist[-1])
        prefixes.append(extract_features(robot, _qpos_clip(win, gen.fps), fcfg))
        # the segment in control steps (≥ 1, so every accepted segment moves the prompt on); the generated window
        # covers it at the generator's rate, plus the look-ahead except on the final segment
        n = min(seg_steps, p.steps_left)
        last = p.steps_left <= seg_steps
        frames = int(np.ceil(n * gen.fps / fps_exec - 1e-9)) + (0 if last else round(cfg.lookahead_s * gen.fps))
        seg_frames.append(max(1, frames))
        keep.append(n)
        groups[cfg.terminal == "stand" and last].append(k)
    clips: list[MotionClip] = []
    meta: list[tuple[int, int]] = []
    for last, ks in groups.items():
        if not ks:
            continue
        texts = [active[k].text for k in ks for _ in range(cfg.candidates)]
        lengths = [p_frames + seg_frames[k] for k in ks for _ in range(cfg.candidates)]
        pre = np.stack([prefixes[k] for k in ks for _ in range(cfg.candidates)])
        kw: dict[str, Any] = {"target_frame": stand_feat} if last else {}
        feats = gen.generate(texts, lengths, negative=cfg.negative, guidance=cfg.guidance, steps=cfg.steps,
                             seed=cfg.seed * 100_003 + round_no * 2 + int(last), prefix=pre, **kw)
        for j, f in enumerate(feats):
            k = ks[j // cfg.candidates]
            pos, quat, dof = features_to_motion(robot, f, gen.fps, clamp=True)
            pos, quat = to_world(pos, quat, anchors[k])
            q = condition_reference(np.concatenate([pos, quat, dof], axis=1), ends[k], p_frames - 1,
                                    cfg.smooth_s * gen.fps, cfg.blend_s * gen.fps, robot)
            clips.append(_qpos_clip(q, gen.fps, f"r{round_no}p{k}c{j % cfg.candidates}"))
            meta.append((k, j % cfg.candidates))
    return clips, meta, keep


def _select(p: _Prompt, runs: list[tuple[Execution, MotionClip]], keep: int, cfg: PerformConfig) -> None:
    """Accept the best feasible candidate of a prompt's round (judged over its whole window, look-ahead included)
    and keep its first ``keep`` executed steps; or count the round and maybe end the prompt."""
    ok = [(r.mpjpe, i) for i, (r, _) in enumerate(runs) if r.success and r.mpjpe <= cfg.tolerance_m]
    fell = sum(not r.success for r, _ in runs)
    p.tries += 1
    if ok:
        _, i = min(ok)
        run = runs[i][0].truncate(keep)
        p.history.append(run.qpos)
        p.refs.append(run.ref_qpos)
        p.executions.append(run)
        p.state = run.end_state
        seg_s = run.steps / run.fps
        p.segments.append(Segment(len(p.segments), p.tries * len(runs), True, run.mpjpe,
                                  p.best[1] + fell, seg_s))
        p.done_s += seg_s
        p.steps_left -= run.steps
        p.tries, p.best, p.best_clip = 0, (np.inf, 0), None
        if run.steps == 0:  # cannot happen for a completed window of ≥ 1 step; never loop on it
            p.failure = f"segment {len(p.segments) - 1}: the accepted continuation executed no step"
        if p.steps_left <= 0 or run.steps == 0:
            p.finished = True
        return
    j = int(np.argmin([r.mpjpe if r.steps else np.inf for r, _ in runs]))
    if runs[j][0].mpjpe < p.best[0] and runs[j][0].steps:
        p.best_clip = runs[j][1]
    best = min([r.mpjpe for r, _ in runs if r.steps] + [p.best[0]])
    p.best = (best, p.best[1] + fell)
    if p.tries >= cfg.max_tries:
        n = p.tries * len(runs)
        p.segments.append(Segment(len(p.segments), n, False, float(best), p.best[1], 0.0))
        p.failure = (f"segment {len(p.segments) - 1} (t = {p.done_s:.2f} s): all {n} candidates rejected: "
                     f"{p.best[1]} of {n} fell, the others over the {cfg.tolerance_m} m MPJPE tolerance "
                     f"(lowest MPJPE {best:.3f} m)")
        p.finished = True
