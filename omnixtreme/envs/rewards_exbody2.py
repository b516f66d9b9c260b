"""ExBody2's decoupled reward terms (`reward=exbody2`, configs/reward/exbody2.yaml).

Expression goal: joint angles and keypoints in the robot's current root frame. Movement goal: root linear
velocity, its direction, roll/pitch and yaw. Regularizers: feet air time, stumble, waist roll/pitch (joint
limits and action rate reuse the BeyondMimic terms). The root is tracked body 0 (the pelvis, first in
RobotConfig.tracked_bodies). Terms with per-world memory (keypoint frame resets, air time) are classes.
"""

from __future__ import annotations

import math

import torch

from omnixtreme.envs.rewards import register_reward
from omnixtreme.envs.state import EnvState
from omnixtreme.utils.math import quat_apply, quat_apply_inverse, quat_conjugate, quat_mul, yaw_quat

ROOT = 0
"""Index of the root (pelvis) among the tracked bodies."""


def quat_to_euler_xyz(q: torch.Tensor) -> torch.Tensor:
    """(..., 3) roll, pitch, yaw [rad] of wxyz quaternions (intrinsic z-y-x, i.e. R = Rz(yaw) Ry(pitch) Rx(roll))."""
    w, x, y, z = q.unbind(-1)
    roll = torch.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = torch.asin((2 * (w * y - z * x)).clamp(-1.0, 1.0))
    yaw = torch.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return torch.stack([roll, pitch, yaw], -1)


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Angles wrapped to [-pi, pi)."""
    return torch.remainder(a + math.pi, 2 * math.pi) - math.pi


def ref_root_lin_vel_b(s: EnvState) -> torch.Tensor:
    """(N, 3) reference root velocity in the reference root frame."""
    return quat_apply_inverse(s.ref_body_quat_w[:, ROOT], s.ref_body_lin_vel_w[:, ROOT])


def local_keypoints(pos_w: torch.Tensor, root_pos_w: torch.Tensor, root_quat_w: torch.Tensor) -> torch.Tensor:
    """(N, B, 3) body positions in the root frame (position and full orientation of the root)."""
    q = root_quat_w.unsqueeze(1).expand(*pos_w.shape[:-1], 4)
    return quat_apply_inverse(q, pos_w - root_pos_w.unsqueeze(1))


# --------------------------------------------------------------------------------------- expression goal
def exb_joint_pos(s: EnvState, coef: float = 0.7) -> torch.Tensor:
    """exp(-coef |q_ref - q|) (L2 norm over joints)."""
    return torch.exp(-coef * (s.ref_joint_pos - s.joint_pos).norm(dim=-1))


class KeypointPos:
    """exp(-coef mean_b |p_ref,b - p_b|).

    reset_period_s = 0: both keypoint sets in their own root frame (the robot's current root frame; drift
    of the root is not penalised at all). reset_period_s > 0: global keypoints; the reference is moved onto
    the robot (xy of the root, heading) only at the episode start and every reset_period_s, so the robot may
    drift in between and the drift counts until the next frame reset.
    """

    def __init__(self, num_envs: int, dt: float, device, reset_period_s: float = 0.0, coef: float = 1.0):
        self.coef = float(coef)
        self.period = max(int(round(reset_period_s / dt)), 0)
        self.steps = torch.zeros(num_envs, dtype=torch.long, device=device)
        """(N,) steps since the last frame reset."""
        self.delta_quat = torch.zeros(num_envs, 4, device=device)
        self.delta_quat[:, 0] = 1.0
        self.offset = torch.zeros(num_envs, 3, device=device)

    def aligned_reference(self, s: EnvState) -> torch.Tensor:
        """(N, B, 3) global reference keypoints in the current alignment frame (updates the frame first)."""
        robot_q, ref_q = s.body_quat_w[:, ROOT], s.ref_body_quat_w[:, ROOT]
        dq_now = yaw_quat(quat_mul(robot_q, quat_conjugate(ref_q)))
        off_now = torch.zeros_like(self.offset)
        off_now[:, :2] = s.body_pos_w[:, ROOT, :2] - quat_apply(dq_now, s.ref_body_pos_w[:, ROOT])[:, :2]
        realign = (self.steps % self.period == 0).unsqueeze(-1)
        self.delta_quat.copy_(torch.where(realign, dq_now, self.delta_quat))
        self.offset.copy_(torch.where(realign, off_now, self.offset))
        self.steps += 1
        dq = self.delta_quat.unsqueeze(1).expand_as(s.ref_body_quat_w)
        return quat_apply(dq, s.ref_body_pos_w) + self.offset.unsqueeze(1)

    def __call__(self, s: EnvState) -> torch.Tensor:
        if self.period == 0:
            robot = local_keypoints(s.body_pos_w, s.body_pos_w[:, ROOT], s.body_quat_w[:, ROOT])
            ref = local_keypoints(s.ref_body_pos_w, s.ref_body_pos_w[:, ROOT], s.ref_body_quat_w[:, ROOT])
        else:  # |.| is frame-invariant: the error in the robot's root frame equals the world-frame one
            robot, ref = s.body_pos_w, self.aligned_reference(s)
        return torch.exp(-self.coef * (ref - robot).norm(dim=-1).mean(-1))

    def reset(self, done: torch.Tensor) -> None:
        self.steps.masked_fill_(done, 0)  # the first step of the new episode re-aligns the frame


# ----------------------------------------------------------------------------------------- movement goal
def exb_root_lin_vel(s: EnvState, coef: float = 4.0) -> torch.Tensor:
    """exp(-coef |v_ref - v|), each root velocity in its own root frame."""
    return torch.exp(-coef * (ref_root_lin_vel_b(s) - s.root_lin_vel_b).norm(dim=-1))


def exb_vel_direction(s: EnvState, coef: float = 4.0, min_speed: float = 0.1) -> torch.Tensor:
    """exp(-coef (1 - cos angle(v_ref,xy, v_xy))) in the root frames; 1 where the reference moves slower than
    min_speed [m/s] (no direction to follow; the velocity term still penalises any motion)."""
    ref, rob = ref_root_lin_vel_b(s)[:, :2], s.root_lin_vel_b[:, :2]
    cos = (ref * rob).sum(-1) / (ref.norm(dim=-1) * rob.norm(dim=-1)).clamp_min(1e-6)
    out = torch.exp(-coef * (1.0 - cos))
    return torch.where(ref.norm(dim=-1) < min_speed, torch.ones_like(out), out)


def exb_root_roll_pitch(s: EnvState, coef: float = 1.0) -> torch.Tensor:
    """exp(-coef |(roll, pitch)_ref - (roll, pitch)|) of the root."""
    d = wrap_angle(quat_to_euler_xyz(s.ref_body_quat_w[:, ROOT])[:, :2] - quat_to_euler_xyz(s.root_quat_w)[:, :2])
    return torch.exp(-coef * d.norm(dim=-1))


def exb_root_yaw(s: EnvState, coef: float = 1.0, mode: str = "rate") -> torch.Tensor:
    """exp(-coef |dy|): mode "rate" = yaw rate error in the root frames [rad/s] (drift-free, like the velocity
    terms); "heading" = world heading error [rad]."""
    if mode == "heading":
        d = wrap_angle(quat_to_euler_xyz(s.ref_body_quat_w[:, ROOT])[:, 2] - quat_to_euler_xyz(s.root_quat_w)[:, 2])
    else:
        ref_w = quat_apply_inverse(s.ref_body_quat_w[:, ROOT], s.ref_body_ang_vel_w[:, ROOT])
        d = ref_w[:, 2] - s.root_ang_vel_b[:, 2]
    return torch.exp(-coef * d.abs())


# ------------------------------------------------------------------------------------------ regularizers
class FeetAirTime:
    """legged_gym's air-time reward: at touch-down each foot earns (air time - threshold) [s]; only while the
    reference root moves faster than min_ref_speed [m/s] (stepping in place is not rewarded)."""

    def __init__(self, num_envs: int, dt: float, device, threshold: float = 0.5, min_ref_speed: float = 0.1,
                 num_feet: int = 2):
        self.dt, self.threshold, self.min_ref_speed = float(dt), float(threshold), float(min_ref_speed)
        self.air_time = torch.zeros(num_envs, num_feet, device=device)
        """(N, F) seconds since each foot last touched anything."""

    def __call__(self, s: EnvState) -> torch.Tensor:
        if s.feet_contact is None:
            raise ValueError("feet_air_time needs EnvState.feet_contact (foot geoms of RobotConfig.foot_bodies)")
        contact = s.feet_contact
        self.air_time += self.dt
        first_contact = contact & (self.air_time > self.dt)  # was airborne for at least one step before
        reward = ((self.air_time - self.threshold) * first_contact).sum(-1)
        self.air_time.masked_fill_(contact, 0.0)
        moving = ref_root_lin_vel_b(s)[:, :2].norm(dim=-1) > self.min_ref_speed
        return reward * moving

    def reset(self, done: torch.Tensor) -> None:
        self.air_time.masked_fill_(done.unsqueeze(-1), 0.0)


def feet_stumble(s: EnvState, max_speed: float = 0.5) -> torch.Tensor:
    """Number of feet in contact whose horizontal speed exceeds max_speed [m/s]. A proxy for legged_gym's
    stumble (|F_xy| > 5 |F_z|): the simulator exposes contacts, not contact forces; a foot that touches while
    moving sideways fast is scuffing or slipping."""
    if s.feet_contact is None or s.feet_index is None:
        raise ValueError("feet_stumble needs EnvState.feet_contact / feet_index")
    speed = s.body_lin_vel_w[:, s.feet_index, :2].norm(dim=-1)
    return (s.feet_contact & (speed > max_speed)).sum(-1).to(speed.dtype)


def waist_roll_pitch(s: EnvState, joint_ids: tuple[int, ...] = (13, 14)) -> torch.Tensor:
    """Sum of (q - q0)^2 over the waist roll / pitch joints (G1 indices 13, 14): keeps the torso upright
    on the waist instead of bending it to chase keypoints."""
    # select / narrow, not `x[:, list]`: indexing with a Python list builds the index on the host every step,
    # a host-to-device copy that a CUDA-graph capture of the step refuses
    err = torch.stack([s.joint_pos[:, i] - s.default_joint_pos[i] for i in joint_ids], -1)
    return err.square().sum(-1)


for _name, _fn in {
    "exb_joint_pos": exb_joint_pos, "exb_keypoint_pos": KeypointPos, "exb_root_lin_vel": exb_root_lin_vel,
    "exb_vel_direction": exb_vel_direction, "exb_root_roll_pitch": exb_root_roll_pitch,
    "exb_root_yaw": exb_root_yaw, "feet_air_time": FeetAirTime, "feet_stumble": feet_stumble,
    "waist_roll_pitch": waist_roll_pitch,
}.items():
    register_reward(_name, _fn)
