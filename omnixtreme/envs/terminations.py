"""Termination terms: pure functions `term(state, threshold) -> (N,) bool` (BeyondMimic's three)."""

from __future__ import annotations

import torch

from omnixtreme.envs.config import TerminationConfig
from omnixtreme.envs.state import EnvState
from omnixtreme.envs.fastmath import projected_gravity


def bad_anchor_z(s: EnvState, threshold: float) -> torch.Tensor:
    """|z_ref - z_robot| of the anchor exceeds the threshold [m]."""
    return (s.ref_anchor_pos_w[:, 2] - s.anchor_pos_w[:, 2]).abs() > threshold


def bad_anchor_ori(s: EnvState, threshold: float) -> torch.Tensor:
    """The z components of the projected gravity in the reference vs robot anchor frame differ too much."""
    g = projected_gravity(torch.stack([s.ref_anchor_quat_w, s.anchor_quat_w], 1))[..., 2]  # both in one pass
    return (g[:, 0] - g[:, 1]).abs() > threshold


def bad_ee_z(s: EnvState, threshold: float) -> torch.Tensor:
    """Any end effector's z differs from the (re-anchored) reference by more than the threshold [m]."""
    ref_z = s.ref_body_pos_rel_w[..., 2].index_select(1, s.ee_index)  # == [:, ee_index, 2]
    z = s.body_pos_w[..., 2].index_select(1, s.ee_index)
    return ((ref_z - z).abs() > threshold).any(-1)


TERMINATION_TERMS = {"anchor_z": bad_anchor_z, "anchor_ori": bad_anchor_ori, "ee_z": bad_ee_z}


def compute_terminations(s: EnvState, cfg: TerminationConfig) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """(terminated (N,) bool, per-term masks). Thresholds are multiplied by cfg.scale (termination_scale)."""
    if not cfg.enabled:
        zero = torch.zeros(s.num_envs, dtype=torch.bool, device=s.joint_pos.device)
        return zero, {}
    parts = {name: fn(s, getattr(cfg, name) * cfg.scale) for name, fn in TERMINATION_TERMS.items()}
    out = parts["anchor_z"] | parts["anchor_ori"] | parts["ee_z"]
    return out, parts
