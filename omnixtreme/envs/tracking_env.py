"""TrackingEnv: the G1 motion-tracking task as an rsl-rl VecEnv over a batched MuJoCo-Warp Simulator.

One control step (all worlds at once, static shapes, no host syncs):
  action -> q_target = q0 + scale a (- calibration offset) -> pushes -> sim.step() (physics + actuator law)
  -> advance the reference frame -> EnvState -> terminations, rewards, logs -> masked reset of done worlds
  (adaptive start sampling, reference state + DR noise, buffers cleared) -> EnvState -> observations.
Every world tracks one clip; with a clip assignment each world keeps its clip for good (disjoint groups).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from omnixtreme.envs.config import TrackingEnvConfig
from omnixtreme.envs.dr import DomainRandomizer, model_fields_needed
from omnixtreme.envs.observations import ObservationManager
from omnixtreme.envs.rewards import REWARD_TERMS, RewardManager
from omnixtreme.envs.sampler import AdaptiveSampler
from omnixtreme.envs.fastmath import quat_apply_inverse, warm_constants
from omnixtreme.envs.state import EnvState, build_obs_state, build_state
from omnixtreme.envs.terminations import compute_terminations
from omnixtreme.robot import RobotConfig, load_robot


def soft_joint_limits(robot: RobotConfig, factor: float, device) -> tuple[torch.Tensor, torch.Tensor]:
    """(hard (J, 2), soft (J, 2)) joint limits from the MJCF; soft = mid +- factor * half range."""
    model = robot.compile_model()
    rows = [model.jnt_range[model.joint(name).id] for name in robot.joint_names]
    limited = [bool(model.jnt_limited[model.joint(name).id]) for name in robot.joint_names]
    hard = np.array([r if lim else (-np.inf, np.inf) for r, lim in zip(rows, limited)], dtype=np.float64)
    mid, half = hard.mean(1), 0.5 * (hard[:, 1] - hard[:, 0])
    soft = np.stack([mid - factor * half, mid + factor * half], 1)
    soft = np.where(np.isfinite(hard), soft, hard)
    return (torch.as_tensor(hard, dtype=torch.float32, device=device),
            torch.as_tensor(soft, dtype=torch.float32, device=device))


def _body_geoms(sim, bodies) -> list[list[int]]:
    """Geom ids of each named body (empty lists where the simulator exposes no MuJoCo model)."""
    model = getattr(sim, "mj_model", None)
    if model is None:
        return []
    out = [[g for g in range(model.ngeom) if int(model.geom_bodyid[g]) == sim.body_id(b)] for b in bodies]
    return out if all(out) else []  # a foot without geoms: no contact signal at all (keeps F consistent)


class TrackingEnv(VecEnv):
    """rsl-rl VecEnv for whole-body motion tracking; see the module docstring for one step."""

    def __init__(self, cfg: TrackingEnvConfig, motion, sim=None, robot: RobotConfig | None = None,
                 clip_assignment: torch.Tensor | None = None):
        self.cfg = cfg
        self._build_state, self._terminations = build_state, compute_terminations  # compiled if cfg.compile
        self._build_obs_state = build_obs_state
        self._state: EnvState | None = None
        self._state_stale = False  # env.state is rebuilt on first read after a step / reset
        self._contact_matrix: torch.Tensor | None = None  # (ngeom, 1 + F) undesired / per-foot geom membership
        self.robot = robot or load_robot(cfg.robot)
        self.motion = motion
        self.num_envs = int(cfg.num_envs)
        self.num_actions = self.robot.num_joints
        self.device = torch.device(cfg.device)
        self.dt = cfg.physics_dt * cfg.decimation
        if abs(getattr(motion, "dt", self.dt) - self.dt) > 1e-9:
            raise ValueError(f"motion library control_dt {motion.dt} != env control dt {self.dt}")
        warm_constants(self.device)  # fastmath's index / sign tensors, before any graph capture or compile
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(int(cfg.seed))
        self.dr_cfg = cfg.dr_config()
        n, dev = self.num_envs, self.device

        # --- simulator and actuator -------------------------------------------------------------------
        if sim is None:
            sim = self._build_sim()
        self.sim = sim
        self.actuator = getattr(sim, "actuator", None)
        # The per-step reset only needs the reset worlds' body frames (the observations); CoM / body
        # velocities are completed eagerly where a full state is built after a reset (see `state`).
        self._frames_only_reset = hasattr(sim, "com_kinematics")

        # --- indices ----------------------------------------------------------------------------------
        tracked = tuple(self.robot.tracked_bodies)
        self.body_names = tracked
        missing = [b for b in tracked if b not in motion.body_names]
        if missing:
            raise ValueError(f"motion library lacks tracked bodies {missing} (has {motion.body_names})")
        lib_idx = [motion.body_names.index(b) for b in tracked]
        self._lib_body_index = None if lib_idx == list(range(len(tracked))) else torch.tensor(lib_idx, device=dev)
        self.body_ids = torch.tensor([sim.body_id(b) for b in tracked], dtype=torch.long, device=dev)
        self.anchor_index = tracked.index(self.robot.anchor_body)
        self.ee_index = torch.tensor([tracked.index(b) for b in self.robot.end_effector_bodies], device=dev)
        self.undesired_geom_ids = torch.as_tensor(sim.geom_ids(self.robot.undesired_contact_geoms),
                                                  dtype=torch.long, device=dev)
        # Feet (ExBody2's air-time / stumble terms): tracked index of every foot body and its geoms.
        feet = [b for b in self.robot.foot_bodies if b in tracked]
        self.feet_index = torch.tensor([tracked.index(b) for b in feet], dtype=torch.long, device=dev)
        foot_geoms = _body_geoms(sim, feet)
        self._foot_geom_ids = [torch.as_tensor(g, dtype=torch.long, device=dev) for g in foot_geoms]
        self.q0 = self.robot.tensor("q0", dev)
        self.action_scale = self.robot.tensor("action_scale", dev)
        self.joint_limits, self.soft_joint_limits = soft_joint_limits(
            self.robot, cfg.rewards.soft_joint_limit_factor, dev)

        # --- buffers ----------------------------------------------------------------------------------
        self.max_episode_length = int(math.ceil(cfg.episode_length_s / self.dt))
        self.episode_length_buf = torch.zeros(n, dtype=torch.long, device=dev)
        self.action = torch.zeros(n, self.num_actions, device=dev)
        self.prev_action = torch.zeros(n, self.num_actions, device=dev)
        self.clip_ids = torch.zeros(n, dtype=torch.long, device=dev)
        """(N,) clip each world tracks."""
        self.frame_ids = torch.zeros(n, dtype=torch.long, device=dev)
        """(N,) reference frame each world is at (control-rate frames of its clip)."""
        self.clip_num_frames = torch.as_tensor(motion.clip_num_frames, dtype=torch.long, device=dev)
        self._clip_last_frame = self.clip_num_frames - 1
        self.terminated = torch.zeros(n, dtype=torch.bool, device=dev)
        self.time_outs = torch.zeros(n, dtype=torch.bool, device=dev)
        self.reset_buf = torch.zeros(n, dtype=torch.bool, device=dev)
        self._graphed = None  # GraphedStep once captured (CUDA); see _capture_step_graph
        self._graph_stale = False
        self.clip_assignment = None
        self.start_frames: torch.Tensor | None = None
        """(N,) pinned start frame of every world (evaluation, `reset_to`), or None: the sampler draws them."""
        if clip_assignment is not None:
            self.set_clip_assignment(clip_assignment)
        elif cfg.clip_assignment == "groups":
            self.set_clip_assignment(torch.arange(n, device=dev) * motion.num_clips // n)
        elif cfg.clip_assignment != "free":
            raise ValueError(f"clip_assignment '{cfg.clip_assignment}': use 'free' or 'groups' (or pass a tensor)")

        # --- managers ---------------------------------------------------------------------------------
        self.sampler = AdaptiveSampler(cfg.sampler, self.clip_num_frames, self.dt, dev, self.generator)
        self.rewards = RewardManager(cfg.rewards, n, self.dt, dev, num_clips=motion.num_clips)
        self.observations = ObservationManager(cfg.observations, n, self.num_actions, len(tracked),
                                               self.dr_cfg.obs_noise_scale, dev, self.generator)
        com_body = self.dr_cfg.com_body
        self.dr = DomainRandomizer(
            self.dr_cfg, sim, self.actuator, n, self.num_actions, self.dt, dev, self.generator,
            com_body_id=sim.body_id(com_body) if self.dr_cfg.com_offset is not None else None)
        all_worlds = torch.ones(n, dtype=torch.bool, device=dev)
        self.dr.randomize(all_worlds)
        self._started = False
        self._extras_log: dict[str, torch.Tensor] = {}
        self._obs_lookahead = int(cfg.observations.reference_lookahead)
        if self._obs_lookahead < 0:
            raise ValueError(f"observations.reference_lookahead must be >= 0, got {self._obs_lookahead}")
        ref = self._reset_worlds(all_worlds)
        self._started = True
        self._complete_reset_kinematics()
        self.state = self._compute_state(ref)
        self._obs = (self.observations.compute(self._compute_obs_state(self._obs_reference(ref)))
                     if self._obs_lookahead else self.observations.compute(self.state))
        if cfg.compile:
            self._compile_terms()
        if self.device.type == "cuda" and cfg.cuda_graph and getattr(sim, "use_cuda_graph", False):
            self._capture_step_graph()
            self.reset()  # warm-up and capture advanced the worlds: start from fresh episodes

    def _capture_step_graph(self) -> None:
        from omnixtreme.envs.graphed import GraphedStep

        graphed = GraphedStep(self, self._step_eager)
        self._graphed = graphed if graphed.captured else None
        self._graph_stale = False

    # ----------------------------------------------------------------------------------- construction
    def _compile_terms(self) -> None:
        """Fuse the elementwise-heavy per-step functions with torch.compile (errors fall back to eager)."""
        import torch._dynamo

        torch._dynamo.config.suppress_errors = True
        self._build_state = torch.compile(build_state, dynamic=False)
        self._build_obs_state = torch.compile(build_obs_state, dynamic=False)
        self._terminations = torch.compile(compute_terminations, dynamic=False)
        self.rewards.compute = torch.compile(self.rewards.compute, dynamic=False)
        self.observations.compute = torch.compile(self.observations.compute, dynamic=False)

    def _build_sim(self):
        from omnixtreme.actuators import make_actuator
        from omnixtreme.sim import SimConfig, Simulator

        cfg, dr = self.cfg, self.dr_cfg
        name, params = cfg.actuator.name, dict(cfg.actuator.params)
        if dr.action_delay is not None and name != "delayed":
            params = {"inner": name, "max_delay": max(int(dr.action_delay[1]), 1), **params}
            name = "delayed"
        elif dr.action_delay is not None:
            params["max_delay"] = max(int(params.get("max_delay", 0)), int(dr.action_delay[1]))
        actuator = make_actuator(name, self.robot, self.num_envs, str(self.device), **params)
        extra = dict(cfg.sim)
        fields = tuple(dict.fromkeys(tuple(extra.pop("randomized_fields", ())) + model_fields_needed(dr)))
        sim_cfg = SimConfig(num_worlds=self.num_envs, device=str(self.device), physics_dt=cfg.physics_dt,
                            decimation=cfg.decimation, **extra)
        if fields:
            sim_cfg.randomized_fields = tuple(dict.fromkeys(sim_cfg.randomized_fields + fields))
        sim = Simulator(self.robot, actuator, sim_cfg)
        if getattr(sim, "actuator", None) is None:
            sim.actuator = actuator
        return sim

    def _set_pinned(self, name: str, value: torch.Tensor | None) -> None:
        """Set clip_assignment / start_frames so that a captured step graph stays valid: new values go into
        the storage the graph reads; switching between pinned and sampled changes the captured branch, so the
        graph is re-captured at the next reset() (steps until then run eagerly)."""
        old = getattr(self, name, None)
        if old is not None and value is not None:
            old.copy_(value)
            return
        if (old is None) != (value is None) and self._graphed is not None:
            self._graph_stale = True
        setattr(self, name, None if value is None else value.clone())  # owned: later values are copied in

    def set_clip_assignment(self, clip_ids: torch.Tensor | None) -> None:
        """Fix the clip of every world ((N,) long), or None to let every reset draw from all clips.
        Takes effect at each world's next reset."""
        if clip_ids is None:
            self._set_pinned("clip_assignment", None)
            self._set_pinned("start_frames", None)  # pinned frames only make sense for pinned clips
            return
        ids = torch.as_tensor(clip_ids, dtype=torch.long, device=self.device)
        if ids.shape != (self.num_envs,):
            raise ValueError(f"clip assignment must have shape ({self.num_envs},), got {tuple(ids.shape)}")
        if int(ids.min()) < 0 or int(ids.max()) >= self.motion.num_clips:
            raise ValueError(f"clip assignment ids must lie in [0, {self.motion.num_clips})")
        self._set_pinned("clip_assignment", ids)

    def set_start_frames(self, frame_ids: torch.Tensor | None) -> None:
        """Pin the start frame of every world ((N,) long, needs a clip assignment), or None to sample them.
        Every later reset of a world (also the automatic one after done) starts it at its pinned frame."""
        if frame_ids is None:
            self._set_pinned("start_frames", None)
            return
        if self.clip_assignment is None:
            raise ValueError("set_start_frames needs a clip assignment (set_clip_assignment) first")
        ids = torch.as_tensor(frame_ids, dtype=torch.long, device=self.device)
        if ids.shape != (self.num_envs,):
            raise ValueError(f"start frames must have shape ({self.num_envs},), got {tuple(ids.shape)}")
        last = self.clip_num_frames[self.clip_assignment] - 1
        if bool((ids < 0).any()) or bool((ids > last).any()):
            raise ValueError("start frames must lie in [0, clip length - 1] of each world's clip")
        self._set_pinned("start_frames", ids)

    def reset_to(self, clip_ids: torch.Tensor, frame_ids: torch.Tensor) -> tuple[TensorDict, dict]:
        """Pin every world to (clip, start frame) ((N,) long each) for this and all later resets, and reset
        all worlds there (evaluation windows). `set_clip_assignment(None)` returns to sampled starts."""
        self.set_clip_assignment(clip_ids)
        self.set_start_frames(frame_ids)
        return self.reset()

    @property
    def termination_scale(self) -> float:
        return self.cfg.terminations.scale

    @termination_scale.setter
    def termination_scale(self, value: float) -> None:
        self.cfg.terminations.scale = float(value)

    @property
    def obs_layouts(self):
        """Group name -> ObsLayout (name -> slice); `.as_dict()` for export metadata."""
        return self.observations.layouts

    def export_metadata(self) -> dict:
        """What a deployed policy needs besides its weights: observation layouts, joint order, PD law, dt."""
        r = self.robot
        return {
            "joint_names": list(r.joint_names), "default_joint_pos": r.q0.tolist(), "kp": r.kp.tolist(),
            "kd": r.kd.tolist(), "action_scale": r.action_scale.tolist(), "control_dt": self.dt,
            "anchor_body": r.anchor_body, "tracked_bodies": list(self.body_names),
            "history_length": self.observations.K,
            "reference_lookahead": self._obs_lookahead,
            "observation_layouts": {g: {"dim": lay.dim, "slices": lay.as_dict()}
                                    for g, lay in self.obs_layouts.items()},
        }

    # ---------------------------------------------------------------------------------------- state
    def reference(self):
        """MotionFrame of every world's current reference frame (tracked bodies)."""
        ref = self.motion.get(self.clip_ids, self.frame_ids)
        return ref

    @property
    def state(self) -> EnvState | None:
        """The full EnvState of the worlds as they are now (after the last step's resets). A step computes
        the full state once, before its resets (terminations, rewards read it); the observations after the
        resets read only a partial state, so the full one is rebuilt here on the first read after a step."""
        if self._state_stale:
            self._state_stale = False
            self._complete_reset_kinematics()
            self._state = self._compute_state()
        return self._state

    @state.setter
    def state(self, value: EnvState | None) -> None:
        self._state, self._state_stale = value, False

    def _complete_reset_kinematics(self) -> None:
        """Body velocities / CoM of the worlds reset with frames only (eager, outside any step graph; every
        step and every reset() ends with such a reset, so this runs before each full state built after one)."""
        if self._frames_only_reset:
            self.sim.com_kinematics()

    def _invalidate_state(self) -> None:
        self._state, self._state_stale = None, True

    def _pick(self, x: torch.Tensor) -> torch.Tensor:
        bi = self._lib_body_index
        return x if bi is None else x.index_select(1, bi)

    def _contacts(self) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(undesired geoms in contact (N,) float, feet in contact (N, F) bool or None), from one
        float (N, ngeom) x (ngeom, 1 + F) product (0/1 entries: exact in any float precision)."""
        sim = self.sim
        in_contact = sim.geom_contact_indicator()
        m = self._contact_matrix
        if m is None:  # built once (eagerly, at construction: before any graph capture)
            cols = [self.undesired_geom_ids] + list(self._foot_geom_ids)
            m = torch.zeros(in_contact.shape[1], len(cols), device=self.device)
            for j, ids in enumerate(cols):
                m[ids, j] = 1.0
            self._contact_matrix = m
        counts = in_contact @ m
        feet = counts[:, 1:] > 0 if self._foot_geom_ids else None
        return counts[:, 0], feet

    def _body_kinematics(self):
        sim, ids = self.sim, self.body_ids
        if hasattr(sim, "body_kinematics"):
            return sim.body_kinematics(ids)
        return sim.body_pos_w[:, ids], sim.body_quat_w[:, ids], sim.body_lin_vel_w(ids), sim.body_ang_vel_w(ids)

    def _compute_state(self, ref=None) -> EnvState:
        """Full EnvState from the simulator and the reference frame `ref` (default: the current one)."""
        sim = self.sim
        ref = self.reference() if ref is None else ref
        pick = self._pick
        contacts, feet_contact = self._contacts()
        body_pos, body_quat, body_lin_vel, body_ang_vel = self._body_kinematics()
        return self._build_state(
            joint_pos=sim.joint_pos, joint_vel=sim.joint_vel, root_quat_w=sim.root_quat,
            root_lin_vel_w=sim.root_lin_vel_w, root_ang_vel_b=sim.root_ang_vel_b,
            body_pos_w=body_pos, body_quat_w=body_quat, body_lin_vel_w=body_lin_vel, body_ang_vel_w=body_ang_vel,
            ref_joint_pos=ref.joint_pos, ref_joint_vel=ref.joint_vel,
            ref_body_pos_w=pick(ref.body_pos_w), ref_body_quat_w=pick(ref.body_quat_w),
            ref_body_lin_vel_w=pick(ref.body_lin_vel_w), ref_body_ang_vel_w=pick(ref.body_ang_vel_w),
            action=self.action, prev_action=self.prev_action, default_joint_pos=self.q0,
            soft_joint_limits=self.soft_joint_limits, undesired_contacts=contacts,
            anchor_index=self.anchor_index, ee_index=self.ee_index, joint_bias=self.dr.joint_bias,
            feet_contact=feet_contact, feet_index=self.feet_index if feet_contact is not None else None,
            friction=self.dr.friction, motor_strength=self.dr.motor_strength,
        )

    def _compute_obs_state(self, ref) -> EnvState:
        """The partial EnvState the observations read (see build_obs_state), for reference frame `ref`."""
        sim, pick, ids = self.sim, self._pick, self.body_ids
        return self._build_obs_state(
            joint_pos=sim.joint_pos, joint_vel=sim.joint_vel, root_quat_w=sim.root_quat,
            root_lin_vel_w=sim.root_lin_vel_w, root_ang_vel_b=sim.root_ang_vel_b,
            body_pos_w=sim.body_pos_w.index_select(1, ids), body_quat_w=sim.body_quat_w.index_select(1, ids),
            ref_joint_pos=ref.joint_pos, ref_joint_vel=ref.joint_vel,
            ref_body_pos_w=pick(ref.body_pos_w), ref_body_quat_w=pick(ref.body_quat_w),
            action=self.action, prev_action=self.prev_action, default_joint_pos=self.q0,
            soft_joint_limits=self.soft_joint_limits, anchor_index=self.anchor_index, ee_index=self.ee_index,
            joint_bias=self.dr.joint_bias, friction=self.dr.friction, motor_strength=self.dr.motor_strength,
        )

    def _obs_reference(self, ref):
        """The reference frame the observations show: `ref` (the current frame), or the frame
        `observations.reference_lookahead` ahead (clamped to the clip's last frame by motion.get)."""
        if not self._obs_lookahead:
            return ref
        return self.motion.get(self.clip_ids, self.frame_ids + self._obs_lookahead)

    def _observe_after_reset(self, ref) -> None:
        """Observations of the worlds as they are now; env.state is rebuilt lazily (see `state`)."""
        self._invalidate_state()
        self._obs = self.observations.compute(self._compute_obs_state(self._obs_reference(ref)))

    def reward_terms_now(self) -> dict[str, torch.Tensor]:
        """Unweighted value (N,) of every enabled reward term for the current state (tests, eval)."""
        return {name: fn(self.state, **params) for name, fn, _, params in self.rewards.terms}

    def body_pos_error(self, state: EnvState | None = None) -> torch.Tensor:
        """(N,) mean over tracked bodies of |p_ref,rel - p_robot| [m] (MPJPE with torso alignment)."""
        s = state or self.state
        return (s.ref_body_pos_rel_w - s.body_pos_w).norm(dim=-1).mean(-1)

    # ---------------------------------------------------------------------------------------- reset
    def _reset_worlds(self, mask: torch.Tensor):
        """Reset the masked worlds to a sampled reference frame (all tensors full-size, no syncs); returns
        the reference frame of every world afterwards (MotionFrame)."""
        n = self.num_envs
        clips, frames = self.sampler.sample(n, self.clip_assignment)
        if self.start_frames is not None:
            frames = self.start_frames
        torch.where(mask, clips, self.clip_ids, out=self.clip_ids)
        torch.where(mask, frames, self.frame_ids, out=self.frame_ids)
        ref = self.motion.get(self.clip_ids, self.frame_ids)
        if getattr(ref, "packed", None) is not None and hasattr(self.motion, "reset_state"):
            qpos, qvel = self.motion.reset_state(ref)  # one column gather (root ang vel in the root frame stored)
        else:
            qpos = torch.cat([ref.root_pos, ref.root_quat, ref.joint_pos], dim=-1)
            qvel = torch.cat([ref.root_lin_vel_w, quat_apply_inverse(ref.root_quat, ref.root_ang_vel_w),
                              ref.joint_vel], dim=-1)
        self.dr.perturb_reset_state(qpos, qvel)
        # clamp(x, lo, hi) == max(min(x, hi), lo) for lo <= hi (NaN stays NaN in both)
        qpos[:, 7:].clamp_(min=self.joint_limits[:, 0], max=self.joint_limits[:, 1])
        if self.dr_cfg.resample_on_reset and self._started:
            self.dr.randomize(mask)
        if self._frames_only_reset:
            self.sim.reset(mask, qpos, qvel, com=False)  # the observations read only the body frames
        else:
            self.sim.reset(mask, qpos, qvel)
        self.episode_length_buf.masked_fill_(mask, 0)
        self.action.masked_fill_(mask.unsqueeze(-1), 0.0)
        self.prev_action.masked_fill_(mask.unsqueeze(-1), 0.0)
        self.observations.reset(mask)
        self.rewards.reset(mask)
        return ref

    def reset(self) -> tuple[TensorDict, dict]:
        """Reset every world; returns (observations, extras)."""
        if self._graph_stale:
            self._capture_step_graph()  # capture advances the worlds; the full reset below starts them over
        mask = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        self._observe_after_reset(self._reset_worlds(mask))
        return self.get_observations(), {}

    # ----------------------------------------------------------------------------------------- step
    def get_observations(self) -> TensorDict:
        return TensorDict(dict(self._obs), batch_size=[self.num_envs], device=self.device)

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        if self._graphed is not None and not self._graph_stale:
            return self._graphed.step(actions.to(self.device, torch.float32))
        return self._step_eager(actions)

    @property
    def episode_length_buf(self) -> torch.Tensor:
        """(N,) control steps since each world's reset."""
        return self._episode_length_buf

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        # rsl-rl assigns a new tensor (random initial lengths); copy into the existing storage so the
        # captured step graph keeps reading and writing the buffer the env owns.
        if getattr(self, "_episode_length_buf", None) is None:
            self._episode_length_buf = value
        else:
            self._episode_length_buf.copy_(value)

    @property
    def step_graph_captured(self) -> bool:
        """Whether step() replays one CUDA graph."""
        return self._graphed is not None and not self._graph_stale

    def _step_eager(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        a = actions.to(self.device, torch.float32)
        if self.cfg.action_clip is not None:
            a = a.clamp(-self.cfg.action_clip, self.cfg.action_clip)
        self.prev_action.copy_(self.action)
        self.action.copy_(a)
        # The motor's zero is shifted by the calibration error: commanding q* reaches q* - bias.
        torch.sub(torch.addcmul(self.q0, self.action_scale, self.action), self.dr.joint_bias, out=self.sim.q_target)
        self.dr.push()
        self.sim.step()

        self.episode_length_buf += 1
        self.frame_ids += 1
        s = self._compute_state()  # the one full state of this step (before the resets)
        self.state = s

        terminated, parts = self._terminations(s, self.cfg.terminations)
        bad = getattr(self.sim, "bad_world_mask", None)
        if bad is not None:
            terminated = terminated | bad
        end_of_clip = self.frame_ids >= self._clip_last_frame[self.clip_ids]
        time_out = (end_of_clip | (self.episode_length_buf >= self.max_episode_length)) & ~terminated
        done = terminated | time_out
        self.terminated.copy_(terminated)
        self.time_outs.copy_(time_out)
        self.reset_buf.copy_(done)

        reward = self.rewards.compute(s, self.clip_ids)
        log = self.rewards.episode_log(done, self.cfg.episode_length_s)
        log.update(self._metrics(s, parts, terminated, time_out, bad))
        self.sampler.record_failures(self.clip_ids, self.frame_ids, terminated)
        self.sampler.step()

        self._observe_after_reset(self._reset_worlds(done))
        # Per-world body error before the resets, for per-clip training curves (batched experts).
        # time_out and done are fresh tensors of this step (the env keeps its own copies): no clones.
        extras = {"time_outs": time_out, "log": log, "body_pos_error": self._body_error}
        return self.get_observations(), reward.clone(), done, extras

    def _metrics(self, s: EnvState, parts, terminated, time_out, bad) -> dict[str, torch.Tensor]:
        err = self.body_pos_error(s)
        self._body_error = err
        out = {
            "/Metrics/mpjpe_mm": 1000.0 * err.mean(),
            "/Metrics/anchor_pos_error": (s.ref_anchor_pos_w - s.anchor_pos_w).norm(dim=-1).mean(),
            "/Metrics/joint_pos_error": (s.ref_joint_pos - s.joint_pos).norm(dim=-1).mean(),
        }
        masks = {"time_out": time_out, "terminated": terminated, **parts}
        if bad is not None:
            masks["bad_world"] = bad
        rates = torch.stack(list(masks.values())).float().mean(1)  # one mean over all termination masks
        for i, name in enumerate(masks):
            out[f"/Episode_Termination/{name}"] = rates[i]
        out.update(self.sampler.log())
        return out

    def close(self) -> None:
        close = getattr(self.sim, "close", None)
        if close is not None:
            close()


__all__ = ["TrackingEnv", "REWARD_TERMS"]
