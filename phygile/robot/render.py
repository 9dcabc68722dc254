"""Offscreen rendering of G1 motions with MuJoCo: a lit preview scene, a following camera, contact markers, a
fading root trail and an optional translucent *ghost* (e.g. the reference motion of a tracking rollout).

The scene is built on a **copy** of the robot's ``MjSpec`` (:func:`render_spec`), compiled into a model used only
for drawing: gradient skybox, checker floor, a shadow-casting key light and a fill light, and meshes simplified by
vertex clustering (``mesh_cell``; Menagerie's G1 has 393k triangles: 0.37 s a frame in software GL, 0.2 s simplified).
The physics model (``robot.model``) is never touched. Every frame is a pure function of the motion and
:class:`RenderConfig`, so the same motion gives the same pixels.

Needs a headless GL backend chosen before ``mujoco`` is imported (:func:`phygile.core.gl.select_gl_backend`);
when none works, :class:`RenderUnavailable` explains what to install. GIF (Pillow) and MP4 (imageio-ffmpeg, pinned
in ``requirements.lock``) are written from the same frames by :func:`write_animation`.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from phygile.core.gl import GL_HELP
from phygile.core.params import bounded, from_params

#: sole-contact thresholds of the markers (the skating metric's, :mod:`phygile.robot.floor`)
CONTACT_HEIGHT = 0.05  # m above the floor
SLIDE_SPEED = 0.5  # m/s horizontal sole speed above which a near-floor foot counts as sliding
PLANTED_RGBA = (0.1, 0.8, 0.3, 0.9)
SLIDING_RGBA = (0.95, 0.15, 0.1, 0.9)
TRAIL_RGB = (0.15, 0.45, 0.95)


class RenderUnavailable(RuntimeError):
    """No usable headless GL backend, or no video writer for the requested format."""


@dataclass
class RenderConfig:
    """How a motion is drawn (``params.yaml: previews`` carries the same keys for the contact sheets)."""

    width: int = bounded(640, ge=16, le=4096)
    height: int = bounded(480, ge=16, le=4096)
    azimuth: float = 135.0  # deg, camera heading around the robot
    elevation: float = bounded(-15.0, ge=-89.0, le=89.0)  # deg, negative looks down
    distance: float = bounded(3.2, gt=0)  # m from the look-at point
    lookat_z: float = 0.65  # m, height of the look-at point (x, y follow the pelvis)
    follow_time_s: float = bounded(0.3, ge=0)  # critically damped camera time constant (0: rigid follow)
    shadows: bool = True
    contacts: bool = True  # sole markers: green planted, red sliding
    trail_s: float = bounded(2.0, ge=0)  # seconds of fading root trail (0: none)
    mesh_cell: float = bounded(0.006, ge=0, le=0.03)  # m, vertex-clustering cell of the render meshes (0: full)
    ghost_rgba: tuple[float, ...] = (1.0, 0.55, 0.1, 0.35)

    def __post_init__(self) -> None:
        self.ghost_rgba = tuple(float(v) for v in self.ghost_rgba)
        if len(self.ghost_rgba) != 4 or not all(0.0 <= v <= 1.0 for v in self.ghost_rgba):
            raise ValueError(f"ghost_rgba must be 4 numbers in [0, 1], got {self.ghost_rgba}")

    @classmethod
    def from_params(cls, p: dict[str, Any] | None, where: str = "render") -> RenderConfig:
        return from_params(cls, p, where)


# -- pure geometry ---------------------------------------------------------------------------------------------
def decimate_mesh(verts: np.ndarray, faces: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex clustering: vertices in the same ``cell``-sized voxel merge into their mean; faces that collapse
    (two corners in one voxel) or repeat are dropped. Deterministic; ``cell <= 0`` returns the inputs."""
    verts = np.asarray(verts, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if cell <= 0 or len(verts) == 0:
        return verts, faces
    keys = np.floor(verts / cell).astype(np.int64)
    _, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    count = np.bincount(inv)
    merged = np.zeros((len(count), 3))
    np.add.at(merged, inv, verts)
    merged /= count[:, None]
    f = inv[faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    return merged, f[np.sort(first)]


def _quat_mat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = (float(v) for v in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _damped_pass(x: np.ndarray, dt: float, tau: float) -> np.ndarray:
    """One causal pass of a critically damped spring following ``x`` (exact for a target held over each step)."""
    omega = 1.0 / tau
    decay = float(np.exp(-omega * dt))
    p, v = x[0].astype(np.float64).copy(), np.zeros(x.shape[1])
    out = np.empty_like(x, dtype=np.float64)
    for i, target in enumerate(x):
        e = p - target
        tmp = (v + omega * e) * dt
        v = (v - omega * tmp) * decay
        p = target + (e + tmp) * decay
        out[i] = p
    return out


def follow_camera(targets: np.ndarray, dt: float, time_s: float) -> np.ndarray:
    """Smoothed look-at points (T, D) of ``targets`` (T, D): a critically damped spring run forward and then
    backward (zero phase, so the camera neither lags nor overshoots a steady walk). Both ends are extended along
    the motion's mean velocity of their first / last 0.25 s, so the passes start settled. ``time_s == 0``: no
    smoothing."""
    x = np.asarray(targets, dtype=np.float64)
    if time_s <= 0 or len(x) < 2:
        return x.copy()
    pad = int(np.ceil(10 * time_s / dt))
    w = max(1, min(len(x) - 1, round(0.25 / dt)))
    k = np.arange(pad, 0, -1)[:, None]
    head = x[0] - k * (x[w] - x[0]) / w
    tail = x[-1] + k[::-1] * (x[-1] - x[-1 - w]) / w
    ext = np.concatenate([head, x, tail])
    out = _damped_pass(_damped_pass(ext, dt, time_s)[::-1], dt, time_s)[::-1]
    return out[pad : pad + len(x)].copy()


def sole_states(soles: np.ndarray, fps: float, height: float = CONTACT_HEIGHT,
                speed: float = SLIDE_SPEED) -> np.ndarray:
    """Per frame and foot (T, F): 0 in the air, 1 planted (within ``height`` of the floor and slower than
    ``speed`` horizontally), 2 sliding (near the floor and faster). ``soles`` (T, F, 3) world sole points."""
    soles = np.asarray(soles, dtype=np.float64)
    near = soles[..., 2] < height
    if len(soles) < 2:
        return near.astype(np.int8)
    v = np.gradient(soles[..., :2], axis=0) * fps
    fast = np.linalg.norm(v, axis=-1) > speed
    return np.where(near, np.where(fast, 2, 1), 0).astype(np.int8)


def trail_points(root_xy: np.ndarray, frame: int, fps: float, trail_s: float, max_points: int = 40) -> np.ndarray:
    """The root trail behind ``frame``: up to ``max_points`` (x, y, alpha) rows, oldest first, alpha fading
    from 0 (``trail_s`` ago) to 1 (now)."""
    n = round(trail_s * fps)
    if n < 1 or frame < 1:
        return np.zeros((0, 3))
    start = max(0, frame - n)
    idx = np.unique(np.linspace(start, frame, min(max_points, frame - start + 1)).round().astype(int))
    alpha = 1.0 - (frame - idx) / max(n, 1)
    return np.column_stack([np.asarray(root_xy, dtype=np.float64)[idx, :2], alpha])


# -- the render model ------------------------------------------------------------------------------------------
def _mesh_in_file_frame(m: Any, i: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces of compiled mesh ``i`` mapped back into its file's frame (the compiler centres meshes at
    their centroid and principal axes, ``mesh_pos`` / ``mesh_quat``), so a spec mesh built from them lines up with
    the spec's geom poses."""
    a, n = m.mesh_vertadr[i], m.mesh_vertnum[i]
    fa, fn = m.mesh_faceadr[i], m.mesh_facenum[i]
    verts = m.mesh_vert[a : a + n].astype(np.float64) @ _quat_mat(m.mesh_quat[i]).T + m.mesh_pos[i]
    return verts, m.mesh_face[fa : fa + fn].astype(np.int64)


def render_spec(robot: Any, cfg: RenderConfig | None = None) -> Any:
    """A copy of ``robot.spec`` dressed for previews (skybox, checker floor, lights, shadows, simplified meshes).
    Only world-level assets and lights are added, so its qpos layout is the robot's."""
    import mujoco

    cfg = cfg or RenderConfig()
    spec = robot.spec.copy()
    m = robot.model
    meshes = []
    for i in range(m.nmesh):
        full = _mesh_in_file_frame(m, i)
        verts, faces = decimate_mesh(*full, cfg.mesh_cell)
        meshes.append((m.mesh(i).name, *(full if len(faces) < 4 else (verts, faces))))  # tiny meshes stay whole
    for name, verts, faces in meshes:
        spec.delete(spec.mesh(name))
        spec.add_mesh(name=name, uservert=verts.reshape(-1).tolist(), userface=np.asarray(faces).reshape(-1).tolist())

    spec.add_texture(name="preview_sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, rgb1=[0.62, 0.76, 0.93], rgb2=[0.93, 0.95, 0.97],
                     width=256, height=1536)
    spec.add_texture(name="preview_checker", type=mujoco.mjtTexture.mjTEXTURE_2D,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, rgb1=[0.86, 0.87, 0.88], rgb2=[0.68, 0.71, 0.74],
                     width=200, height=200, mark=mujoco.mjtMark.mjMARK_EDGE, markrgb=[0.42, 0.45, 0.5])
    mat = spec.add_material(name="preview_floor", texrepeat=[1.0, 1.0], texuniform=True, reflectance=0.0)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "preview_checker"
    floor = spec.geom("floor")
    if floor is None:  # robot.cfg.add_floor is off: a floor to look at, colliding with nothing
        floor = spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, contype=0, conaffinity=0)
    floor.size = [0.0, 0.0, 0.05]
    floor.material = "preview_floor"
    floor.rgba = [1.0, 1.0, 1.0, 1.0]

    for light in list(spec.lights):  # the MJCF's own lights (Menagerie's G1 has one): replaced by the rig below
        spec.delete(light)
    # key light: directional, 4 m above and beside the robot, following its centre of mass (the shadow map covers
    # shadowclip * extent around the light's target, so a fixed light would lose the shadow on a long walk)
    spec.worldbody.add_light(name="preview_key", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, pos=[1.5, 1.0, 4.0],
                             dir=[-1.5, -1.0, -4.0], mode=mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM,
                             castshadow=cfg.shadows, diffuse=[0.55, 0.55, 0.52], specular=[0.2, 0.2, 0.2],
                             ambient=[0.0, 0.0, 0.0])
    spec.worldbody.add_light(name="preview_fill", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, pos=[0, 0, 10],
                             dir=[0.5, 0.6, -0.6], castshadow=False, diffuse=[0.15, 0.16, 0.18],
                             specular=[0.0, 0.0, 0.0])
    vis = spec.visual
    vis.headlight.ambient = [0.25, 0.25, 0.26]
    vis.headlight.diffuse = [0.15, 0.15, 0.15]
    vis.headlight.specular = [0.05, 0.05, 0.05]
    vis.quality.shadowsize = 2048
    vis.map.shadowscale = 0.5
    vis.map.shadowclip = 2.0
    vis.map.znear = 0.1  # x extent: a tighter depth range than the default keeps shadow acne off the floor
    vis.map.zfar = 50.0
    vis.global_.offwidth = max(cfg.width, vis.global_.offwidth)
    vis.global_.offheight = max(cfg.height, vis.global_.offheight)
    return spec


def _pose(m: Any, d: Any) -> None:
    """Body, geom, light and camera poses of ``d.qpos`` (``mj_kinematics`` leaves the lights unplaced)."""
    import mujoco

    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    mujoco.mj_camlight(m, d)


class MotionRenderer:
    """Draws motions of ``robot`` in the preview scene. Use as a context manager (frees the GL context).

    Raises:
        RenderUnavailable: no headless GL backend works (message says what to install).
    """

    def __init__(self, robot: Any, cfg: RenderConfig | None = None) -> None:
        import mujoco

        self.robot = robot
        self.cfg = cfg or RenderConfig()
        self.model = render_spec(robot, self.cfg).compile()
        try:
            self._renderer = mujoco.Renderer(self.model, height=self.cfg.height, width=self.cfg.width)
        except Exception as e:  # no display / no GL library
            raise RenderUnavailable(f"{GL_HELP} ({type(e).__name__}: {e})") from None
        self._data = mujoco.MjData(self.model)
        self._ghost = mujoco.MjData(self.model)
        self._opt = mujoco.MjvOption()
        self._pert = mujoco.MjvPerturb()
        self._cam = mujoco.MjvCamera()
        self._feet = [robot.body_id(n) for n in ("left_ankle_roll_link", "right_ankle_roll_link")]

    def __enter__(self) -> MotionRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None

    # -- one frame ---------------------------------------------------------------------------------------------
    def render(self, qpos: np.ndarray, lookat: Sequence[float] | None = None, ghost_qpos: np.ndarray | None = None,
               soles: np.ndarray | None = None, sole_state: np.ndarray | None = None,
               trail: np.ndarray | None = None) -> np.ndarray:
        """RGB frame (H, W, 3) uint8 of one pose ``qpos`` (36,), optionally with a translucent ghost pose,
        sole markers (``soles`` (F, 3) with :func:`sole_states` codes) and trail rows (x, y, alpha)."""
        import mujoco

        if self._renderer is None:
            raise RuntimeError("MotionRenderer is closed")
        m, d = self.model, self._data
        d.qpos[:] = np.asarray(qpos, dtype=np.float64)
        _pose(m, d)
        cam = self._cam
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = lookat if lookat is not None else (d.qpos[0], d.qpos[1], self.cfg.lookat_z)
        cam.distance, cam.elevation, cam.azimuth = self.cfg.distance, self.cfg.elevation, self.cfg.azimuth
        # twice: mjv_updateScene places the headlight from the scene's camera *before* updating that camera, so a
        # single call would light this frame from the previous frame's viewpoint (frames would depend on history)
        self._renderer.update_scene(d, camera=cam, scene_option=self._opt)
        self._renderer.update_scene(d, camera=cam, scene_option=self._opt)
        scn = self._renderer.scene
        if ghost_qpos is not None:
            self._ghost.qpos[:] = np.asarray(ghost_qpos, dtype=np.float64)
            _pose(m, self._ghost)
            first = scn.ngeom
            mujoco.mjv_addGeoms(m, self._ghost, self._opt, self._pert, mujoco.mjtCatBit.mjCAT_DYNAMIC, scn)
            for i in range(first, scn.ngeom):
                g = scn.geoms[i]
                g.rgba[:] = self.cfg.ghost_rgba
                g.matid = -1
                g.segid = -1
        if trail is not None:
            for a, b in itertools.pairwise(trail):
                self._connector(scn, (a[0], a[1], 0.004), (b[0], b[1], 0.004), 0.018, (*TRAIL_RGB, 0.85 * b[2]))
        if soles is not None and sole_state is not None:
            for p, s in zip(soles, sole_state, strict=True):
                if s:
                    rgba = PLANTED_RGBA if s == 1 else SLIDING_RGBA
                    self._geom(scn, mujoco.mjtGeom.mjGEOM_CYLINDER, (0.07, 0.07, 0.003), (p[0], p[1], 0.004), rgba)
        return self._renderer.render().copy()

    @staticmethod
    def _geom(scn: Any, kind: int, size: Sequence[float], pos: Sequence[float], rgba: Sequence[float]) -> Any:
        import mujoco

        if scn.ngeom >= scn.maxgeom:
            return None
        g = scn.geoms[scn.ngeom]
        mujoco.mjv_initGeom(g, kind, np.asarray(size, float), np.asarray(pos, float), np.eye(3).reshape(-1),
                            np.asarray(rgba, np.float32))
        # mjv_initGeom leaves these as the scene slot holds them: memory of an earlier frame's geom or, for a slot
        # never used, whatever the allocator returned (it varies between processes: material, shadow casting and
        # transparency of the markers, hence a few different pixels in some runs); set every one of them
        g.matid, g.segid, g.objid, g.camdist = -1, -1, -1, 0.0
        g.objtype, g.category = mujoco.mjtObj.mjOBJ_UNKNOWN, mujoco.mjtCatBit.mjCAT_DECOR
        g.transparent, g.castshadow = 0, 0
        scn.ngeom += 1
        return g

    def _connector(self, scn: Any, a: Sequence[float], b: Sequence[float], width: float,
                   rgba: Sequence[float]) -> None:
        import mujoco

        if np.allclose(a, b):
            return
        g = self._geom(scn, mujoco.mjtGeom.mjGEOM_CAPSULE, (0, 0, 0), (0, 0, 0), rgba)
        if g is not None:
            mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, width, np.asarray(a, float), np.asarray(b, float))

    # -- a whole motion ----------------------------------------------------------------------------------------
    def camera_path(self, qpos: np.ndarray, fps: float) -> np.ndarray:
        """Look-at points (T, 3): the pelvis x, y smoothed by :func:`follow_camera`, at ``lookat_z``."""
        xy = follow_camera(np.asarray(qpos)[:, :2], 1.0 / fps, self.cfg.follow_time_s)
        return np.column_stack([xy, np.full(len(xy), self.cfg.lookat_z)])

    def soles(self, qpos: np.ndarray) -> np.ndarray:
        """World sole-centre points (T, 2, 3) of both feet (forward kinematics of the robot's own model)."""
        from phygile.robot.floor import sole_points
        from phygile.robot.kinematics import forward_kinematics

        kin = forward_kinematics(self.robot, np.asarray(qpos, dtype=np.float64))
        return sole_points(self.robot, kin.xpos, kin.xmat)

    def render_motion(self, qpos: np.ndarray, fps: float, ghost_qpos: np.ndarray | None = None,
                      frames: Sequence[int] | None = None, every: int = 1) -> list[np.ndarray]:
        """Frames of a motion ``qpos`` (T, 36) at ``fps``: every ``every``-th row, or exactly the rows ``frames``;
        ``ghost_qpos`` (T, 36) is drawn translucent in the same frames (e.g. the reference of a rollout)."""
        qpos = np.asarray(qpos, dtype=np.float64)
        if qpos.ndim != 2 or qpos.shape[1] != self.model.nq:
            raise ValueError(f"qpos: expected (T, {self.model.nq}), got {qpos.shape}")
        if ghost_qpos is not None and np.shape(ghost_qpos) != qpos.shape:
            raise ValueError(f"ghost_qpos {np.shape(ghost_qpos)} and qpos {qpos.shape} differ")
        rows = list(range(0, len(qpos), max(1, int(every)))) if frames is None else [int(i) for i in frames]
        lookat = self.camera_path(qpos, fps)
        soles = self.soles(qpos) if self.cfg.contacts else None
        state = sole_states(soles, fps) if soles is not None else None
        out = []
        for i in rows:
            trail = trail_points(qpos[:, :2], i, fps, self.cfg.trail_s) if self.cfg.trail_s > 0 else None
            out.append(self.render(qpos[i], lookat[i], None if ghost_qpos is None else ghost_qpos[i],
                                   None if soles is None else soles[i], None if state is None else state[i], trail))
        return out


def render_frames(robot: Any, qpos: np.ndarray, width: int = 640, height: int = 480, every: int = 1,
                  fps: float = 50.0, cfg: RenderConfig | None = None,
                  ghost_qpos: np.ndarray | None = None) -> list[np.ndarray]:
    """RGB frames (H, W, 3) uint8 of the robot at each ``every``-th qpos row (``fps``: the rows' rate), in the
    lit preview scene with the camera following the pelvis. ``cfg`` overrides everything but the size."""
    from dataclasses import replace

    cfg = replace(cfg or RenderConfig(), width=int(width), height=int(height))
    with MotionRenderer(robot, cfg) as r:
        return r.render_motion(qpos, fps, ghost_qpos=ghost_qpos, every=every)


# -- files -----------------------------------------------------------------------------------------------------
def write_animation(frames: list[np.ndarray], path: str | Path, fps: float) -> None:
    """Write ``frames`` as a GIF (Pillow) or an MP4 (H.264 through imageio-ffmpeg), atomically and
    deterministically (no timestamps in the file; the same frames give the same bytes)."""
    from phygile.core.io import atomic_path

    path = Path(path)
    if not frames:
        raise ValueError(f"{path}: no frames to write")
    suffix = path.suffix.lower()
    if suffix == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        with atomic_path(path) as tmp:
            images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                           duration=round(1000 / fps), loop=0)
        return
    if suffix == ".mp4":
        try:
            import imageio_ffmpeg
        except ImportError:
            raise RenderUnavailable("writing .mp4 needs imageio-ffmpeg (requirements.lock; `make install`); "
                                    "use .gif") from None
        h, w = frames[0].shape[:2]
        with atomic_path(path) as tmp:
            writer = imageio_ffmpeg.write_frames(
                str(tmp), (w, h), fps=float(fps), codec="libx264", pix_fmt_out="yuv420p", quality=None,
                bitrate=None, macro_block_size=2, ffmpeg_log_level="error",
                output_params=["-crf", "20", "-preset", "medium", "-threads", "1", "-fflags", "+bitexact",
                               "-flags:v", "+bitexact", "-map_metadata", "-1", "-f", "mp4"])
            writer.send(None)
            for f in frames:
                if f.shape[:2] != (h, w):
                    raise ValueError(f"{path}: frame of size {f.shape[:2]} among frames of {(h, w)}")
                writer.send(np.ascontiguousarray(f, dtype=np.uint8))
            writer.close()
        return
    raise ValueError(f"{path}: unsupported extension {path.suffix!r} (use .gif or .mp4)")
