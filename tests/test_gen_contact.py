"""Contact-consistent generator output (phygile.gen.contact) and the text-fidelity checks (phygile.eval.checks)."""

import numpy as np
import pytest

from phygile.core.rotations import yaw_quat
from phygile.eval.checks import (
    SIDE_PROMPTS,
    action_pass,
    action_values,
    ballistic,
    longest_span,
    side_correct,
    side_score,
)
from phygile.features.layout import DIM, SLICES
from phygile.gen.contact import airborne_frames, make_contact_consistent, stance_from_features
from phygile.robot.contact import align_to_floor, foot_lowest_points, pin_stance_feet, remove_foot_sliding
from phygile.robot.floor import floor_metrics, sole_points
from phygile.robot.g1 import JOINT_NAMES
from phygile.robot.kinematics import forward_kinematics, lowest_point


def _standing(robot, t=40):
    q = np.zeros((t, 36))
    q[:, 3] = 1.0
    q[:, 2] = 0.792
    q[:, 7:] = robot.default_dof
    kin = forward_kinematics(robot, q[:1], with_geoms=True)
    q[:, 2] -= lowest_point(robot, kin)[0]
    return q


def _feats(stance: np.ndarray) -> np.ndarray:
    f = np.zeros((len(stance), DIM), np.float32)
    c = f[:, SLICES["foot_contact"]]
    c[:, 0] = c[:, 1] = stance[:, 0]
    c[:, 2] = c[:, 3] = stance[:, 1]
    f[:, SLICES["foot_contact"]] = c
    return f


def test_stance_flicker_removed():
    s = np.ones((9, 2), bool)
    s[4, 0] = False  # one-frame dropout
    s[:, 1] = False
    s[6, 1] = True  # one-frame blip
    out = stance_from_features(_feats(s))
    assert out[:, 0].all() and not out[:, 1].any()


def test_sunk_stance_is_lifted_to_the_floor(robot):
    q = _standing(robot)
    q[:, 2] -= 0.05 + 0.01 * np.sin(np.arange(len(q)))  # 4–6 cm into the floor
    stance = np.ones((len(q), 2), bool)
    out, shift, _ = align_to_floor(robot, q, stance)
    assert np.allclose(shift, 0.05 + 0.01 * np.sin(np.arange(len(q))), atol=1e-9)
    m = floor_metrics(robot, out, 30.0)
    assert m.penetration_mm < 1e-6 and m.floating_mm < 1e-6


def test_flight_keeps_its_height_profile(robot):
    q = _standing(robot, 30)
    hop = np.zeros(30)
    hop[10:20] = 0.15 * np.sin(np.linspace(0, np.pi, 12)[1:-1])
    q[:, 2] += hop - 0.03  # whole clip 3 cm too low, with a 15 cm hop
    stance = np.ones((30, 2), bool)
    stance[10:20] = False
    out, shift, _ = align_to_floor(robot, q, stance)
    assert np.allclose(shift, 0.03, atol=1e-9)  # interpolated through the flight, not flattened
    assert np.isclose(out[15, 2] - out[0, 2], hop[15], atol=1e-9)


def test_no_contact_rests_on_floor_and_nothing_goes_below(robot):
    q = _standing(robot, 10)
    q[:, 2] += 0.2
    out, _, _ = align_to_floor(robot, q, np.zeros((10, 2), bool))
    z = lowest_point(robot, forward_kinematics(robot, out, with_geoms=True))
    assert np.allclose(z, 0.0, atol=1e-9)


def test_sliding_stance_feet_are_pinned(robot):
    q = _standing(robot, 40)
    q[:, 0] = np.arange(40) * 0.02  # 0.6 m/s at 30 fps with both feet "in stance"
    stance = np.ones((40, 2), bool)
    before = floor_metrics(robot, q, 30.0).skating_ratio
    out, removed = remove_foot_sliding(robot, q, stance)
    soles = sole_points(robot, *(lambda k: (k.xpos, k.xmat))(forward_kinematics(robot, out)))
    assert before > 0.9 and floor_metrics(robot, out, 30.0).skating_ratio == 0.0
    assert np.abs(soles[:, :, :2] - soles[:1, :, :2]).max() < 1e-9
    assert removed == pytest.approx(0.02 * 39)


