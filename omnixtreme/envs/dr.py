"""Domain randomization: the presets (one dataclass per preset, all numbers here) and the functions that
apply them to a Simulator in place (model-field views, actuator delay, reset noise, pushes).

Everything is masked and static-shape (torch.where over all worlds), so it can run inside the hot loop.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch

from omnixtreme.envs import fastmath as fm
from omnixtreme.utils.math import normalize

@dataclass
class DRConfig:
    """Domain randomization ranges (uniform in [lo, hi] unless said otherwise).

    OmniXtreme Tab. I lists friction, CoM offset, action delay, joint calibration, initial pose/velocity,
    pushes, restitution and observation noise; its exact numbers were not available when this was written,
    so `moderate` uses BeyondMimic / mjlab G1-tracking values and `aggressive` widens them (about 1.5-2x,
    plus a larger delay). Replace them here once Tab. I's values are checked.
    """

    name: str = "none"
    """Preset name (for logs)."""
    friction: tuple[float, float] | None = None
    """Sliding friction written to the floor and every robot geom (contact uses the max of the pair)."""
    restitution: tuple[float, float] | None = None
    """Coefficient of restitution e, mapped to the contact damping ratio zeta = -ln e / sqrt(pi^2 + ln^2 e)."""
    com_offset: tuple[float, float, float] | None = None
    """Half-widths (x, y, z) [m] of the torso CoM offset (body_ipos)."""
    com_body: str = "torso_link"
    """Body whose CoM is offset."""
    action_delay: tuple[int, int] | None = None
    """Action delay range in physics steps (5 ms each), needs the `delayed` actuator (wrapped automatically)."""
    joint_calibration: float = 0.0
    """Half-width [rad] of a per-world joint encoder offset (obs see q + b, the motor's zero is shifted)."""
    init_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Half-widths (x, y, z) [m] of the root position noise at reset."""
    init_rot: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Half-widths (roll, pitch, yaw) [rad] of the root orientation noise at reset."""
    init_joint_pos: float = 0.0
    """Half-width [rad] of the joint position noise at reset."""
    init_lin_vel: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Half-widths [m/s] of the root linear velocity noise at reset (world frame)."""
    init_ang_vel: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Half-widths [rad/s] of the root angular velocity noise at reset (world frame)."""
    push_interval_s: tuple[float, float] | None = None
    """Time between pushes [s], drawn per world; None disables pushes."""
    push_lin_vel: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Half-widths [m/s] of the root velocity change of a push."""
    push_ang_vel: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Half-widths [rad/s] of the root angular velocity change of a push."""
    obs_noise_scale: float = 0.0
    """Multiplies ObservationConfig.noise (0 = noise-free observations)."""
    motor_strength: tuple[float, float] | None = None
    """Per-world, per-joint scale of kp and kd, i.e. of the PD torque (ExBody2's motor strength); drawn with
    the model fields. Needs an actuator with set_gains (all built-in ones)."""
    resample_on_reset: bool = False
    """Redraw model-field DR (friction, CoM, restitution, delay, calibration) at every reset, not only at start."""


_VEL = (0.5, 0.5, 0.2)  # BeyondMimic push / init velocity range (x, y, z) [m/s]
_ANG = (0.52, 0.52, 0.78)  # (roll, pitch, yaw) [rad/s]


def _scaled(v: tuple[float, ...], s: float) -> tuple[float, ...]:
    return tuple(x * s for x in v)


DR_PRESETS: dict[str, DRConfig] = {
    "none": DRConfig(name="none"),
    "moderate": DRConfig(
        name="moderate",
        friction=(0.3, 1.2),
        restitution=(0.0, 0.5),
        com_offset=(0.025, 0.05, 0.05),
        action_delay=(0, 2),
        joint_calibration=0.01,
        init_pos=(0.05, 0.05, 0.01),
        init_rot=(0.1, 0.1, 0.2),
        init_joint_pos=0.1,
        init_lin_vel=_VEL,
        init_ang_vel=_ANG,
        push_interval_s=(1.0, 3.0),
        push_lin_vel=_VEL,
        push_ang_vel=_ANG,
        obs_noise_scale=1.0,
    ),
    "aggressive": DRConfig(
        name="aggressive",
        friction=(0.2, 1.6),
        restitution=(0.0, 0.7),
        com_offset=(0.05, 0.1, 0.1),
        action_delay=(0, 4),
        joint_calibration=0.02,
        init_pos=(0.075, 0.075, 0.015),
        init_rot=(0.15, 0.15, 0.3),
        init_joint_pos=0.15,
        init_lin_vel=_scaled(_VEL, 1.5),
        init_ang_vel=_scaled(_ANG, 1.5),
        push_interval_s=(0.5, 2.0),
        push_lin_vel=_scaled(_VEL, 1.5),
        push_ang_vel=_scaled(_ANG, 1.5),
        obs_noise_scale=1.5,
    ),
}


def dr_preset(name: str) -> DRConfig:
    """A fresh copy of a DR preset ("none", "moderate", "aggressive")."""

    if name not in DR_PRESETS:
        raise ValueError(f"unknown DR preset '{name}': use one of {sorted(DR_PRESETS)}")
    return copy.deepcopy(DR_PRESETS[name])



MODEL_FIELDS = ("geom_friction", "geom_solref", "body_ipos")
"""Model fields the presets randomise; they must be in SimConfig.randomized_fields."""


def model_fields_needed(dr: DRConfig) -> tuple[str, ...]:
    out = []
    if dr.friction is not None:
        out.append("geom_friction")
    if dr.restitution is not None:
        out.append("geom_solref")
    if dr.com_offset is not None:
        out.append("body_ipos")
    return tuple(out)


def uniform(lo, hi, shape, device, generator=None) -> torch.Tensor:
    """U(lo, hi) with lo/hi scalars or tensors broadcasting against shape."""
    return lo + (hi - lo) * torch.rand(shape, device=device, generator=generator)


def symmetric(half_widths, shape, device, generator=None) -> torch.Tensor:
    """U(-h, h) per last dimension; half_widths a float, a tuple matching shape[-1], or a device tensor
    (pass a tensor in the hot loop: building one from a tuple is a host-to-device copy, i.e. a sync)."""
    h = half_widths if isinstance(half_widths, (torch.Tensor, float, int)) else \
        torch.as_tensor(half_widths, dtype=torch.float32, device=device)
    return (torch.rand(shape, device=device, generator=generator) * 2.0 - 1.0) * h


def restitution_to_dampratio(e: torch.Tensor) -> torch.Tensor:
    """Damping ratio of a linear spring-damper contact whose coefficient of restitution is e (e=0 -> 1)."""
    log_e = torch.log(e.clamp(1e-6, 1.0))
    return -log_e / torch.sqrt(math.pi**2 + log_e * log_e)


class DomainRandomizer:
    """Applies one DRConfig to a simulator; holds the per-world draws (joint bias, push timers)."""

    def __init__(self, dr: DRConfig, sim, actuator, num_envs: int, num_joints: int, control_dt: float, device,
                 generator: torch.Generator | None = None, com_body_id: int | None = None,
                 robot_geom_ids: list[int] | None = None):
        self.dr = dr
        self.sim = sim
        self.actuator = actuator
        self.n = num_envs
        self.device = device
        self.g = generator
        self.dt = control_dt
        self.missing: list[str] = []
        self.fields: dict[str, torch.Tensor] = {}
        self.defaults: dict[str, torch.Tensor] = {}
        for name in model_fields_needed(dr):
            try:
                view = sim.model_field(name)
            except Exception as exc:  # the simulator was built without this field randomised
                self.missing.append(f"{name}: {exc}")
                continue
            self.fields[name] = view
            self.defaults[name] = view.clone()
        self.com_body_id = com_body_id
        self.geom_ids = robot_geom_ids
        self.joint_bias = torch.zeros(num_envs, num_joints, device=device)
        """(N, J) encoder calibration offset: observed q = true q + bias; the PD target is shifted by -bias."""
        self.has_delay = dr.action_delay is not None and hasattr(actuator, "set_delay")
        if dr.action_delay is not None and not self.has_delay:
            self.missing.append("action_delay: the actuator has no set_delay (use the delayed actuator)")
        # Half-width tensors used every step, built once (no host-to-device copies in the hot loop).
        self._hw = {k: torch.as_tensor(getattr(dr, k), dtype=torch.float32, device=device)
                    for k in ("init_pos", "init_rot", "init_lin_vel", "init_ang_vel")}
        if dr.com_offset is not None:
            self._hw["com_offset"] = torch.as_tensor(dr.com_offset, dtype=torch.float32, device=device)
        self._hw["push"] = torch.as_tensor(tuple(dr.push_lin_vel) + tuple(dr.push_ang_vel), dtype=torch.float32,
                                           device=device)
        self.push_timer = torch.zeros(num_envs, device=device)
        """(N,) seconds until the next push."""
        # Privileged physical parameters (ExBody2's teacher observes them).
        mj_model = getattr(sim, "mj_model", None)
        mu0 = float(mj_model.geom_friction[0, 0]) if mj_model is not None else 1.0
        self.friction = torch.full((num_envs, 1), mu0, device=device)
        """(N, 1) sliding friction of the floor and robot geoms (the model's value without friction DR)."""
        self.motor_strength = torch.ones(num_envs, num_joints, device=device)
        """(N, J) scale of the PD gains (1 without motor-strength DR)."""
        self._gains0 = None
        if dr.motor_strength is not None:
            if not hasattr(actuator, "set_gains"):
                self.missing.append("motor_strength: the actuator has no set_gains")
            else:
                self._gains0 = (actuator.kp.clone(), actuator.kd.clone())
        self._draw_push_timer(torch.ones(num_envs, dtype=torch.bool, device=device))

    # -------------------------------------------------------------------------- startup / reset draws
    def randomize(self, mask: torch.Tensor) -> None:
        """Redraw the per-world physical parameters of the masked worlds (call at start-up; optionally on
        every reset). Writes model-field views, the actuator delay and the joint bias in place."""
        dr, n, dev, g = self.dr, self.n, self.device, self.g
        m = mask
        if "geom_friction" in self.fields:
            f = self.fields["geom_friction"]  # (N, G, 3)
            mu = uniform(dr.friction[0], dr.friction[1], (n, 1), dev, g)
            # Floor and all robot geoms get the same value: a contact uses the larger of its pair's frictions.
            f[..., 0].copy_(torch.where(m.view(-1, 1), mu.expand_as(f[..., 0]), f[..., 0]))
            self.friction.copy_(torch.where(m.view(-1, 1), mu, self.friction))
        if "geom_solref" in self.fields:
            s = self.fields["geom_solref"]  # (N, G, 2): (timeconst, dampratio); contacts mix both geoms'
            e = uniform(dr.restitution[0], dr.restitution[1], (n, 1), dev, g)
            zeta = restitution_to_dampratio(e).expand_as(s[..., 1])
            s[..., 1].copy_(torch.where(m.view(-1, 1), zeta, s[..., 1]))
        if "body_ipos" in self.fields and self.com_body_id is not None:
            ip = self.fields["body_ipos"]  # (N, nbody, 3)
            b = self.com_body_id
            new = self.defaults["body_ipos"][:, b] + symmetric(self._hw["com_offset"], (n, 3), dev, g)
            ip[:, b].copy_(torch.where(m.view(-1, 1), new, ip[:, b]))
        if self.has_delay:
            lo, hi = dr.action_delay
            d = torch.randint(int(lo), int(hi) + 1, (n,), device=dev, generator=g)
            self.actuator.set_delay(torch.where(m, d, self.actuator.delay.to(d.dtype)))
        if self._gains0 is not None:
            lo, hi = dr.motor_strength
            k = uniform(lo, hi, self.motor_strength.shape, dev, g)
            self.motor_strength.copy_(torch.where(m.view(-1, 1), k, self.motor_strength))
            self.actuator.set_gains(kp=self._gains0[0] * self.motor_strength, kd=self._gains0[1] * self.motor_strength)
        if dr.joint_calibration > 0:
            b = symmetric(float(dr.joint_calibration), self.joint_bias.shape, dev, g)
            self.joint_bias.copy_(torch.where(m.view(-1, 1), b, self.joint_bias))

    # --------------------------------------------------------------------------------- reset noise
    def perturb_reset_state(self, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        """Initial pose / velocity noise on full (N, nq) / (N, nv) reset states, in place.
        qpos = [root pos, root quat wxyz, joints]; qvel = [root lin vel (world), root ang vel (body), joints]."""
        dr, n, dev, g = self.dr, self.n, self.device, self.g
        if any(dr.init_pos):
            qpos[:, :3] += symmetric(self._hw["init_pos"], (n, 3), dev, g)
        if any(dr.init_rot):
            rpy = symmetric(self._hw["init_rot"], (n, 3), dev, g)
            dq = fm.quat_from_euler_xyz(rpy)
            qpos[:, 3:7] = normalize(fm.quat_mul(dq, qpos[:, 3:7]))
        if dr.init_joint_pos > 0:
            qpos[:, 7:] += symmetric(dr.init_joint_pos, qpos[:, 7:].shape, dev, g)
        if any(dr.init_lin_vel):
            qvel[:, :3] += symmetric(self._hw["init_lin_vel"], (n, 3), dev, g)
        if any(dr.init_ang_vel):
            dw = symmetric(self._hw["init_ang_vel"], (n, 3), dev, g)  # world frame -> the free joint's body frame
            qvel[:, 3:6] += fm.quat_apply_inverse(qpos[:, 3:7], dw)

    # -------------------------------------------------------------------------------------- pushes
    def _draw_push_timer(self, mask: torch.Tensor) -> None:
        if self.dr.push_interval_s is None:
            self.push_timer.fill_(float("inf"))
            return
        lo, hi = self.dr.push_interval_s
        t = uniform(lo, hi, (self.n,), self.device, self.g)
        self.push_timer.copy_(torch.where(mask, t, self.push_timer))

    def push(self) -> torch.Tensor:
        """Advance the push timers by one control step; worlds whose timer ran out get a random root
        velocity change written into sim.qvel in place. Returns the (N,) bool mask of pushed worlds."""
        if self.dr.push_interval_s is None:
            return torch.zeros(self.n, dtype=torch.bool, device=self.device)
        self.push_timer -= self.dt
        due = self.push_timer <= 0
        qvel = self.sim.qvel
        dv = symmetric(self._hw["push"], (self.n, 6), self.device, self.g)
        qvel[:, :6] += dv * due.unsqueeze(-1).to(dv.dtype)
        self._draw_push_timer(due)
        return due
