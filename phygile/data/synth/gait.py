"""Contact schedules, swing-foot arcs and root trajectories (walking, running with flight, jumps).

Conventions: a plan is built facing +x at the origin; feet are placed at the pelvis path sampled at
mid-stance plus the stance half-width, so the stance foot is fixed in world (position and yaw)
from touchdown to liftoff. Flight phases are ballistic: pelvis z'' = −g and constant horizontal
velocity, with C1-continuous Hermite pieces through crouch / push / absorb.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from phygile.core.rotations import quat_to_mat
from phygile.data.synth.ik import ankle_height
from phygile.data.synth.plan import (
    HIP_DROP,
    HIP_HALF_WIDTH,
    LEG_REACH,
    Plan,
    Style,
    neutral_plan,
    reach_height,
    rpy_quat,
)

G = 9.81
#: Lowest pelvis height at which a flat rear stance foot stays within the ankle dorsiflexion limit.
MIN_WALK_Z = 0.69
#: Peak toe-down foot pitch mid-swing (keeps the ankle inside its dorsiflexion limit).
SWING_PITCH = 0.35
#: Hip-to-ankle distance a swing foot target is kept within (below ``LEG_REACH``: the toe-down swing pitch
#: and the ankle limits cost a little reach), and where the smooth pull toward the hip starts.
SWING_REACH = 0.625
SWING_REACH_KNEE = 0.57
#: Largest stance-foot yaw relative to the pelvis a planned turn may ask for (toe-in is reachable to ~0.6 rad).
MAX_REL_YAW = 0.5
#: Fraction of the swing spent lifting (and lowering) the foot before it travels horizontally.
SWING_LIFT = 0.25


def min_jerk(s: np.ndarray | float) -> np.ndarray:
    """Minimum-jerk blend 0→1 with zero velocity and acceleration at both ends."""
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s)


def bump(s: np.ndarray | float) -> np.ndarray:
    """Smooth 0→1→0 bump on [0, 1] (64 s³(1−s)³, C2 at the ends)."""
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
    return 64.0 * s**3 * (1 - s) ** 3


def lift_profile(s: np.ndarray | float) -> np.ndarray:
    """Swing-foot height profile: min-jerk rise over the first ``SWING_LIFT`` of the swing, flat, fall."""
    return min_jerk(np.asarray(s) / SWING_LIFT) * min_jerk((1 - np.asarray(s)) / SWING_LIFT)


def envelope(t: np.ndarray, t0: float, t1: float, ramp: float) -> np.ndarray:
    """0 before t0, min-jerk up to 1 over ``ramp``, 1, min-jerk down to 0 at t1."""
    return min_jerk((t - t0) / ramp) * min_jerk((t1 - t) / ramp)


def hermite(t: np.ndarray, t0: float, t1: float, p0: float, v0: float, p1: float, v1: float) -> np.ndarray:
    """Cubic Hermite p(t) on [t0, t1] matching positions and velocities at both ends."""
    h = t1 - t0
    s = (t - t0) / h
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    return h00 * p0 + h10 * h * v0 + h01 * p1 + h11 * h * v1


@dataclass(frozen=True)
class Step:
    side: int  # 0 left, 1 right
    lift: float
    land: float


def schedule(t0: float, n_steps: int, period: float, swing: float | list[float], first: int) -> list[Step]:
    """Alternating steps; step k lifts at t0 + k·period and swings for ``swing`` (per step or scalar)."""
    sw = [swing] * n_steps if np.isscalar(swing) else list(swing)
    return [Step((first + k) % 2, t0 + k * period, t0 + k * period + float(sw[k])) for k in range(n_steps)]


def flight_intervals(steps: list[Step]) -> list[tuple[float, float]]:
    """Times when both feet are in swing: from the next liftoff to the current touchdown."""
    return [(b.lift, a.land) for a, b in itertools.pairwise(steps) if b.lift < a.land]


def place_feet(plan: Plan, steps: list[Step], style: Style, swing_h: float | list[float],
               path_xy: np.ndarray, path_yaw: np.ndarray, stance_time: float) -> None:
    """Fill the plan's foot tracks: stance placements at mid-stance of the path, min-jerk swings."""
    t = plan.t
    tmax = t[-1]
    heights = [swing_h] * len(steps) if np.isscalar(swing_h) else list(swing_h)
    z0 = float(ankle_height(0.0))
    cur = [plan.foot_pos[0, i].copy() for i in range(2)]
    cur_yaw = [float(plan.foot_yaw[0, i]) for i in range(2)]
    for k, st in enumerate(steps):
        tm = min(st.land + 0.5 * stance_time, tmax)
        j = round(tm * plan.fps)
        yaw = float(path_yaw[j])
        lat = (style.half_width if st.side == 0 else -style.half_width)
        tgt = np.array([path_xy[j, 0] - np.sin(yaw) * lat, path_xy[j, 1] + np.cos(yaw) * lat, z0])
        sel = (t > st.lift) & (t < st.land)
        s = (t[sel] - st.lift) / (st.land - st.lift)
        b = min_jerk((s - SWING_LIFT) / (1 - 2 * SWING_LIFT))[:, None]  # horizontal once the foot is up
        world = cur[st.side][:2] * (1 - b) + tgt[:2] * b
        i0 = min(round(st.lift * plan.fps), len(t) - 1)
        i1 = min(round(st.land * plan.fps), len(t) - 1)
        rel0, rel1 = cur[st.side][:2] - path_xy[i0], tgt[:2] - path_xy[i1]
        body = path_xy[sel] + rel0 * (1 - b) + rel1 * b
        w = (min_jerk(s / 0.4) * min_jerk((1 - s) / 0.4))[:, None]
        plan.foot_pos[sel, st.side, :2] = (1 - w) * world + w * body
        plan.foot_pos[sel, st.side, 2] = z0 + float(heights[k]) * lift_profile(s)
        plan.foot_pitch[sel, st.side] = SWING_PITCH * bump(s)
        # Yaw blends like the position: world-fixed near the ground, pelvis-relative mid-swing, so a
        # turning pelvis does not wind the swing hip past the stance foot's relative yaw.
        yaw_world = cur_yaw[st.side] * (1 - b[:, 0]) + yaw * b[:, 0]
        yaw_body = path_yaw[sel] + (cur_yaw[st.side] - path_yaw[i0]) * (1 - b[:, 0]) + (yaw - path_yaw[i1]) * b[:, 0]
        plan.foot_yaw[sel, st.side] = (1 - w[:, 0]) * yaw_world + w[:, 0] * yaw_body
        plan.contact[sel, st.side] = False
        after = t >= st.land
        plan.foot_pos[after, st.side] = tgt
        plan.foot_yaw[after, st.side] = yaw
        cur[st.side], cur_yaw[st.side] = tgt, yaw


