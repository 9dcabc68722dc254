"""Motion families of the procedural library, one builder per family, tagged with the paper's
12-level motor-difficulty taxonomy (Easy 1–4, Medium 5–7, Hard 8–10, 11 needs external structure,
12 physically infeasible).

Family levels follow the labeling rulebook (docs/labels.md, rules R1–R23 of
``tests/data/human_captions_holdout_v2.md``). Composite rule ("A then B [then C]", :func:`chain_level`): level =
max primitive level, +1 when it chains ≥ 3 *distinct* primitives (standing still is none), capped at the top of
that level's group (Easy 4, Medium 7, Hard 10).

Each builder maps (rng, style, fps, seconds) to a :class:`Plan` facing +x at the origin plus the
caption parameters (side, speed, direction, ...) that :mod:`captions` turns into text.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from phygile.data.synth import upper
from phygile.data.synth.gait import MAX_REL_YAW, SWING_LIFT, Gait, envelope, jump, lift_profile, min_jerk, run, walk
from phygile.data.synth.ik import ankle_height
from phygile.data.synth.plan import Plan, Style, concat, neutral_plan

Builder = Callable[[np.random.Generator, Style, float, float], tuple[Plan, dict[str, Any]]]
SIDES = ("left", "right")


@dataclass(frozen=True)
class Family:
    name: str
    level: int
    weight: float  # sampling weight (long-tailed, walking common, spins rare)
    action: str
    builder: Builder
    min_seconds: float = 2.0
    chainable: bool = True


def group_top(level: int) -> int:
    """Top level of a taxonomy group: Easy 1–4, Medium 5–7, Hard 8–10; 11 and 12 stand alone."""
    return 4 if level <= 4 else 7 if level <= 7 else 10 if level <= 10 else level


def composite_level(levels: list[int]) -> int:
    """Composite rule (R13): max level, +1 for ≥ 3 primitives, capped at the group's top."""
    top = max(levels)
    return min(top + (1 if len(levels) >= 3 else 0), group_top(top))


#: Families that are no primitive of a composite (R22: static states; standing still between actions).
NOT_COUNTED = frozenset({"stand"})


#: Gaits a turn between two of their legs reverses (R16): one primitive, the gait with its path modifier.
REVERSIBLE = frozenset({"walk", "jog", "run", "walk_backward"})


def path_level(gait: str) -> int:
    """R16: a gait with a path — walking becomes walking in a circle; others gain +1 within their group."""
    level = FAMILIES[gait].level
    return FAMILIES["walk_circle"].level if gait == "walk" else min(level + 1, group_top(level))


def chain_level(names: list[str]) -> int:
    """Level of a chain of families "A then B [then C]": :func:`composite_level` over its *distinct* counted
    families (R14: repeating a family adds no primitive; R22: standing still is none; R16: gait, turn, the same
    gait is that gait with a path)."""
    if not names:
        raise ValueError("chain_level: an empty chain has no level")
    prims = [n for n in names if n not in NOT_COUNTED] or names[:1]
    levels = {n: FAMILIES[n].level for n in prims}  # one level per distinct primitive
    if len(prims) == 3 and prims[1] == "turn" and prims[0] == prims[2] in REVERSIBLE:
        levels = {prims[0]: path_level(prims[0])}
    return composite_level(list(levels.values()))


def walk_gait(rng: np.random.Generator, speed: float, swing_h: float = 0.08) -> Gait:
    """Cadence rises with speed so a stance foot stays within ~0.25 m of its hip (G1 leg reach)."""
    period = float(np.clip(0.40 / max(speed, 1e-3), 0.42, 0.6) * rng.uniform(0.95, 1.05))
    return Gait(period, float(rng.uniform(0.58, 0.64)), swing_h, int(rng.integers(2)))


def run_gait(rng: np.random.Generator, speed: float, period: float, swing_h: float) -> Gait:
    stance = min(0.3, 0.5 / speed)
    return Gait(period, stance / (2 * period), swing_h, int(rng.integers(2)))


def _speed_word(speed: float, lo: float, hi: float) -> str:
    f = (speed - lo) / (hi - lo)
    return "slow" if f < 0.3 else "fast" if f > 0.7 else "normal"


