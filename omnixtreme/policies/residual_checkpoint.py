"""Residual checkpoints (`residual_<it>.pt`) and their Policy-protocol loader `residual` (eval, export).

A checkpoint is self-contained: the frozen flow base's config and weights travel with the residual actor,
so eval / export never depend on the base's file still being where training found it.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict
from torch import nn

from omnixtreme.policies.base import (is_numbered_checkpoint, load_numbered_checkpoint, numbered_checkpoints,
                                      register_policy)
from omnixtreme.policies.flow import FlowConfig, FlowPolicy
from omnixtreme.policies.residual import ResidualActor, ResidualConfig, residual_index

FORMAT = "omnixtreme.residual"


def actor_from_rsl_rl(model, cfg: ResidualConfig) -> ResidualActor:
    """ResidualActor holding an rsl-rl MLPModel actor's mean network and normaliser (rsl-rl's
    EmpiricalNormalization and ours compute the same (x − mean) / (std + eps))."""
    actor = ResidualActor(cfg)
    norm = model.obs_normalizer
    if abs(float(norm.eps) - actor.normalizer.eps) > 1e-12:
        raise ValueError(f"normaliser eps differs: rsl-rl {norm.eps}, residual actor {actor.normalizer.eps}")
    with torch.no_grad():
        actor.normalizer.mean.copy_(norm._mean.reshape(-1))
        actor.normalizer.var.copy_(norm._std.reshape(-1).square())
        actor.normalizer.count.fill_(float(getattr(norm, "count", 0)))
    actor.net.load_state_dict({k: v.detach().cpu() for k, v in model.mlp.state_dict().items()})
    return actor


def save_residual(path: Path, actor: ResidualActor, base: FlowPolicy, base_path: str, **extra) -> Path:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save({"format": FORMAT, "actor_cfg": actor.config_dict(), "actor": actor.state_dict(),
                "base": str(base_path), "base_model_cfg": base.config_dict(), "base_model": base.state_dict(),
                **extra}, tmp)
    tmp.replace(path)
    return path


def residual_checkpoints(run_dir: Path) -> list[Path]:
    return numbered_checkpoints(run_dir, "residual")


def read_residual(path: str | Path, device: str = "cpu") -> tuple[FlowPolicy, ResidualActor, dict]:
    """(flow base, residual actor, checkpoint dict with "path") of a file or a run folder (latest file)."""
    p, saved = load_numbered_checkpoint(path, "residual", FORMAT, "residual", device)
    base = FlowPolicy(FlowConfig(**saved["base_model_cfg"]))
    base.load_state_dict(saved["base_model"])
    actor = ResidualActor(ResidualConfig(**saved["actor_cfg"]))
    actor.load_state_dict(saved["actor"])
    saved["path"] = p
    return base.to(device).eval(), actor.to(device).eval(), saved


class ResidualPolicy(nn.Module):
    """a = a_flow + a_res on the `student` group (the residual observation is built from it, as in training)."""

    obs_groups = ("student",)

    def __init__(self, base: FlowPolicy, actor: ResidualActor, checkpoint: Path | None = None,
                 train_config: dict | None = None, iteration: int | None = None, seed: int = 0):
        super().__init__()
        from omnixtreme.envs.observations import group_layouts

        self.base, self.actor = base.eval(), actor.eval()
        self.checkpoint, self.train_config, self.iteration = checkpoint, train_config, iteration
        layout = group_layouts(base.cfg.action_dim, 1, base.cfg.history)["student"]
        device = next(base.parameters()).device
        self.register_buffer("index", residual_index(layout.slices).to(device))
        self.generator = torch.Generator(device=device)
        self.generator.manual_seed(int(seed))

    @classmethod
    def can_load(cls, path: Path) -> bool:
        path = Path(path)
        if path.is_dir():
            return bool(residual_checkpoints(path))
        return is_numbered_checkpoint(path, "residual")

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str = "cpu") -> "ResidualPolicy":
        base, actor, saved = read_residual(path, device)
        return cls(base, actor, saved["path"], saved.get("train_config"), saved.get("iteration"))

    @torch.no_grad()
    def act_with_noise(self, student: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        a_flow = self.base.sample(student, noise=noise, generator=self.generator)
        return a_flow + self.actor(torch.cat([student[:, self.index], a_flow], dim=-1))

    def forward(self, obs: TensorDict) -> torch.Tensor:
        return self.act_with_noise(obs["student"])

    def reset(self, dones: torch.Tensor) -> None:
        pass


register_policy("residual", ResidualPolicy)

__all__ = ["FORMAT", "ResidualPolicy", "actor_from_rsl_rl", "read_residual", "residual_checkpoints",
           "save_residual"]
