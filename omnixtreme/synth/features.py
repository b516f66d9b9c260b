"""Robot-space motion features and their integration back to a clip.

Per control frame (D = 36): root linear velocity in the heading frame (3) | root height (1) | root roll,
pitch (2) | yaw rate (1) | joint angles (29). Heading-invariant, so one model covers every walking direction;
`features_to_clip` integrates heading and xy position back (the inverse up to the start pose).
"""

from __future__ import annotations

from pathlib import Path

import torch

from omnixtreme.envs.rewards_exbody2 import quat_to_euler_xyz, wrap_angle
from omnixtreme.motion.clip import RawClip
from omnixtreme.utils.math import quat_apply, quat_apply_inverse, quat_from_euler_xyz

FEATURE_SLICES = {"root_vel": slice(0, 3), "height": slice(3, 4), "roll_pitch": slice(4, 6), "yaw_rate": slice(6, 7),
                  "joints": slice(7, 36)}
FEATURE_DIM = 36


def heading_quat(yaw: torch.Tensor) -> torch.Tensor:
    z = torch.zeros_like(yaw)
    return torch.stack([torch.cos(yaw / 2), z, z, torch.sin(yaw / 2)], -1)


def clip_features(root_pos: torch.Tensor, root_quat: torch.Tensor, joint_pos: torch.Tensor, dt: float) -> torch.Tensor:
    """(T, 36) features of one clip at the control rate (T >= 2; velocities by forward differences, the last
    frame repeats the previous velocity)."""
    rpy = quat_to_euler_xyz(root_quat)
    yaw = rpy[:, 2]
    vel_w = torch.diff(root_pos, dim=0, append=root_pos[-1:] + (root_pos[-1:] - root_pos[-2:-1])) / dt
    yaw_rate = torch.diff(torch.unwrap(yaw) if hasattr(torch, "unwrap") else _unwrap(yaw), dim=0) / dt
    yaw_rate = torch.cat([yaw_rate, yaw_rate[-1:]])
    vel_h = quat_apply_inverse(heading_quat(yaw), vel_w)
    return torch.cat([vel_h, root_pos[:, 2:3], rpy[:, :2], yaw_rate[:, None], joint_pos], -1)


def _unwrap(a: torch.Tensor) -> torch.Tensor:
    d = wrap_angle(torch.diff(a))
    return torch.cat([a[:1], a[:1] + torch.cumsum(d, 0)])


def features_to_clip(f: torch.Tensor, dt: float, name: str = "generated", start_xy=(0.0, 0.0),
                     start_yaw: float = 0.0) -> RawClip:
    """Integrate (T, 36) features into a RawClip at 1 / dt fps (heading and xy from the start pose)."""
    f = f.detach().double().cpu()
    yaw = start_yaw + torch.cat([torch.zeros(1, dtype=f.dtype), torch.cumsum(f[:-1, 6], 0) * dt])
    vel_w = quat_apply(heading_quat(yaw), f[:, 0:3])
    xy = torch.tensor(start_xy, dtype=f.dtype) + torch.cat([torch.zeros(1, 2, dtype=f.dtype),
                                                            torch.cumsum(vel_w[:-1, :2], 0) * dt])
    pos = torch.cat([xy, f[:, 3:4]], -1)
    quat = quat_from_euler_xyz(f[:, 4], f[:, 5], yaw)
    return RawClip(name=name, path=Path(f"<generated>/{name}.csv"), fps=1.0 / dt, root_pos=pos.numpy(),
                   root_quat=quat.numpy(), joint_pos=f[:, 7:].numpy().copy())