def test_flight_motion_is_kept(robot):
    q = _standing(robot, 20)
    q[:, 0] = np.arange(20) * 0.05
    out, removed = remove_foot_sliding(robot, q, np.zeros((20, 2), bool))
    assert removed == 0.0 and np.allclose(out, q)


def _soles(robot, q):
    kin = forward_kinematics(robot, q)
    return sole_points(robot, kin.xpos, kin.xmat)


def test_leg_ik_pins_stance_feet(robot):
    q = _standing(robot, 30)
    q[:, 2] -= 0.04 * np.sin(np.linspace(0, np.pi, 30))  # pelvis dips 4 cm: straight legs would sink
    q[:, 3:7] = yaw_quat(0.2 * np.sin(np.linspace(0, 2 * np.pi, 30)))  # and the pelvis twists: feet would slide
    stance = np.ones((30, 2), bool)
    stance[20:, 1] = False  # right foot lifts off at frame 20
    before = _soles(robot, q)
    out = pin_stance_feet(robot, q, stance)
    after = _soles(robot, out)
    assert np.abs(before[:, 0] - before[:1, 0]).max() > 0.02  # it did move before
    assert np.abs(after[:, 0] - after[:1, 0]).max() < 1e-3  # left pinned through the whole clip
    assert np.abs(after[:20, 1] - after[:1, 1]).max() < 1e-3  # right pinned while in stance
    assert np.allclose(out[:, :7], q[:, :7])  # the root is not touched, only leg joints
    low = _feet_low(robot, out)
    assert np.abs(low[:, 0]).max() < 1e-3 and np.abs(low[:20, 1]).max() < 1e-3  # on the floor, not tipped into it
    kin_in, kin_out = forward_kinematics(robot, q), forward_kinematics(robot, out)
    foot = robot.body_id("left_ankle_roll_link")
    up_in, up_out = kin_in.xmat[:, foot, :, 2], kin_out.xmat[:, foot, :, 2]  # the foot's own z axis
    assert np.degrees(np.arccos(np.clip((up_in * up_out).sum(-1), -1, 1))).max() < 2.0  # kept flat, as it was
    lo, hi = robot.joint_limits.T
    assert np.all(out[:, 7:] >= lo - 1e-9) and np.all(out[:, 7:] <= hi + 1e-9)
    legless = [i for i, n in enumerate(JOINT_NAMES) if not any(k in n for k in ("hip", "knee", "ankle"))]
    assert np.allclose(out[:, 7:][:, legless], q[:, 7:][:, legless])


def _feet_low(robot, q):
    return foot_lowest_points(robot, forward_kinematics(robot, q, with_geoms=True))  # (T, 2)


def test_a_foot_whose_contact_starts_above_the_floor_is_held_on_it(robot):
    """The contact flag comes on while the left foot is still 2–3 cm up (a landing): the post-processing puts
    it on the floor from that first stance frame (pinning the first frame's sole point held it up there)."""
    q = _standing(robot, 30)
    bend = np.clip(1.0 - np.arange(30) / 6.0, 0.0, None) * 0.6  # knee bent at first, straight from frame 6
    for name, k in (("left_knee_joint", 1.0), ("left_hip_pitch_joint", -0.5), ("left_ankle_pitch_joint", -0.5)):
        q[:, 7 + JOINT_NAMES.index(name)] += k * bend
    low = _feet_low(robot, q)
    assert low[0, 0] > 0.015 and np.abs(low[6:]).max() < 1e-6  # the premise: lifted, then down
    stance = np.ones((30, 2), bool)
    out = _feet_low(robot, make_contact_consistent(robot, q, _feats(stance)).qpos)
    assert np.abs(out[:, 0]).max() < 1e-3  # the left foot on the floor from its first stance frame (< 1 mm)
    assert np.abs(out[6:]).max() < 1e-3  # and both feet while it is down
    aligned, _, low = align_to_floor(robot, q, stance)
    assert np.allclose(low, _feet_low(robot, aligned))  # align_to_floor's foot heights are the aligned motion's
    assert np.allclose(pin_stance_feet(robot, aligned, stance, low=low),
                       pin_stance_feet(robot, aligned, stance), atol=1e-6)  # up to ties on the floor
    with pytest.raises(ValueError, match="low has shape"):
        pin_stance_feet(robot, aligned, stance, low=low[1:])