# ---- level 1: near-static / upper body -----------------------------------------------------------
def b_stand(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    p = neutral_plan(st, fps, sec, "stand")
    sway = envelope(p.t, 0.0, sec, 0.8)
    p.pelvis_pos[:, 1] += 0.01 * np.sin(2 * np.pi * rng.uniform(0.2, 0.4) * p.t) * sway
    p.upper[:, upper.WAIST_PITCH] += 0.02 * np.sin(2 * np.pi * 0.25 * p.t) * sway
    return p, {}


def b_raise(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    p = neutral_plan(st, fps, sec, "raise_arms")
    both = bool(rng.random() < 0.5)
    side = int(rng.integers(2))
    sides = (0, 1) if both else (side,)
    mode = str(rng.choice(["up", "forward", "sideways"]))
    pitch, roll = {"up": (-2.6, 0.2), "forward": (-1.5, 0.1), "sideways": (0.0, 1.45)}[mode]
    env = upper.hold_envelope(p, 0.3, sec - 0.3, min(1.0, 0.35 * sec))
    upper.raise_arms(p, sides, pitch, roll, env)
    return p, {"both": both, "side": SIDES[side], "mode": mode}


def b_wave(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    p = neutral_plan(st, fps, sec, "wave")
    side = int(rng.integers(2))
    env = upper.hold_envelope(p, 0.2, sec - 0.2, min(0.8, 0.3 * sec))
    upper.wave(p, side, float(rng.uniform(1.2, 2.2)), float(rng.uniform(0.3, 0.5)), env)
    return p, {"side": SIDES[side]}


def b_clap(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    p = neutral_plan(st, fps, sec, "clap")
    env = upper.hold_envelope(p, 0.2, sec - 0.2, min(0.7, 0.3 * sec))
    upper.clap(p, float(rng.uniform(1.5, 2.8)), env)
    return p, {}


# ---- levels 2–4: simple patterns and basic locomotion --------------------------------------------
def b_bow(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    p = neutral_plan(st, fps, sec, "bow")
    env = upper.hold_envelope(p, 0.3, sec - 0.3, min(1.0, 0.35 * sec))
    depth = float(rng.uniform(0.5, 1.0))
    p.pelvis_rpy[:, 1] += 0.45 * depth * env
    p.upper[:, upper.WAIST_PITCH] += 0.45 * depth * env
    p.pelvis_pos[:, 0] -= 0.04 * depth * env
    p.pelvis_pos[:, 2] -= 0.015 * depth * env
    return p, {"deep": depth > 0.8}


def b_walk(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    v = float(rng.uniform(0.3, 1.0))
    p = walk(st, fps, sec, "walk", walk_gait(rng, v, float(rng.uniform(0.075, 0.1))), v_fwd=v)
    upper.arm_swing(p, 0.15 + 0.25 * v)
    return p, {"speed": _speed_word(v, 0.3, 1.0), "mps": v}


def b_squat(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    p = neutral_plan(st, fps, sec, "squat")
    reps = int(rng.integers(1, 4))
    rep = (sec - 0.6) / reps
    if rep < 1.2:
        reps, rep = 1, sec - 0.6
    depth = float(rng.uniform(0.12, 0.28))
    s = np.zeros(p.num_frames)
    for k in range(reps):
        s = np.maximum(s, envelope(p.t, 0.3 + k * rep, 0.3 + (k + 1) * rep, 0.45 * rep))
    _lower(p, st, depth * s)
    upper.raise_arms(p, (0, 1), -1.3, 0.15, s)
    return p, {"reps": reps, "deep": depth > 0.22}


def _lower(p: Plan, st: Style, drop: np.ndarray) -> None:
    """Lower the pelvis by ``drop`` with the backward shift and forward lean a flat-foot squat needs."""
    z = st.stand_z - drop
    p.pelvis_pos[:, 2] = z
    p.pelvis_pos[:, 0] -= 0.7 * np.maximum(0.0, 0.66 - z)
    p.pelvis_rpy[:, 1] += 1.2 * np.maximum(0.0, 0.70 - z)


def b_turn(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    ang = float(rng.choice([np.pi / 2, np.pi, 3 * np.pi / 4])) * float(rng.choice([-1, 1]))
    g = Gait(float(rng.uniform(0.45, 0.55)), 0.6, 0.075, 0 if ang > 0 else 1)
    move = max(0.8, sec - 0.3 - (2 * g.period + g.swing + 0.25))
    p = walk(st, fps, sec, "turn", g, yaw_rate=ang / (move - 0.5 * min(0.6, 0.4 * move)))
    return p, {"side": "left" if ang > 0 else "right", "degrees": round(abs(np.degrees(ang)))}


def b_sideways(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    d = int(rng.integers(2))
    v = float(rng.uniform(0.12, 0.28))
    g = Gait(float(rng.uniform(0.45, 0.55)), 0.62, 0.075, d)
    p = walk(st, fps, sec, "walk_sideways", g, v_lat=v if d == 0 else -v)
    return p, {"side": SIDES[d]}


def b_circle(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    v = float(rng.uniform(0.35, 0.8))
    rate = float(rng.uniform(0.5, 1.0)) * float(rng.choice([-1, 1]))
    p = walk(st, fps, sec, "walk_circle", walk_gait(rng, v), v_fwd=v, yaw_rate=rate)
    upper.arm_swing(p, 0.15 + 0.2 * v)
    return p, {"side": "left" if rate > 0 else "right", "speed": _speed_word(v, 0.35, 0.8),
               "full": abs(rate) * (sec - 2.0) > 2 * np.pi}


def b_knee_raise(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    """Stand on one leg and raise the other knee towards the waist, 1–3 times (taxonomy: lift a knee, level 2)."""
    side = int(rng.integers(2))  # the knee that rises
    other = 1 - side
    p = neutral_plan(st, fps, sec, "knee_raise")
    home = p.foot_pos[0, side].copy()
    h = float(rng.uniform(0.18, 0.30))  # ankle lift; the thigh nears horizontal at the top
    reach = np.array([home[0] + 0.2 + 0.5 * h, home[1]])
    t0, t_end = 0.3, sec - 0.3  # the weight shifts over the stance foot in 0.5 s after t0, back before t_end
    reps = int(rng.integers(1, 4))
    while reps > 1 and (t_end - t0 - 1.0) / reps < 1.0:
        reps -= 1
    rep = (t_end - t0 - 1.0) / reps  # the foot is off the floor only while the weight is fully shifted
    shift = envelope(p.t, t0, t_end, 0.5)
    p.pelvis_pos[:, 1] += 0.8 * p.foot_pos[0, other, 1] * shift
    p.pelvis_pos[:, 2] -= 0.02 * shift
    for k in range(reps):
        ta = t0 + 0.5 + k * rep
        lift, hold = 0.35 * rep, 0.3 * rep
        move_foot(p, side, ta, ta + lift, reach, 0.0, -0.2, z=home[2] + h)
        move_foot(p, side, ta + lift + hold, ta + 2 * lift + hold, home[:2], 0.0, 0.0, z=home[2])
        p.contact[(p.t > ta) & (p.t < ta + 2 * lift + hold), side] = False
    upper.raise_arms(p, (0, 1), 0.0, float(rng.uniform(0.2, 0.5)), shift)
    return p, {"side": SIDES[side], "count": reps}


# ---- locomotion + dynamic (levels 2–6 by the rulebook) ----------------------------------------------
def b_backward(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    v = float(rng.uniform(0.3, 0.6))
    p = walk(st, fps, sec, "walk_backward", walk_gait(rng, v, 0.08), v_fwd=-v)
    upper.arm_swing(p, 0.15)
    return p, {"speed": _speed_word(v, 0.3, 0.6)}


def b_lunge(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    side = int(rng.integers(2))
    p = neutral_plan(st, fps, sec, "lunge")
    length = float(rng.uniform(0.35, 0.45))
    t_out, t_back = 0.3, sec - 1.0
    move_foot(p, side, t_out, t_out + 0.6, np.array([length, p.foot_pos[0, side, 1]]), 0.08)
    move_foot(p, side, t_back, t_back + 0.6, p.foot_pos[0, side, :2].copy(), 0.08)
    shift = envelope(p.t, t_out + 0.2, t_back + 0.4, 0.45)
    p.pelvis_pos[:, 0] += 0.5 * length * shift
    p.pelvis_pos[:, 2] -= (st.stand_z - 0.695) * envelope(p.t, t_out + 0.5, t_back + 0.1, 0.4)
    upper.raise_arms(p, (0, 1), 0.0, 0.3, 0.5 * shift)
    return p, {"side": SIDES[side]}


def move_foot(p: Plan, side: int, t0: float, t1: float, xy: np.ndarray, height: float,
              pitch: float = 0.0, z: float | None = None) -> None:
    """Swing one foot to ``xy`` (and final pitch / ankle height) between t0 and t1 with a min-jerk arc."""
    t = p.t
    i0 = min(round(t0 * p.fps), p.num_frames - 1)
    start = p.foot_pos[i0, side].copy()
    p0 = float(p.foot_pitch[i0, side])
    z1 = float(ankle_height(pitch)) if z is None else z
    sel = (t > t0) & (t < t1)
    s = (t[sel] - t0) / (t1 - t0)
    b = min_jerk(s)
    bh = min_jerk((s - SWING_LIFT) / (1 - 2 * SWING_LIFT)) if height > 0 else b
    p.foot_pos[sel, side, :2] = start[:2] * (1 - bh[:, None]) + xy * bh[:, None]
    p.foot_pos[sel, side, 2] = start[2] * (1 - b) + z1 * b + height * lift_profile(s)
    p.foot_pitch[sel, side] = p0 * (1 - b) + pitch * b
    p.contact[sel, side] = False
    after = t >= t1
    p.foot_pos[after, side, :2] = xy
    p.foot_pos[after, side, 2] = z1
    p.foot_pitch[after, side] = pitch


def b_jog(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    v = float(rng.uniform(1.3, 2.0))
    p = run(st, fps, sec, "jog", run_gait(rng, v, float(rng.uniform(0.34, 0.38)), 0.09), v)
    upper.arm_swing(p, 0.45)
    return p, {"speed": _speed_word(v, 1.3, 2.0), "mps": v}


def b_run(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    v = float(rng.uniform(2.3, 3.2))
    p = run(st, fps, sec, "run", run_gait(rng, v, float(rng.uniform(0.30, 0.33)), 0.11), v)
    upper.arm_swing(p, 0.6)
    for s in (0, 1):
        p.upper[:, upper.col(s, upper.ELBOW)] = 1.5
    return p, {"speed": _speed_word(v, 2.3, 3.2), "mps": v}


def b_jump(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    n = int(rng.integers(1, 4))
    p = jump(st, fps, sec, "jump", float(rng.uniform(0.05, 0.14)), 0.0, n, float(rng.uniform(0.08, 0.12)))
    return p, {"count": int(np.sum(np.diff(p.flight.astype(int)) > 0))}


def b_kick(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    side = int(rng.integers(2))
    other = 1 - side
    p = neutral_plan(st, fps, sec, "kick")
    h = float(rng.uniform(0.15, 0.35))
    home = p.foot_pos[0, side].copy()
    t0 = 0.3
    tk = t0 + 0.6
    shift = envelope(p.t, t0, sec - 0.3, 0.5)
    lat = p.foot_pos[0, other, 1]
    p.pelvis_pos[:, 1] += 0.8 * lat * shift
    p.pelvis_pos[:, 2] -= 0.02 * shift
    ext = np.array([home[0] + 0.2 + h, home[1] * 0.8])
    move_foot(p, side, tk, tk + 0.35, np.array([home[0] - 0.05, home[1]]), 0.0, 0.3, z=home[2] + 0.15)
    move_foot(p, side, tk + 0.35, tk + 0.6, ext, 0.0, -0.2, z=home[2] + h)
    move_foot(p, side, tk + 0.6, tk + 1.0, np.array([home[0] - 0.05, home[1]]), 0.0, 0.2, z=home[2] + 0.12)
    move_foot(p, side, tk + 1.0, tk + 1.4, home[:2], 0.0, 0.0, z=home[2])
    p.pelvis_rpy[:, 1] -= 0.08 * envelope(p.t, tk + 0.3, tk + 0.8, 0.2)
    upper.raise_arms(p, (0, 1), 0.0, 0.45, shift)
    return p, {"side": SIDES[side], "high": h > 0.28}


def b_jump_forward(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    n = int(rng.integers(1, 3))
    p = jump(st, fps, sec, "jump_forward", float(rng.uniform(0.08, 0.14)), float(rng.uniform(0.25, 0.5)), n,
             float(rng.uniform(0.1, 0.14)))
    return p, {}


# ---- low posture, acrobatic / high skill (levels 2–9 by the rulebook) ------------------------------
def b_crouch(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    p = neutral_plan(st, fps, sec, "crouch")
    env = envelope(p.t, 0.3, sec - 0.3, min(1.2, 0.35 * sec))
    _lower(p, st, float(rng.uniform(0.27, 0.33)) * env)
    upper.raise_arms(p, (0, 1), -1.2, 0.2, env)
    return p, {}


def b_kneel(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    side = int(rng.integers(2))  # the knee that goes down
    p = neutral_plan(st, fps, sec, "kneel")
    back = float(rng.uniform(0.3, 0.38))
    t0, t1 = 0.3, sec - 1.1
    home = p.foot_pos[0, side, :2].copy()
    move_foot(p, side, t0, t0 + 0.6, home - [back, 0.0], 0.08, pitch=0.9)
    move_foot(p, side, t1, t1 + 0.7, home, 0.08, pitch=0.0)
    down = envelope(p.t, t0 + 0.5, t1 + 0.3, 0.6)
    p.pelvis_pos[:, 0] -= 0.45 * back * down
    p.pelvis_pos[:, 2] -= (st.stand_z - 0.56) * down
    p.pelvis_rpy[:, 1] += 0.1 * down
    return p, {"side": SIDES[side]}


def b_spin(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    turns = float(rng.choice([1.0, 1.5, 2.0]))
    d = float(rng.choice([-1, 1]))
    g = Gait(float(rng.uniform(0.28, 0.32)), 0.56, 0.075, 0 if d > 0 else 1)
    move = max(0.8, sec - 0.3 - (2 * g.period + g.swing + 0.25))
    span = move - 0.5 * min(0.6, 0.4 * move)
    # A stance foot stays fixed while the pelvis turns under it: keep that relative yaw (± rate·stance/2)
    # within the hips' reach by spinning fewer turns when the clip is short (min_seconds fits one turn).
    fit = MAX_REL_YAW * 2 / g.stance * span / (2 * np.pi)
    turns = max([1.0] + [x for x in (1.0, 1.5, 2.0) if x <= min(turns, fit)])
    p = walk(st, fps, sec, "spin", g, yaw_rate=d * 2 * np.pi * turns / span)
    upper.tuck_arms(p, envelope(p.t, 0.1, sec - 0.1, 0.4))
    return p, {"side": "left" if d > 0 else "right", "turns": turns}


def b_dance(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    """Rhythmic side steps, squat bounces and turns at a fast tempo with waving arms."""
    parts: list[Plan] = []
    remaining = sec
    period = float(rng.uniform(0.28, 0.34))
    k = 0
    while remaining > 1.6:
        seg = min(remaining, float(rng.uniform(1.8, 2.4)))
        if remaining - seg < 1.6:
            seg = remaining
        kind = ("side", "squat", "turn")[(k + int(rng.integers(3))) % 3]
        if kind == "side":
            d = 1.0 if k % 2 == 0 else -1.0
            parts.append(walk(st, fps, seg, "dance", Gait(period, 0.6, 0.075, 0 if d > 0 else 1), v_lat=0.25 * d))
        elif kind == "turn":
            parts.append(walk(st, fps, seg, "dance", Gait(period, 0.58, 0.075), yaw_rate=float(rng.choice([-3, 3]))))
        else:
            sq = neutral_plan(st, fps, seg, "dance")
            bounce = 0.5 * (1 - np.cos(2 * np.pi * sq.t / (2 * period))) * envelope(sq.t, 0.1, seg - 0.1, 0.3)
            _lower(sq, st, 0.08 * bounce)
            parts.append(sq)
        remaining -= seg
        k += 1
    if not parts:
        parts.append(neutral_plan(st, fps, sec, "dance"))
    p = concat(parts)
    p.segments = [{"family": "dance", "start": 0, "end": p.num_frames - 1}]
    env = envelope(p.t, 0.1, p.t[-1] - 0.1, 0.5)
    ph = 2 * np.pi * p.t / (2 * period)
    for s in (0, 1):
        sg = upper.side_sign(s)
        p.upper[:, upper.col(s, upper.SH_ROLL)] += sg * (0.6 + 0.4 * np.sin(ph + s * np.pi)) * env
        p.upper[:, upper.col(s, upper.SH_PITCH)] += -0.8 * env
    p.upper[:, upper.WAIST_YAW] += 0.2 * np.sin(ph) * env
    return p, {}


# ---- levels 11–12: need structure / infeasible (flat-ground approximations) -------------------------
def b_stairs(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    v = float(rng.uniform(0.25, 0.4))
    p = walk(st, fps, sec, "stairs", walk_gait(rng, v, float(rng.uniform(0.16, 0.2))), v_fwd=v)
    upper.arm_swing(p, 0.2)
    return p, {"down": bool(rng.random() < 0.3)}


def b_step_over(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    v = float(rng.uniform(0.3, 0.5))
    g = walk_gait(rng, v, 0.08)
    n = int(np.ceil(sec / g.period)) + 4
    hi = [0.08] * n
    hi[max(1, n // 3)] = 0.2
    hi[max(1, n // 3) + 1] = 0.2
    p = walk(st, fps, sec, "step_over", g, v_fwd=v, heights=hi)
    upper.arm_swing(p, 0.2)
    return p, {}


def b_swim(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    p = neutral_plan(st, fps, sec, "swim")
    upper.swim(p, float(rng.uniform(0.6, 1.0)), envelope(p.t, 0.2, sec - 0.2, min(0.8, 0.3 * sec)))
    return p, {}


def b_fly(rng: np.random.Generator, st: Style, fps: float, sec: float) -> tuple[Plan, dict]:
    p = neutral_plan(st, fps, sec, "fly")
    upper.flap(p, float(rng.uniform(1.0, 1.6)), float(rng.uniform(0.5, 0.7)),
               envelope(p.t, 0.2, sec - 0.2, min(0.8, 0.3 * sec)))
    return p, {}


FAMILIES: dict[str, Family] = {f.name: f for f in [
    Family("stand", 1, 3.0, "stand still", b_stand),
    Family("raise_arms", 1, 5.0, "raise arms", b_raise),
    Family("wave", 1, 6.0, "wave", b_wave),
    Family("clap", 1, 3.0, "clap", b_clap),
    Family("bow", 2, 3.0, "bow", b_bow),
    Family("knee_raise", 2, 3.0, "raise knee", b_knee_raise, 2.6),
    Family("walk", 3, 14.0, "walk forward", b_walk, 2.6),
    Family("squat", 2, 4.0, "squat", b_squat, 2.2),
    Family("turn", 2, 4.0, "turn in place", b_turn, 2.6),
    Family("walk_sideways", 4, 3.0, "walk sideways", b_sideways, 2.8),
    Family("walk_circle", 4, 3.0, "walk in a circle", b_circle, 3.0),
    Family("walk_backward", 5, 3.0, "walk backward", b_backward, 2.6),
    Family("lunge", 2, 2.0, "lunge", b_lunge, 2.6),
    Family("jog", 5, 5.0, "jog", b_jog, 3.0),
    Family("run", 6, 5.0, "run", b_run, 3.0),
    Family("jump", 6, 4.0, "jump in place", b_jump, 2.2),
    Family("kick", 5, 3.0, "kick", b_kick, 2.6),
    Family("jump_forward", 6, 3.0, "jump forward", b_jump_forward, 2.4),
    Family("crouch", 2, 2.0, "crouch", b_crouch, 2.4),
    Family("kneel", 8, 2.0, "kneel", b_kneel, 3.0),
    Family("spin", 9, 1.5, "spin", b_spin, 4.0),
    Family("dance", 9, 2.0, "dance", b_dance, 3.0, chainable=False),
    Family("stairs", 11, 2.0, "climb stairs", b_stairs, 3.0, chainable=False),
    Family("step_over", 11, 1.2, "step over an obstacle", b_step_over, 3.0, chainable=False),
    Family("swim", 12, 2.0, "swim", b_swim, 2.0, chainable=False),
    Family("fly", 12, 1.2, "fly", b_fly, 2.0, chainable=False),
]}
#: Share of composite ("A then B") clips in the library.
COMPOSITE_SHARE = 0.15
