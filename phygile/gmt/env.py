"""The GMT tracking environment as an rsl-rl 5.x :class:`~rsl_rl.env.VecEnv` (paper, GMT appendix; mjlab style).

One :meth:`TrackingEnv.step` is one 50 Hz control step (paper, GMT appendix "Simulation Configuration":
physics dt 0.005 s × decimation 4):

1. actions → PD joint position targets ``q* = q_origin + Δq_DR + action_scale · a`` (``Δq_DR`` is the
   per-env joint default offset of the domain randomization; ``action_scale`` a constant 0.25 rad by
   default, or a per-joint (29,) tensor such as mjlab's ``0.25 · effort_limit / stiffness``). The action
   origin ``q_origin`` is the default pose (``action_origin="default"``, the paper's ``q_default + s·a``)
   or the reference joint positions of the frame the step is scored on (``"reference"``: a residual
   around the reference, so the zero action is PD tracking of the motion). ``feedforward`` adds the
   reference's own velocity and torque to the PD law, ``τ = kp (q* − q) + kd (q̇_ref − q̇) + τ_ref``, folded
   into the position target as ``q* += (kd q̇_ref + τ_ref) / kp`` (exact for MuJoCo's position actuators up to
   their control range): ``"velocity"`` the damping term only, ``"dynamics"`` also ``τ_ref``, the reference's
   inverse-dynamics torques with the ground's wrench shared over its stance feet
   (:mod:`phygile.robot.dynamics`); ``"none"`` (the paper's plain PD) neither;
2. due pushes (DR), one simulator step (``MujocoBatchSim`` on the CPU, ``MujocoWarpSim`` on a GPU: ``backend``);
3. reference time advances by one control step per env (frame = start frame + steps · dt · fps);
4. rewards (paper, GMT appendix reward table), terminations and time-outs. Time-outs are the 10 s episode
   limit **and** the end of the reference clip (the MDP's ``motion_ended``); they are reported in
   ``extras["time_outs"]`` so PPO bootstraps them. Envs whose simulation diverged (the backend already
   reset them to a fallback state) are counted, get reward 0 and are done (not a time-out);
5. the episode hooks (the sampler's optional ``observe``, then ``episode_hooks``) get the episodes that ended (clip, mean MPJPE, success = not a
   failure), once per step; done envs are reset (unless ``auto_reset=False``: execution of one reference, the caller stops) by
   reference state initialization: (clip, frame) from the sampler, the sim put
   exactly on that reference state (``ref_to_sim_state`` → ``sim.reset``), push timers restarted;
6. observations of the new state (policy 616, critic 748, future (5, 65)), as a ``TensorDict``; with
   ``route_width`` > 0 also ``route`` (E, route_width): the clip's difficulty level (``clip_levels``; 0
   unknown), the clip's index, the rest zeros: slots a mixture-of-experts actor fills with the routing it used
   (:mod:`phygile.gmt.moe`), so that the rollout storage keeps it with the sample.

Everything is batched; the random streams (DR parameters/pushes, reset sampling, observation noise) come
from generators seeded by ``seed``, so two envs with the same seed produce identical rollouts.
"""

from __future__ import annotations

from typing import Any

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from phygile.gmt.config import ROUTE_CLIP, ROUTE_LEVEL, ROUTE_SLOTS, GMTConfig, GMTIndices
from phygile.gmt.mdp import compute_observations, compute_rewards, compute_terminations, height_offsets, tracking_errors
from phygile.gmt.motion_lib import MotionLibrary, MotionSampler, RefState, UniformSampler, ref_to_sim_state
from phygile.robot.g1 import G1, NUM_DOF
from phygile.sim import make_sim
from phygile.sim.randomization import DomainRandConfig, DomainRandomizer
from phygile.sim.state import SimState

Tensor = torch.Tensor
#: where an action of zero puts the PD targets (see the module docstring, step 1)
ACTION_ORIGINS = ("default", "reference")
#: what the PD law adds from the reference (see the module docstring, step 1)
FEEDFORWARD = ("none", "velocity", "dynamics")


