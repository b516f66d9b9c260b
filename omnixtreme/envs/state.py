"""EnvState: the per-step view every observation / reward / termination term reads.

It is computed once per control step from the simulator views and the reference frame, so the terms
themselves are small pure functions of an `EnvState` (and easy to test on hand-made tensors).
All tensors have the worlds as leading dimension; B = number of tracked bodies (RobotConfig.tracked_bodies).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from omnixtreme.envs.fastmath import quat_apply, quat_apply_inverse, quat_conjugate, quat_mul, yaw_quat


@dataclass
class EnvState:
    # --- robot (measured, noise-free) ---
    joint_pos: torch.Tensor
    """(N, J) joint positions."""
    joint_vel: torch.Tensor
    """(N, J) joint velocities."""
    root_quat_w: torch.Tensor
    """(N, 4) pelvis orientation (wxyz)."""
    root_lin_vel_b: torch.Tensor
    """(N, 3) pelvis linear velocity in the pelvis frame."""
    root_ang_vel_b: torch.Tensor
    """(N, 3) pelvis angular velocity in the pelvis frame."""
    body_pos_w: torch.Tensor
    """(N, B, 3) tracked body positions."""
    body_quat_w: torch.Tensor
    """(N, B, 4) tracked body orientations."""
    body_lin_vel_w: torch.Tensor
    """(N, B, 3) tracked body linear velocities."""
    body_ang_vel_w: torch.Tensor
    """(N, B, 3) tracked body angular velocities."""
    # --- reference ---
    ref_joint_pos: torch.Tensor
    """(N, J)."""
    ref_joint_vel: torch.Tensor
    """(N, J)."""
    ref_body_pos_w: torch.Tensor
    """(N, B, 3) reference body positions (world frame of the clip)."""
    ref_body_quat_w: torch.Tensor
    """(N, B, 4)."""
    ref_body_lin_vel_w: torch.Tensor
    """(N, B, 3)."""
    ref_body_ang_vel_w: torch.Tensor
    """(N, B, 3)."""
    ref_body_pos_rel_w: torch.Tensor
    """(N, B, 3) reference bodies re-anchored at the robot: xy of the robot anchor, z of the reference
    anchor, heading of the robot anchor (BeyondMimic's body_pos_relative_w)."""
    ref_body_quat_rel_w: torch.Tensor
    """(N, B, 4) reference body orientations rotated by the same heading change."""
    # --- actions and bookkeeping ---
    action: torch.Tensor
    """(N, J) action of this step."""
    prev_action: torch.Tensor
    """(N, J) action of the previous step (zeros after a reset)."""
    default_joint_pos: torch.Tensor
    """(J,) q0."""
    soft_joint_limits: torch.Tensor
    """(J, 2) soft lower / upper joint limits."""
    undesired_contacts: torch.Tensor
    """(N,) number of undesired geoms in contact (float)."""
    joint_bias: torch.Tensor | float
    """(N, J) encoder calibration offset the robot's sensors add to q (DR), or 0."""
    anchor_index: int
    """Index of the anchor (torso) among the tracked bodies."""
    ee_index: torch.Tensor
    """(E,) indices of the end effectors among the tracked bodies."""
    feet_contact: torch.Tensor | None = None
    """(N, F) bool: foot f (RobotConfig.foot_bodies) touches anything; None where not computed."""
    feet_index: torch.Tensor | None = None
    """(F,) indices of the feet among the tracked bodies, or None."""
    friction: torch.Tensor | None = None
    """(N, 1) sliding friction of the world (privileged, DR), or None."""
    motor_strength: torch.Tensor | None = None
    """(N, J) PD-gain scale of the world (privileged, DR), or None."""

    @property
    def anchor_pos_w(self) -> torch.Tensor:
        return self.body_pos_w[:, self.anchor_index]

    @property
    def anchor_quat_w(self) -> torch.Tensor:
        return self.body_quat_w[:, self.anchor_index]

    @property
    def ref_anchor_pos_w(self) -> torch.Tensor:
        return self.ref_body_pos_w[:, self.anchor_index]

    @property
    def ref_anchor_quat_w(self) -> torch.Tensor:
        return self.ref_body_quat_w[:, self.anchor_index]

    @property
    def num_envs(self) -> int:
        return self.joint_pos.shape[0]


def relative_reference(
    ref_body_pos_w: torch.Tensor,
    ref_body_quat_w: torch.Tensor,
    ref_anchor_pos_w: torch.Tensor,
    ref_anchor_quat_w: torch.Tensor,
    robot_anchor_pos_w: torch.Tensor,
    robot_anchor_quat_w: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Re-express reference bodies relative to the robot's anchor (BeyondMimic).

    The reference is moved so its anchor sits at (robot anchor x, y, reference anchor z) and turned by the
    heading (yaw) difference robot anchor vs reference anchor. Shapes: bodies (N, B, .), anchors (N, .).
    """
    delta_quat = yaw_quat(quat_mul(robot_anchor_quat_w, quat_conjugate(ref_anchor_quat_w)))  # (N, 4)
    delta_pos = torch.cat([robot_anchor_pos_w[:, :2], ref_anchor_pos_w[:, 2:3]], dim=-1)  # (N, 3)
    dq = delta_quat.unsqueeze(1)  # broadcast over the bodies (the fastmath helpers broadcast)
    pos = delta_pos.unsqueeze(1) + quat_apply(dq, ref_body_pos_w - ref_anchor_pos_w.unsqueeze(1))
    quat = quat_mul(dq, ref_body_quat_w)
    return pos, quat


def build_state(
    *,
    joint_pos, joint_vel, root_quat_w, root_lin_vel_w, root_ang_vel_b,
    body_pos_w, body_quat_w, body_lin_vel_w, body_ang_vel_w,
    ref_joint_pos, ref_joint_vel, ref_body_pos_w, ref_body_quat_w, ref_body_lin_vel_w, ref_body_ang_vel_w,
    action, prev_action, default_joint_pos, soft_joint_limits, undesired_contacts, anchor_index, ee_index,
    joint_bias=0.0, feet_contact=None, feet_index=None, friction=None, motor_strength=None,
) -> EnvState:
    """Assemble an EnvState, computing the derived quantities (body-frame velocity, relative reference)."""
    a = anchor_index
    rel_pos, rel_quat = relative_reference(
        ref_body_pos_w, ref_body_quat_w, ref_body_pos_w[:, a], ref_body_quat_w[:, a],
        body_pos_w[:, a], body_quat_w[:, a],
    )
    return EnvState(
        joint_pos=joint_pos, joint_vel=joint_vel, root_quat_w=root_quat_w,
        root_lin_vel_b=quat_apply_inverse(root_quat_w, root_lin_vel_w), root_ang_vel_b=root_ang_vel_b,
        body_pos_w=body_pos_w, body_quat_w=body_quat_w, body_lin_vel_w=body_lin_vel_w, body_ang_vel_w=body_ang_vel_w,
        ref_joint_pos=ref_joint_pos, ref_joint_vel=ref_joint_vel, ref_body_pos_w=ref_body_pos_w,
        ref_body_quat_w=ref_body_quat_w, ref_body_lin_vel_w=ref_body_lin_vel_w, ref_body_ang_vel_w=ref_body_ang_vel_w,
        ref_body_pos_rel_w=rel_pos, ref_body_quat_rel_w=rel_quat,
        action=action, prev_action=prev_action, default_joint_pos=default_joint_pos,
        soft_joint_limits=soft_joint_limits, undesired_contacts=undesired_contacts,
        anchor_index=anchor_index, ee_index=ee_index, joint_bias=joint_bias,
        feet_contact=feet_contact, feet_index=feet_index, friction=friction, motor_strength=motor_strength,
    )


def build_obs_state(
    *,
    joint_pos, joint_vel, root_quat_w, root_lin_vel_w, root_ang_vel_b, body_pos_w, body_quat_w,
    ref_joint_pos, ref_joint_vel, ref_body_pos_w, ref_body_quat_w, action, prev_action, default_joint_pos,
    soft_joint_limits, anchor_index, ee_index, joint_bias=0.0, friction=None, motor_strength=None,
) -> EnvState:
    """The part of an EnvState the observation terms read (after the masked resets of a step).

    Body velocities, the re-anchored reference (ref_body_pos_rel_w / ref_body_quat_rel_w), the reference
    velocities and the contact signals are None: they only feed rewards and terminations, which read the
    full state computed before the resets. `TrackingEnv.state` builds the full state on first read."""
    return EnvState(
        joint_pos=joint_pos, joint_vel=joint_vel, root_quat_w=root_quat_w,
        root_lin_vel_b=quat_apply_inverse(root_quat_w, root_lin_vel_w), root_ang_vel_b=root_ang_vel_b,
        body_pos_w=body_pos_w, body_quat_w=body_quat_w, body_lin_vel_w=None, body_ang_vel_w=None,
        ref_joint_pos=ref_joint_pos, ref_joint_vel=ref_joint_vel, ref_body_pos_w=ref_body_pos_w,
        ref_body_quat_w=ref_body_quat_w, ref_body_lin_vel_w=None, ref_body_ang_vel_w=None,
        ref_body_pos_rel_w=None, ref_body_quat_rel_w=None,
        action=action, prev_action=prev_action, default_joint_pos=default_joint_pos,
        soft_joint_limits=soft_joint_limits, undesired_contacts=None,
        anchor_index=anchor_index, ee_index=ee_index, joint_bias=joint_bias,
        feet_contact=None, feet_index=None, friction=friction, motor_strength=motor_strength,
    )