def integrate_path(t: np.ndarray, env: np.ndarray, v_fwd: float, v_lat: float, yaw_rate: float,
                   yaw0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Integrate body-frame velocity (forward, lateral, yaw rate) scaled by ``env`` → xy (T,2), yaw (T,)."""
    dt = np.diff(t, prepend=t[0])
    yaw = yaw0 + np.cumsum(yaw_rate * env * dt)
    vx = (v_fwd * np.cos(yaw) - v_lat * np.sin(yaw)) * env
    vy = (v_fwd * np.sin(yaw) + v_lat * np.cos(yaw)) * env
    xy = np.stack([np.cumsum(vx * dt), np.cumsum(vy * dt)], -1)
    return xy, yaw


def hip_offsets(plan: Plan) -> np.ndarray:
    """Horizontal distance (T, 2) from each hip to its foot target."""
    yaw = plan.pelvis_rpy[:, 2]
    out = np.empty((plan.num_frames, 2))
    for side, sgn in ((0, 1.0), (1, -1.0)):
        hx = plan.pelvis_pos[:, 0] - np.sin(yaw) * sgn * HIP_HALF_WIDTH
        hy = plan.pelvis_pos[:, 1] + np.cos(yaw) * sgn * HIP_HALF_WIDTH
        out[:, side] = np.hypot(plan.foot_pos[:, side, 0] - hx, plan.foot_pos[:, side, 1] - hy)
    return out


def hip_points(plan: Plan) -> np.ndarray:
    """World positions (T, 2, 3) of the hips (pelvis pose incl. roll / pitch; left, right)."""
    rpy = plan.pelvis_rpy
    rot = quat_to_mat(rpy_quat(rpy[:, 0], rpy[:, 1], rpy[:, 2]))  # (T, 3, 3)
    local = np.array([[0.0, HIP_HALF_WIDTH, -HIP_DROP], [0.0, -HIP_HALF_WIDTH, -HIP_DROP]])
    return plan.pelvis_pos[:, None, :] + np.einsum("tij,sj->tsi", rot, local)


def reach_cap(plan: Plan, reach: float = LEG_REACH) -> np.ndarray:
    """Highest pelvis z (T, 2) that keeps each foot target within ``reach`` of its hip (current orientation)."""
    hips = hip_points(plan)
    d = plan.foot_pos - hips
    e2 = np.minimum(d[..., 0] ** 2 + d[..., 1] ** 2, (0.95 * reach) ** 2)
    drop = plan.pelvis_pos[:, None, 2] - hips[..., 2]
    return plan.foot_pos[..., 2] + drop + np.sqrt(reach**2 - e2)


def limit_swing_reach(plan: Plan, reach: float = SWING_REACH, knee: float = SWING_REACH_KNEE) -> None:
    """Pull swing-foot targets toward their hip so the hip-to-ankle distance stays below ``reach``.

    Distances under ``knee`` are kept; above it they are compressed smoothly (C1) into [knee, reach),
    so the arc stays continuous at liftoff / touchdown as long as the stance targets lie within ``knee``.
    """
    if plan.contact.all():
        return
    hips = hip_points(plan)
    d = plan.foot_pos - hips
    n = np.linalg.norm(d, axis=-1)
    span = reach - knee
    soft = knee + span * np.tanh(np.maximum(n - knee, 0.0) / span)
    scale = np.where(n > knee, soft / np.maximum(n, 1e-9), 1.0)
    w = swing_weight(plan.contact)
    plan.foot_pos[:] = hips + d * (1.0 + w * (scale - 1.0))[..., None]


def swing_weight(contact: np.ndarray, frames: int = 3) -> np.ndarray:
    """(T, 2) weight: 0 in stance, min-jerk up to 1 within ``frames`` of each liftoff / touchdown."""
    out = np.zeros(contact.shape)
    n = contact.shape[0]
    idx = np.arange(n)
    for side in range(contact.shape[1]):
        c = contact[:, side]
        last = np.maximum.accumulate(np.where(c, idx, -n))  # latest stance frame at or before i
        nxt = np.minimum.accumulate(np.where(c, idx, 2 * n)[::-1])[::-1]  # next stance frame at or after i
        gap = np.minimum(idx - last, nxt - idx).astype(np.float64)
        out[:, side] = np.where(c, 0.0, min_jerk(gap / (frames + 1)))
    return out


@dataclass(frozen=True)
class Gait:
    """Stepping parameters: step period (s), duty factor (stance fraction of a stride), swing height."""

    period: float
    duty: float
    swing_h: float
    first: int = 0

    @property
    def swing(self) -> float:
        return 2 * self.period * (1 - self.duty)

    @property
    def stance(self) -> float:
        return 2 * self.period * self.duty


def walk(style: Style, fps: float, seconds: float, family: str, gait: Gait, v_fwd: float = 0.0,
         v_lat: float = 0.0, yaw_rate: float = 0.0, heights: list[float] | None = None) -> Plan:
    """Double-support stepping along an integrated path (walk, backward, sideways, turn, circle, spin)."""
    plan = neutral_plan(style, fps, seconds, family)
    t = plan.t
    t0, tail = 0.3, 2 * gait.period + gait.swing + 0.25
    t1 = max(t0 + 1.0, seconds - tail)
    ramp = min(0.6, 0.4 * (t1 - t0))
    env = envelope(t, t0, t1, ramp)
    xy, yaw = integrate_path(t, env, v_fwd, v_lat, yaw_rate)
    n_steps = int(np.ceil((t1 - t0) / gait.period)) + 2
    steps = schedule(t0, n_steps, gait.period, gait.swing, gait.first)
    plan.pelvis_pos[:, :2] = xy
    plan.pelvis_rpy[:, 2] = yaw
    h = heights if heights is not None else [gait.swing_h] * n_steps
    place_feet(plan, steps, style, h[:n_steps] + [gait.swing_h] * max(0, n_steps - len(h)), xy, yaw, gait.stance)
    # Lateral weight shift toward the stance foot and a speed-dependent pelvis height.
    c = plan.contact.astype(float)
    shift = gaussian_filter1d(c[:, 0] - c[:, 1], sigma=max(1.0, 0.25 * gait.period * fps)) * 0.025
    plan.pelvis_pos[:, 0] += -np.sin(yaw) * shift
    plan.pelvis_pos[:, 1] += np.cos(yaw) * shift
    active = env > 0
    z_ok = reach_height(hip_offsets(plan).max(axis=1) + 0.01) - 0.01
    z_walk = min(style.stand_z, float(z_ok[active].min()) if active.any() else style.stand_z)
    z_walk = max(z_walk, MIN_WALK_Z)
    zenv = envelope(t, t0 - 0.25, steps[-1].land + 0.1, 0.45)
    bob = 0.008 * np.cos(2 * np.pi * (t - t0) / gait.period) * env
    plan.pelvis_pos[:, 2] = style.stand_z + (z_walk - style.stand_z) * zenv + bob
    plan.pelvis_rpy[:, 1] = 0.03 * abs(v_fwd) * np.sign(v_fwd) * env
    limit_swing_reach(plan)
    return plan


def run(style: Style, fps: float, seconds: float, family: str, gait: Gait, speed: float,
        accel: float = 6.0) -> Plan:
    """Straight running/jogging with ballistic flight phases between single-support stances."""
    plan = neutral_plan(style, fps, seconds, family)
    t = plan.t
    dt = 1.0 / fps
    t0 = 0.3
    walk_sw = 0.8 * gait.period
    tail = 2 * gait.period + walk_sw + 0.6
    n_run = max(3, int((seconds - tail - t0) / gait.period))
    swings = [gait.swing] * n_run + [walk_sw, walk_sw]
    steps = schedule(t0, len(swings), gait.period, swings, gait.first)
    flights = flight_intervals(steps)
    in_flight = np.zeros(len(t), dtype=bool)
    for a, b in flights:
        in_flight |= (t >= a) & (t <= b)
    # Horizontal: speed changes only in stance frames (constant velocity in flight).
    t_stop = flights[-1][1] - 2 * gait.period if flights else t0
    v_des = np.where((t > t0) & (t < t_stop), speed, 0.0)
    v = np.zeros(len(t))
    for i in range(1, len(t)):
        dv = 0.0 if in_flight[i] else float(np.clip(v_des[i] - v[i - 1], -accel * dt, accel * dt))
        v[i] = v[i - 1] + dv
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * dt)])
    xy = np.stack([x, np.zeros_like(x)], -1)
    yaw = np.zeros(len(t))
    plan.pelvis_pos[:, :2] = xy
    place_feet(plan, steps, style, gait.swing_h, xy, yaw, gait.stance)
    plan.flight = in_flight.copy()
    plan.pelvis_rpy[:, 1] = 0.04 + 0.05 * v
    # Takeoff / touchdown height: every stance target of the running phase (where the stance Hermites
    # stay at or below it) within reach of its hip, given the actual placements and the pelvis pitch.
    z_to = float(reach_height(speed * gait.stance / 2 + 0.02)) - 0.01
    if flights:
        cap = np.where(plan.contact, reach_cap(plan) - 0.005, np.inf).min(axis=1)
        run_phase = (t >= flights[0][0] - gait.stance) & (t <= flights[-1][1] + gait.stance)
        z_to = min(z_to, float(cap[run_phase].min()))
    z = _bounce(t, flights, style.stand_z, z_to, t0)
    # The stance Hermites dip below takeoff height; a deep dip bends a flat stance foot past the
    # ankle dorsiflexion limit. Floor them smoothly (C1; flights and their ends lie above the knee).
    knee = 0.01
    lo = min(MIN_WALK_Z - 0.005, z_to - knee)
    x = np.clip(z - lo, -knee, None)
    floored = lo + np.where(x >= knee, x, (x + knee) ** 2 / (4 * knee))
    plan.pelvis_pos[:, 2] = np.where(in_flight, z, floored)
    limit_swing_reach(plan)
    return plan


def _bounce(t: np.ndarray, flights: list[tuple[float, float]], z_stand: float, z_to: float, t0: float) -> np.ndarray:
    """Pelvis height: standing → Hermite → [flight parabola, stance Hermite]* → Hermite → standing."""
    z = np.full(len(t), z_stand)
    if not flights:
        return z
    v_to = [G * (b - a) / 2 for a, b in flights]
    knots: list[tuple[float, float, float, float, float, float]] = []
    knots.append((t0 - 0.25, flights[0][0], z_stand, 0.0, z_to, v_to[0]))
    for k, (a, b) in enumerate(flights):
        sel = (t >= a) & (t <= b)
        z[sel] = z_to + v_to[k] * (t[sel] - a) - 0.5 * G * (t[sel] - a) ** 2
        if k + 1 < len(flights):
            knots.append((b, flights[k + 1][0], z_to, -v_to[k], z_to, v_to[k + 1]))
    b_last = flights[-1][1]
    knots.append((b_last, b_last + 0.5, z_to, -v_to[-1], z_stand, 0.0))
    for ta, tb, pa, va, pb, vb in knots:
        sel = (t > ta) & (t < tb)
        z[sel] = hermite(t[sel], ta, tb, pa, va, pb, vb)
    return z


def jump(style: Style, fps: float, seconds: float, family: str, height: float, distance: float,
         n_jumps: int, crouch: float) -> Plan:
    """Two-footed jumps: crouch → push (Hermite) → ballistic flight → absorb → recover, repeated."""
    plan = neutral_plan(style, fps, seconds, family)
    t = plan.t
    v0 = float(np.sqrt(2 * G * height))
    tf = 2 * v0 / G
    t_crouch, t_push, t_land, t_rec = 0.45, 0.25, 0.25, 0.5
    cycle = t_crouch + t_push + tf + t_land + t_rec + 0.2
    n_jumps = max(1, min(n_jumps, int((seconds - 0.4) // cycle)))
    vx = distance / (tf + 0.5 * (t_push + t_land))
    d_push, d_land = 0.5 * vx * t_push, 0.5 * vx * t_land
    z_to = float(reach_height(d_push + 0.02)) - 0.005
    z_c = style.stand_z - crouch
    x_cur = 0.0
    ts = 0.3 + 0.5 * (seconds - 0.4 - n_jumps * cycle)
    z = plan.pelvis_pos[:, 2]
    x = plan.pelvis_pos[:, 0]
    z0 = float(ankle_height(0.0))
    for _ in range(n_jumps):
        a = ts + t_crouch
        b = a + t_push
        c = b + tf
        d = c + t_land
        e = d + t_rec
        sel = (t >= ts) & (t < a)
        z[sel] = style.stand_z - crouch * min_jerk((t[sel] - ts) / t_crouch)
        sel = (t >= a) & (t < b)
        z[sel] = hermite(t[sel], a, b, z_c, 0.0, z_to, v0)
        x[sel] = x_cur + hermite(t[sel], a, b, 0.0, 0.0, d_push, vx)
        sel = (t >= b) & (t <= c)
        z[sel] = z_to + v0 * (t[sel] - b) - 0.5 * G * (t[sel] - b) ** 2
        x[sel] = x_cur + d_push + vx * (t[sel] - b)
        plan.flight[sel] = True
        x_land = x_cur + d_push + vx * tf
        x_new = x_land + d_land
        sw = (t > b) & (t < c)
        s = (t[sw] - b) / tf
        lift = np.maximum(0.0, z[sw] - z_to) + 0.06 * bump(s)
        for side in range(2):
            plan.foot_pos[sw, side, 0] = x_cur + (x_new - x_cur) * min_jerk(s)
            plan.foot_pos[sw, side, 2] = z0 + lift
        plan.contact[sw] = False
        plan.foot_pos[t >= c, :, 0] = x_new
        sel = (t > c) & (t < d)
        z[sel] = hermite(t[sel], c, d, z_to, -v0, z_c - 0.02, 0.0)
        x[sel] = x_land + hermite(t[sel], c, d, 0.0, vx, d_land, 0.0)
        sel = (t >= d) & (t < e)
        z[sel] = z_c - 0.02 + (style.stand_z - z_c + 0.02) * min_jerk((t[sel] - d) / t_rec)
        x[t >= d] = x_new
        z[t >= e] = style.stand_z
        x_cur = x_new
        ts = e + 0.2
    # Arms swing back in the crouch and forward through the push.
    crouch_amt = np.clip((style.stand_z - z) / max(crouch, 1e-6), 0.0, 1.2)
    plan.upper[:, 3] += 0.6 * crouch_amt
    plan.upper[:, 10] += 0.6 * crouch_amt
    plan.pelvis_rpy[:, 1] = 0.25 * crouch_amt
    return plan