def test_stance_offsets_fade_in_and_out():
    from phygile.robot.contact import _fade

    stance = np.array([0, 0, 0, 0, 1, 1, 0, 0, 1, 1, 0, 0, 0, 0], bool)
    off = np.where(stance, np.array([0, 0, 0, 0, 4, 4, 0, 0, 8, 8, 0, 0, 0, 0], float), 0.0)[:, None]
    out = _fade(off, stance, blend=3)[:, 0]
    assert np.allclose(out[:4], [0.0, 1.0, 2.0, 3.0])  # fades in before touch-down (weights 1/4, 2/4, 3/4)
    assert np.allclose(out[10:], [6.0, 4.0, 2.0, 0.0])  # and out after lift-off
    assert np.allclose(out[6:8], [3.0, 2.0])  # a gap within reach of both runs keeps the fade-out
    assert np.array_equal(out[stance], off[stance, 0])  # stance frames untouched
    # a flickering touch-down (stance, swing, stance): the swing frames before it fade towards the nearest
    # stance frame, not a later run's (a loop over runs let the later one overwrite: 8 · 1/4 at frame 1)
    stance = np.array([0, 0, 1, 0, 1, 0], bool)
    off = np.where(stance, np.array([0, 0, 4, 0, 8, 0], float), 0.0)[:, None]
    assert np.allclose(_fade(off, stance, blend=3)[:, 0], [2.0, 3.0, 4.0, 3.0, 8.0, 6.0])


def test_make_contact_consistent_output_is_clean(robot):
    q = _standing(robot, 30)
    q[:, 0] = np.arange(30) * 0.03
    q[:, 2] -= 0.02
    q[:, 3:7] = yaw_quat(0.15 * np.sin(np.linspace(0, 2 * np.pi, 30)))
    res = make_contact_consistent(robot, q, _feats(np.ones((30, 2), bool)), root_from_feet=True)
    m = floor_metrics(robot, res.qpos, 30.0)
    assert m.penetration_mm < 1e-6 and m.skating_ratio == 0.0 and res.slide_removed_m > 0.5


def test_default_keeps_the_root_path_and_replants_out_of_reach_feet(robot):
    q = _standing(robot, 60)
    for name, k in (("knee_joint", 0.6), ("hip_pitch_joint", -0.3), ("ankle_pitch_joint", -0.3)):
        q[:, [7 + JOINT_NAMES.index(f"{side}_{name}") for side in ("left", "right")]] += k  # knees bent: legs
    q[:, 0] = np.arange(60) * 0.02  # that can reach; the root glides 1.2 m (0.6 m/s), both feet flagged in stance
    res = make_contact_consistent(robot, q, _feats(np.ones((60, 2), bool)))
    assert np.allclose(res.qpos[:, :2], q[:, :2]) and res.slide_removed_m == 0.0  # locomotion kept
    soles = _soles(robot, res.qpos)
    step = np.linalg.norm(np.diff(soles[..., :2], axis=0), axis=-1)
    held = (step < 1e-4).mean()
    assert held > 0.5  # feet planted most frames, re-planted in single steps when the leg cannot reach
    assert floor_metrics(robot, res.qpos, 30.0).skating_ratio < floor_metrics(robot, q, 30.0).skating_ratio / 2


