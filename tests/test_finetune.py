"""The generate–simulate–select loop (phygile.finetune.horizon) and execution in MuJoCo (phygile.finetune.execute).

The loop's bookkeeping is tested with a stand-in generator (features of a real standing clip, so the inverse
and the world alignment run for real) and a stand-in tracker whose executions are scripted; execution itself
runs the real :class:`TrackingEnv` with a zero-action policy.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from phygile.core.rotations import quat_mul, yaw_quat
from phygile.data.ingest import resample
from phygile.features.extract import FeatureConfig, canonicalize, extract_features
from phygile.finetune.execute import Execution, SimStart, Tracker
from phygile.finetune.horizon import PerformConfig, condition_reference, perform, tail_window, to_world
from phygile.gmt.config import GMTConfig
from phygile.gmt.motion_lib import standing_clip


class FakeGen:
    """TextToMotion stand-in: every sample is the clamped prefix, then the standing pose (raw features)."""

    fps = 30.0

    def __init__(self, robot):
        self.stand = extract_features(robot, standing_clip(robot, 4.0, 30.0), FeatureConfig())
        self.calls: list[dict] = []

    def generate(self, texts, lengths, prefix=None, target_frame=None, **kw):
        self.calls.append({"n": len(texts), "lengths": list(lengths), "prefix": None if prefix is None else
                           np.asarray(prefix).shape, "target": target_frame is not None})
        out = []
        for i, n in enumerate(lengths):
            f = self.stand[:n].copy()
            if prefix is not None:
                p = np.asarray(prefix)[i]
                f[: len(p)] = p
            out.append(f)
        return out


class ScriptedTracker(Tracker):
    """Executes a reference perfectly (qpos = the reference at 50 Hz) unless ``fail(call, index)`` says it falls."""

    def __init__(self, robot, fail=lambda call, i: False, mpjpe=0.05):
        self.robot, self.gmt_cfg, self.path, self.nthread = robot, GMTConfig(), "scripted.pt", 0
        self.fail, self.err, self.calls = fail, mpjpe, 0

    def execute(self, clips, starts=None, record_bodies=True, seed=0):
        self.calls += 1
        out = []
        for i, c in enumerate(clips):
            q = resample(c, 50.0).qpos
            end = "completed"
            if self.fail(self.calls, i):
                q, end = q[: max(2, len(q) // 3)], "root_z"
            n = len(q)
            z = np.zeros((n, 2, 3))
            out.append(Execution(q, q.copy(), z, np.zeros((n, 2, 4)), z, np.zeros((n, 2, 4)), np.zeros((n, 35)),
                                 np.zeros((n, 29)), end, np.full(n - 1, self.err), 50.0))
        return out


def test_tail_window_ends_on_the_last_sample(robot):
    rng = np.random.default_rng(0)
    c = standing_clip(robot, 1.0, 50.0)
    q = c.qpos.copy()
    q[:, 7:] += rng.normal(0, 0.1, q[:, 7:].shape).cumsum(0) * 0.1
    w = tail_window(q, 50.0, 30.0, 16)
    assert w.shape == (16, 36)
    np.testing.assert_allclose(w[-1], q[-1], atol=1e-9)
    np.testing.assert_allclose(w[-4, 7:], q[-1 - 5, 7:], atol=1e-9)  # 3 frames at 30 fps = 5 at 50 fps
    with pytest.raises(ValueError, match="shorter than"):
        tail_window(q[:5], 50.0, 30.0, 16)


def test_to_world_inverts_the_canonical_frame(robot):
    c = standing_clip(robot, 0.5, 30.0)
    pos = c.root_pos + np.linspace(0, 1, c.num_frames)[:, None] * [1.0, 0.5, 0.0]
    quat = quat_mul(yaw_quat(np.full(c.num_frames, 0.7)), c.root_quat)
    pos[:, :2] += [2.0, -1.0]
    cpos, cquat = canonicalize(pos, quat)
    wpos, wquat = to_world(cpos, cquat, np.concatenate([pos[0], quat[0], c.dof_pos[0]]))
    np.testing.assert_allclose(wpos, pos, atol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(wquat * quat, -1)), 1.0, atol=1e-9)


def test_condition_reference_starts_at_the_robot_and_fades(robot):
    c = standing_clip(robot, 1.0, 30.0)
    q = c.qpos.copy()
    q[:, 7:] += 0.3 * np.sin(np.arange(len(q)))[:, None]  # frame-to-frame jitter
    now = q[3].copy()
    now[:2] += [0.05, -0.02]
    now[7:] += 0.1
    out = condition_reference(q, now, 3, sigma=2.0, blend=6.0, robot=robot)
    assert len(out) == len(q) - 3
    np.testing.assert_allclose(out[0, :3], now[:3], atol=1e-9)
    np.testing.assert_allclose(out[0, 7:], np.clip(now[7:], *robot.model.jnt_range[1:].T), atol=1e-9)
    assert np.abs(np.diff(out[:, 7:], axis=0)).max() < 0.15  # the jitter is filtered
    lo, hi = robot.model.jnt_range[1:, 0], robot.model.jnt_range[1:, 1]
    assert (out[:, 7:] >= lo - 1e-12).all() and (out[:, 7:] <= hi + 1e-12).all()
    far = condition_reference(q, now, 3, sigma=2.0, blend=6.0, robot=robot)[8]
    ref = condition_reference(q, q[3], 3, sigma=2.0, blend=6.0, robot=robot)[8]
    np.testing.assert_allclose(far, ref, atol=1e-9)  # past the blend the offset is gone


def test_prefix_grows_by_the_executed_segment(robot):
    gen, tr = FakeGen(robot), ScriptedTracker(robot)
    cfg = PerformConfig(segment_s=1.0, lookahead_s=0.5, prefix_s=0.5, stand_s=0.5, candidates=3, max_tries=2)
    res = perform(gen, tr, ["a person stands", "a person waits"], [2.5, 1.0], cfg)
    a, b = res
    assert a.success and b.success and a.failure == ""
    assert [round(s.seconds, 6) for s in a.segments] == [1.0, 1.0, 0.5] and len(b.segments) == 1
    # standing start (0.5 s) + 2.5 s, at 50 Hz, junction rows shared: 26 + 50 + 50 + 25 frames
    assert a.executed.num_frames == 151 and b.executed.num_frames == 76
    assert all(s.tries == 3 and s.accepted for s in a.segments)
    # each round conditions on the last 0.5 s executed (16 frames at 30 fps) and looks 0.5 s ahead except at the end
    mid = next(c for c in gen.calls if not c["target"])
    assert mid["prefix"] == (mid["n"], 16, 262) and mid["lengths"][0] == 16 + 45
    last = [c for c in gen.calls if c["target"]]  # the last segments ask for the standing pose
    assert last[0]["lengths"] == [16 + 30] * 3 and last[-1]["lengths"] == [16 + 15] * 3
    assert a.mpjpe == pytest.approx(0.05) and a.tries == 9
    assert a.generated_executed_s == pytest.approx(2.5) and a.record()["executed_s"] == pytest.approx(3.0)


def test_a_failing_tracker_gives_a_failure_record_not_a_loop(robot):
    gen = FakeGen(robot)
    tr = ScriptedTracker(robot, fail=lambda call, i: call > 1)  # the standing start works, nothing after
    cfg = PerformConfig(candidates=2, max_tries=3)
    (res,) = perform(gen, tr, ["a person jumps"], 6.0, cfg)
    assert not res.success and tr.calls == 1 + 3  # standing start + max_tries rounds, then it stops
    assert "segment 0" in res.failure and "all 6 candidates rejected" in res.failure and "6 of 6 fell" in res.failure
    assert len(res.segments) == 1 and not res.segments[0].accepted and res.segments[0].tries == 6
    assert res.executed.num_frames == 26  # only the standing start was executed
    assert res.rejected is not None and res.training_reference().num_frames > res.reference.num_frames


def test_mpjpe_over_tolerance_is_rejected(robot):
    gen, tr = FakeGen(robot), ScriptedTracker(robot, mpjpe=0.3)
    (res,) = perform(gen, tr, ["x"], 1.0, PerformConfig(candidates=1, max_tries=2, tolerance_m=0.15))
    assert not res.success and "0 of 2 fell" in res.failure


def test_standing_clip_touches_the_floor(robot):
    from phygile.robot.floor import lowest_point
    from phygile.robot.kinematics import forward_kinematics

    c = standing_clip(robot, 0.2, 50.0, GMTConfig().default_dof(robot))
    assert c.num_frames == 11
    assert abs(float(lowest_point(robot, forward_kinematics(robot, c.qpos[:1], with_geoms=True))[0])) < 1e-9


def test_execution_in_mujoco_from_a_given_state(robot, tmp_path):
    """The real env: a zero-action policy holds a standing reference briefly; starting from a given state puts
    the simulator exactly there; truncation keeps the first steps."""
    class Zero(torch.nn.Module):
        def forward(self, obs):
            return torch.zeros(obs.batch_size[0], 29)

    tr = object.__new__(Tracker)
    tr.robot, tr.gmt_cfg, tr.nthread, tr.torch_threads, tr.path = robot, GMTConfig(), 1, 1, tmp_path / "p.pt"
    tr.actor, tr.meta = Zero(), {}
    tr.action_kwargs = {"action_scale": 0.25, "action_origin": "reference", "feedforward": "none"}
    stand = tr.standing(0.4)
    (run,) = tr.execute([stand])
    assert run.success and run.steps == 20 and run.qpos.shape == (21, 36) and run.body_pos.shape[0] == 21
    np.testing.assert_allclose(run.qpos[0], stand.qpos[0], atol=1e-9)
    assert run.mpjpe < 0.1
    start = SimStart(run.qpos[-1], run.qvel[-1], run.actions[-1])
    (again,) = tr.execute([stand], [start])
    np.testing.assert_allclose(again.qpos[0], run.qpos[-1], atol=1e-9)
    cut = run.truncate(5)
    assert cut.steps == 5 and cut.success and len(cut.mpjpe_steps) == 5
    np.testing.assert_allclose(cut.end_state.qpos, run.qpos[5])


@pytest.mark.parametrize(("seconds", "segments"), [(2.983, [50, 50, 49]), (0.01, [1]), (1.0, [50])])
def test_lengths_off_the_control_grid_end(robot, seconds, segments):
    """A requested length that is not a whole number of segments (or of control steps) ends: the last segment
    is what is left in 50 Hz steps (at least one), so the loop cannot stall on a remainder shorter than a step."""
    gen, tr = FakeGen(robot), ScriptedTracker(robot)
    (res,) = perform(gen, tr, ["x"], seconds, PerformConfig(candidates=1, max_tries=1))
    assert res.success and [round(s.seconds * 50) for s in res.segments] == segments
    assert res.executed.num_frames == 26 + sum(segments) and tr.calls == 1 + len(segments)


def test_generator_finetuning_keeps_what_was_executed(robot):
    """finetune_gen's filter: a prompt executed to the end is kept whole (the standing start and every accepted
    segment, as executed); one that failed only under ``keep: partial`` and with enough generated motion."""
    from phygile.finetune.generator import FinetuneGenConfig, kept_motion

    gen = FakeGen(robot)
    ok = perform(gen, ScriptedTracker(robot), ["a person stands"], 2.0, PerformConfig(candidates=1))[0]
    fails_late = ScriptedTracker(robot, fail=lambda call, i: call > 2)  # standing start and segment 0, then falls
    bad = perform(gen, fails_late, ["a person jumps"], 3.0, PerformConfig(candidates=1, max_tries=1))[0]
    assert ok.success and not bad.success and bad.generated_executed_s == pytest.approx(1.0)
    strict = FinetuneGenConfig()
    clip = kept_motion(ok, strict)
    assert clip is ok.executed and clip.num_frames == 126 and kept_motion(bad, strict) is None
    assert kept_motion(bad, FinetuneGenConfig(keep="partial", min_generated_s=1.0)) is bad.executed
    assert kept_motion(bad, FinetuneGenConfig(keep="partial", min_generated_s=1.5)) is None


def test_executed_clip_keeps_a_run_that_fell_at_once(robot):
    """The report's "GT clips (executed)" row embeds what was executed: a run with steps is its executed qpos;
    a run that ended at its start state still gives a 2-frame clip (the start), never an empty one."""
    from phygile.eval.execution import _executed_clip

    q = np.tile(standing_clip(robot, 0.1).qpos[:1], (5, 1))
    q[:, 0] = np.arange(5) * 0.01
    z = np.zeros((5, 2, 3))
    run = Execution(q, q.copy(), z, np.zeros((5, 2, 4)), z, np.zeros((5, 2, 4)), np.zeros((5, 35)),
                    np.zeros((5, 29)), "root_z", np.zeros(4), 50.0)
    np.testing.assert_array_equal(_executed_clip(run).qpos, q)
    none = _executed_clip(run.truncate(0))
    assert none.num_frames == 2 and np.array_equal(none.qpos, q[[0, 0]])