def routing_log(route: Tensor) -> dict[str, Tensor]:
    """``Routing/expert_<j>``: expert j's share of the candidate slots over the envs (the ``route`` slots a MoE
    actor filled, :mod:`phygile.gmt.moe`); empty while the slots are unfilled."""
    cand = route[:, ROUTE_SLOTS:-1]
    total = cand.sum()
    if float(total) <= 0:
        return {}
    share = cand.sum(0) / total
    return {f"Routing/expert_{j}": share[j] for j in range(cand.shape[1])}


class TrackingEnv(VecEnv):
    """Batched G1 motion tracking (rsl-rl ``VecEnv``) on :class:`MujocoBatchSim` or :class:`MujocoWarpSim` (``backend``).

    ``sampler`` picks (clip, start frame) at resets (default :class:`UniformSampler`, clip ∝ duration if
    ``cfg.motion.weight_by_duration``). ``extras["log"]`` holds per-step means: ``Reward/<term>``,
    ``Metrics/mpjpe`` (m), ``Metrics/diverged`` (count), ``Metrics/episode_length`` (s, of episodes that
    ended this step; absent when none ended) and ``Termination/<reason>`` (fraction of envs).
    """

    def __init__(self, robot: G1, motion_lib: MotionLibrary, cfg: GMTConfig, num_envs: int,
                 domain_rand: DomainRandConfig, seed: int = 0, device: str | torch.device = "cpu",
                 sampler: MotionSampler | None = None, action_scale: float | Tensor = 0.25,
                 nthread: int = 0, action_origin: str = "default", auto_reset: bool = True,
                 clip_levels: Tensor | None = None, route_width: int = 0, backend: str = "mujoco_batch",
                 feedforward: str = "none") -> None:
        if action_origin not in ACTION_ORIGINS:
            raise ValueError(f"action_origin: one of {ACTION_ORIGINS}, got {action_origin!r}")
        if feedforward not in FEEDFORWARD:
            raise ValueError(f"feedforward: one of {FEEDFORWARD}, got {feedforward!r}")
        self.action_origin, self.feedforward = action_origin, feedforward
        self.auto_reset = bool(auto_reset)
        self.robot, self.motion_lib, self.cfg = robot, motion_lib, cfg
        self.num_envs = int(num_envs)
        self.num_actions = NUM_DOF
        self.device = torch.device(device)
        self.sim = make_sim(backend, robot, self.num_envs, nthread=nthread, device=self.device)
        self.dt = self.sim.dt
        self.max_episode_length = round(cfg.terminations.episode_length_s / self.dt)
        self.domain_rand = DomainRandomizer(domain_rand, self.sim, seed=seed)
        self.generator = torch.Generator(device=self.device).manual_seed(int(seed) + 1)
        self.sampler: MotionSampler = sampler or UniformSampler(motion_lib, cfg.motion.weight_by_duration)
        # hooks on the episodes that ended each step (clip, mean MPJPE, success): the sampler's ``observe`` (adaptive
        # sampling, phygile.gmt.adaptive) and any appended (the level curriculum); called once per step, also when
        # none ended
        self.episode_hooks: list[Any] = [h for h in (getattr(self.sampler, "observe", None),) if h is not None]
        self.idx = GMTIndices.from_robot(robot, cfg, self.device)
        self.joint_offset = self.domain_rand.joint_offset
        self.action_scale = torch.as_tensor(action_scale, dtype=torch.float32, device=self.device)
        self.default_targets = self.idx.default_dof + self.joint_offset  # (E, 29)
        kp, kd = (torch.as_tensor(g, dtype=torch.float32, device=self.device) for g in robot.actuator_gains)
        self._kp, self._kd = kp, kd
        self._ref_torques = motion_lib.joint_torques() if feedforward == "dynamics" else None
        self._offsets = cfg.obs.command_offsets
        self.route_width = int(route_width)
        n_clips = int(motion_lib.lengths.shape[0])
        levels = torch.zeros(n_clips) if clip_levels is None else torch.as_tensor(clip_levels, dtype=torch.float32)
        if levels.shape != (n_clips,):
            raise ValueError(f"clip_levels: one level per clip of the library ({n_clips}), got {tuple(levels.shape)}")
        self.clip_levels = levels.to(self.device)
        self._frames_per_step = motion_lib.fps * self.dt

        e, long = self.num_envs, {"dtype": torch.long, "device": self.device}
        self.episode_length_buf = torch.zeros(e, **long)
        self.clip = torch.zeros(e, **long)
        self.start_frame = torch.zeros(e, **long)
        self.actions = torch.zeros(e, NUM_DOF, device=self.device)
        self.prev_actions = torch.zeros_like(self.actions)
        self.episode_error = torch.zeros(e, device=self.device)  # sum of the episode's per-step MPJPE (m)
        start = self.sim.state()
        self._reset_qpos = start.qpos.double()  # (E, 36) each env's episode start: the divergence fallback
        self._reset_qvel = start.qvel.double()
        self.num_diverged = 0
        self._obs: TensorDict
        self.reset()

    # -- reference ------------------------------------------------------------------------------
    @property
    def frame(self) -> Tensor:
        """(E,) current reference frame of every env (start frame + elapsed control steps)."""
        return self._frame_after(self.episode_length_buf)

    def _frame_after(self, steps: Tensor) -> Tensor:
        """(E,) the reference frame ``steps`` control steps into each env's episode."""
        return self.start_frame + torch.round(steps.to(torch.float64) * self._frames_per_step).long()

    def motion_ended(self) -> Tensor:
        """(E,) bool: the reference reached its clip's last frame."""
        return self.frame >= self.motion_lib.lengths[self.clip] - 1

    def reference(self) -> RefState:
        """(E, ...) reference at the current frame."""
        return self.motion_lib.frames(self.clip, self.frame)

    def _command(self) -> RefState:
        return self.motion_lib.command_frames(self.clip, self.frame, self._offsets)

    # -- resets ---------------------------------------------------------------------------------
    def reset_envs(self, env_ids: Tensor) -> None:
        """Reference state initialization of ``env_ids``: sample (clip, frame), put the sim on that reference."""
        ids = env_ids.to(self.device).long().reshape(-1)
        n = int(ids.numel())
        if n == 0:
            return
        clip, frame = self.sampler.sample(n, generator=self.generator)
        clip, frame = clip.to(self.device), frame.to(self.device)
        self.clip[ids], self.start_frame[ids] = clip, frame
        init = ref_to_sim_state(self.motion_lib.frames(clip, frame))
        qpos, qvel = self.domain_rand.reset_state(init.qpos.double(), init.qvel.double())
        self.sim.reset(ids, qpos, qvel)
        self._reset_qpos[ids], self._reset_qvel[ids] = qpos, qvel
        self.sim.set_fallback_state(self._reset_qpos, self._reset_qvel)  # divergence → back to this start
        self.domain_rand.pushes.reset(ids.cpu())
        self.episode_length_buf[ids] = 0
        self.episode_error[ids] = 0.0
        self.actions[ids] = 0.0
        self.prev_actions[ids] = 0.0

    def set_state(self, env_ids: Tensor, qpos: Tensor, qvel: Tensor, actions: Tensor | None = None) -> TensorDict:
        """Continue ``env_ids`` from a given simulator state (e.g. where an executed prefix ended) instead of the
        reference's: qpos (n, 36), qvel (n, 35), last actions (n, 29; default 0). The reference clock is kept
        (the envs track their clip from its current frame). Returns the new observations."""
        ids = env_ids.to(self.device).long().reshape(-1)
        q = torch.as_tensor(qpos, dtype=torch.float64).reshape(-1, 36).to(self.device)
        v = torch.as_tensor(qvel, dtype=torch.float64).reshape(-1, 35).to(self.device)
        self.sim.reset(ids, q, v)
        self._reset_qpos[ids], self._reset_qvel[ids] = q, v
        self.sim.set_fallback_state(self._reset_qpos, self._reset_qvel)
        a = torch.zeros(len(ids), NUM_DOF) if actions is None else torch.as_tensor(actions, dtype=torch.float32)
        self.actions[ids] = a.to(self.device).reshape(-1, NUM_DOF)
        self.prev_actions[ids] = self.actions[ids]
        self._obs = self._observe(self.sim.state())
        return self._obs

    def reset(self) -> TensorDict:
        """Reset every env and return the observations."""
        self.reset_envs(torch.arange(self.num_envs, device=self.device))
        self._obs = self._observe(self.sim.state())
        return self._obs

    def _observe(self, state: SimState) -> TensorDict:
        obs = compute_observations(state, self._command(), self.actions, self.idx, self.cfg.obs,
                                   generator=self.generator)
        if self.route_width > 0:  # routing context: the clip's level and index, then slots the actor fills
            route = torch.zeros(self.num_envs, self.route_width, device=self.device)
            route[:, ROUTE_LEVEL] = self.clip_levels[self.clip]
            route[:, ROUTE_CLIP] = self.clip.to(route.dtype)
            obs["route"] = route
        return TensorDict(obs, batch_size=[self.num_envs], device=self.device)

    # -- VecEnv ---------------------------------------------------------------------------------
    def get_observations(self) -> TensorDict:
        return self._obs

    def targets(self, actions: Tensor) -> Tensor:
        """(E, 29) PD joint position targets of ``actions`` (around the action origin, plus the feedforward)."""
        scored = self.action_origin == "reference" or self.feedforward != "none"
        nxt = self._frame_after(self.episode_length_buf + 1) if scored else None  # the step's scored frame
        origin = self.default_targets
        if self.action_origin == "reference":
            origin = self.motion_lib.joint_pos(self.clip, nxt) + self.joint_offset
        q = origin + self.action_scale * actions
        if self.feedforward == "none":
            return q
        ff = self._kd * self.motion_lib.joint_vel(self.clip, nxt)
        if self._ref_torques is not None:
            ff = ff + self._ref_torques[self.motion_lib.rows(self.clip, nxt)]
        return q + ff / self._kp

    def step(self, actions: Tensor) -> tuple[TensorDict, Tensor, Tensor, dict[str, Any]]:
        actions = actions.to(self.device, torch.float32)
        # copy into the persistent buffers (never rebind: tensors made under torch.inference_mode, as in
        # rsl-rl's rollout, could not be updated in place outside it later)
        self.prev_actions.copy_(self.actions)
        self.actions.copy_(actions)
        self.domain_rand.push()
        state, diverged = self.sim.step(self.targets(actions))
        self.episode_length_buf += 1

        ref = self.reference()
        reward, terms = compute_rewards(state, ref, self.actions, self.prev_actions, self.idx, self.cfg.rewards,
                                        self.dt)
        terminated, time_out, reasons = compute_terminations(state, ref, self.idx, self.cfg.terminations,
                                                             self.motion_ended())
        time_out = (time_out | (self.episode_length_buf >= self.max_episode_length)) & ~terminated
        ok = ~diverged
        reward = torch.where(ok, reward, torch.zeros_like(reward))
        terminated = terminated | diverged
        time_out = time_out & ok
        dones = terminated | time_out
        errors = tracking_errors(state, ref, self.idx)
        err = errors["mpjpe"]
        n_div = int(diverged.sum())
        self.num_diverged += n_div
        self.episode_error += torch.where(ok, err, torch.zeros_like(err))

        log: dict[str, Tensor | float] = {f"Reward/{k}": v.mean() for k, v in terms.items()}
        okf = ok.float()
        log["Metrics/mpjpe"] = (err * okf).sum() / okf.sum().clamp_min(1.0)
        log["Metrics/diverged"] = float(n_div)
        if self.route_width > 0:  # the routing a MoE actor wrote into the observation it acted on (its curves)
            log.update(routing_log(self._obs["route"]))
        for k, v in reasons.items():
            log[f"Termination/{k}"] = v.float().mean()
        if bool(dones.any()):
            log["Metrics/episode_length"] = self.episode_length_buf[dones].float().mean() * self.dt
        extras: dict[str, Any] = {"time_outs": time_out, "log": log, "mpjpe": err, "diverged": diverged,
                                  "errors": errors, "reward_terms": terms, "reasons": reasons,
                                  "terminated": terminated, "episode_length": self.episode_length_buf.clone(),
                                  "height_offsets": height_offsets(state, ref, self.idx)}

        done_ids = dones.nonzero().reshape(-1)
        if self.episode_hooks:  # success: ended without a failure (a time-out or the clip's end)
            steps = self.episode_length_buf[done_ids].clamp_min(1).to(self.episode_error.dtype)
            ended = (self.clip[done_ids], self.episode_error[done_ids] / steps, time_out[done_ids])
            for hook in self.episode_hooks:
                hook(*ended)
        if self.auto_reset and done_ids.numel():
            self.reset_envs(done_ids)
            state = self.sim.state()
        self._obs = self._observe(state)
        return self._obs, reward, dones, extras