def _hop(robot, height: float, frames: slice, t=30):
    """Standing, 3 cm into the floor, the root raised by ``height`` (a half sine) over ``frames``."""
    q = _standing(robot, t)
    n = frames.stop - frames.start
    q[frames, 2] += height * np.sin(np.linspace(0, np.pi, n + 2)[1:-1])
    q[:, 2] -= 0.03
    return q


def test_a_flight_flagged_in_contact_keeps_its_flight(robot):
    """Generated contact channels stay on through short flights; both feet > 2 cm above the motion's own floor
    is a flight whatever they say, so the alignment keeps it instead of pulling the feet down to the floor."""
    q = _hop(robot, 0.08, slice(10, 16))
    feats = _feats(np.ones((30, 2), bool))  # in contact throughout
    air = airborne_frames(robot, q)
    assert air[11:15].all() and not air[:10].any() and not air[17:].any()
    res = make_contact_consistent(robot, q, feats)
    assert not res.stance[air].any() and res.stance[~air].all()
    feet = foot_lowest_points(robot, forward_kinematics(robot, res.qpos, with_geoms=True))
    assert (feet[11:15] > 0.02).all()  # still airborne, at the hop's own height above the aligned floor
    np.testing.assert_allclose(res.qpos[11:15, 2] - res.qpos[0, 2], q[11:15, 2] - q[0, 2], atol=1e-6)
    assert np.abs(feet[:10]).max() < 1e-3 and np.abs(feet[17:]).max() < 1e-3
    flat = make_contact_consistent(robot, q, feats, flight_height=None)  # the channels alone: flattened
    flat_feet = foot_lowest_points(robot, forward_kinematics(robot, flat.qpos, with_geoms=True))
    assert flat.stance.all() and flat_feet.min(axis=1).max() < 1e-3


def test_a_one_frame_rattle_is_no_flight(robot):
    q = _hop(robot, 0.05, slice(14, 15))  # one frame 5 cm up: a rattle of the root height
    assert not airborne_frames(robot, q).any()
    res = make_contact_consistent(robot, q, _feats(np.ones((30, 2), bool)))
    feet = foot_lowest_points(robot, forward_kinematics(robot, res.qpos, with_geoms=True))
    assert res.stance.all() and feet.min(axis=1).max() < 1e-3  # put back on the floor


def test_make_contact_consistent_checks_lengths(robot):
    with pytest.raises(ValueError, match="feature frames"):
        make_contact_consistent(robot, _standing(robot, 10), _feats(np.ones((9, 2), bool)))


# -- text-fidelity checks -----------------------------------------------------------------------------


def _wave(robot, joint: str, t=60):
    q = _standing(robot, t)
    j = JOINT_NAMES.index(joint)
    q[:, 7 + j] += 0.6 * np.sin(np.linspace(0, 4 * np.pi, t))
    return q


@pytest.mark.parametrize("side", ["left", "right"])
def test_side_score_hand_and_foot(robot, side):
    hand = _wave(robot, f"{side}_shoulder_pitch_joint")
    foot = _wave(robot, f"{side}_hip_pitch_joint")
    sign = 1 if side == "left" else -1
    assert sign * side_score(robot, hand, "hand") > 0.1
    assert sign * side_score(robot, foot, "foot") > 0.1
    assert sign * side_score(robot, foot, "knee") > 0.1


def test_side_score_turn_and_lateral(robot):
    q = _standing(robot, 30)
    yaw = np.linspace(0, np.pi / 2, 30) + np.pi / 3  # starts facing +60°, turns left by 90°
    q[:, 3:7] = yaw_quat(yaw)
    assert side_score(robot, q, "turn") == pytest.approx(np.pi / 2)
    q2 = _standing(robot, 30)
    q2[:, 3:7] = yaw_quat(np.full(30, np.pi / 2))  # facing +y
    q2[:, 0] = -np.linspace(0, 0.5, 30)  # moving to world −x = the robot's left
    assert side_score(robot, q2, "lateral") == pytest.approx(0.5)
    left = next(p for p in SIDE_PROMPTS if p.kind == "lateral" and p.side == "left")
    right = next(p for p in SIDE_PROMPTS if p.kind == "lateral" and p.side == "right")
    assert side_correct(robot, q2, left) and not side_correct(robot, q2, right)


def test_side_prompts_cover_both_sides_of_every_kind():
    kinds = {p.kind for p in SIDE_PROMPTS}
    assert kinds == {"hand", "foot", "knee", "turn", "lateral"}
    for k in kinds:
        sides = [p.side for p in SIDE_PROMPTS if p.kind == k]
        assert sides.count("left") == sides.count("right") >= 1


def test_action_values_jump_squat_walk(robot):
    q = _standing(robot, 60)
    q[20:30, 2] += 0.1  # 10 frames (0.33 s at 30 fps) fully airborne, 0.1 m up (free fall: 0.136 m)
    v = action_values(robot, q, 30.0)
    assert v["flight_s"] == pytest.approx(10 / 30) and v["flight_apex_m"] == pytest.approx(0.1)
    assert action_pass("jump", v)
    q = _standing(robot, 60)
    q[:, 2] -= 0.25 * np.sin(np.linspace(0, np.pi, 60))
    v = action_values(robot, q, 30.0)
    assert v["squat_depth_m"] == pytest.approx(0.25, abs=1e-3) and action_pass("squat", v)
    q[-10:, 2] = q[:, 2].min()  # stays down: no return
    assert not action_pass("squat", action_values(robot, q, 30.0))
    q = _standing(robot, 60)
    q[:, 0] = np.linspace(0, 1.2, 60)
    v = action_values(robot, q, 30.0)
    assert v["walk_m"] == pytest.approx(1.2) and action_pass("walk", v) and not action_pass("turn_left", v)
    with pytest.raises(ValueError, match="family"):
        action_pass("moonwalk", v)


def test_a_body_held_up_is_no_jump(robot):
    """3 cm up for a whole second is airborne by the 2 cm rule but rises 0.03 m where free fall needs 1.2 m."""
    q = _standing(robot, 60)
    q[20:50, 2] += 0.03
    v = action_values(robot, q, 30.0)
    assert v["flight_s"] == pytest.approx(1.0) and v["flight_apex_m"] == pytest.approx(0.03)
    assert not ballistic(v["flight_s"], v["flight_apex_m"]) and not action_pass("jump", v)
    assert ballistic(0.3, 0.06) and not ballistic(0.3, 0.05)  # half of g·T²/8 = 0.0552 m


def test_feet_on_their_toes_are_on_the_floor(robot):
    """Both ankles pitched: the sole centres rise above 2 cm while a foot edge stays on the floor, no flight."""
    from phygile.robot.floor import sole_points

    q = _standing(robot, 30)
    for side in ("left", "right"):
        q[:, 7 + JOINT_NAMES.index(f"{side}_ankle_pitch_joint")] = robot.joint_limits[
            JOINT_NAMES.index(f"{side}_ankle_pitch_joint"), 0]
    q[:, 2] -= lowest_point(robot, forward_kinematics(robot, q[:1], with_geoms=True))[0]
    kin = forward_kinematics(robot, q)
    assert (sole_points(robot, kin.xpos, kin.xmat)[..., 2] > 0.02).all()  # the old rule's "flight"
    assert action_values(robot, q, 30.0)["flight_s"] == 0.0


def test_longest_span():
    assert longest_span(np.array([0, 1, 1, 0, 1, 1, 1, 0], bool)) == (4, 7)
    assert longest_span(np.array([1, 1, 0, 1, 1], bool)) == (0, 2)  # the first of equal runs
    assert longest_span(np.array([0, 1, 1, 1], bool)) == (1, 4)
    assert longest_span(np.zeros(4, bool)) == (0, 0)
