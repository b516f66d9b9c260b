"""Distilled students behind the Policy protocol: the flow policy and the MLP baseline, and their checkpoints.

Both read the `student` observation group (1504-D = p | c | h) through a running-stat normaliser:
  flow  `FlowPolicy` (omnixtreme/policies/flow.py): flow-matching loss, 5-step Euler sampling;
  mlp   `MLPStudent`: MLP [1024, 1024, 512] (ELU) -> action, MSE loss (Any2Track / ExBody2-style baseline).

Checkpoint (`student_<it>.pt`, written by the distill stage): {"format": "omnixtreme.student", "kind",
"model_cfg", "model" (state dict, normaliser included), "optimizer", "iteration", "train_config", ...}.
`load_policy(path)` (or eval `policy=flow_student`) rebuilds the student from a checkpoint file or a run folder.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDict
from torch import nn

from omnixtreme.policies.base import (is_numbered_checkpoint, load_numbered_checkpoint, numbered_checkpoints,
                                      register_policy)
from omnixtreme.policies.flow import FlowConfig, FlowPolicy, RunningNormalizer, mlp

FORMAT = "omnixtreme.student"


@dataclass
class MLPStudentConfig:
    """Sizes of the MLP baseline student."""

    obs_dim: int = 1504
    """Student observation width."""
    action_dim: int = 29
    """Joints."""
    hidden_dims: list[int] = field(default_factory=lambda: [1024, 1024, 512])
    """Hidden widths (ELU)."""
    normalizer_eps: float = 1e-2
    """eps of the observation normaliser's std."""

    @classmethod
    def tiny(cls, **kw) -> "MLPStudentConfig":
        return cls(**{"hidden_dims": [64, 64], **kw})


class MLPStudent(nn.Module):
    """Deterministic MLP student trained by MSE on the expert actions."""

    kind = "mlp"

    def __init__(self, cfg: MLPStudentConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or MLPStudentConfig()
        self.normalizer = RunningNormalizer(cfg.obs_dim, cfg.normalizer_eps)
        self.net = mlp([cfg.obs_dim, *cfg.hidden_dims, cfg.action_dim], nn.ELU)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(self.normalizer(obs))

    def act(self, obs: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        return self(obs)

    def loss(self, obs: torch.Tensor, a_expert: torch.Tensor) -> torch.Tensor:
        return (self(obs) - a_expert).square().mean()

    def param_count(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def config_dict(self) -> dict:
        return asdict(self.cfg)


def build_student(kind: str, model_cfg: dict) -> nn.Module:
    """A fresh student of `kind` ("flow" | "mlp") from a config dict (FlowConfig / MLPStudentConfig fields)."""
    if kind == "flow":
        return FlowPolicy(FlowConfig(**model_cfg))
    if kind == "mlp":
        return MLPStudent(MLPStudentConfig(**model_cfg))
    raise ValueError(f"student kind '{kind}': use 'flow' or 'mlp'")


def save_student(path: Path, model: nn.Module, **extra) -> None:
    """Atomic write of a student checkpoint (see the module docstring)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save({"format": FORMAT, "kind": model.kind, "model_cfg": model.config_dict(),
                "model": model.state_dict(), **extra}, tmp)
    tmp.replace(path)


def student_checkpoints(run_dir: Path) -> list[Path]:
    """`student_<it>.pt` files of a run folder, oldest first."""
    return numbered_checkpoints(run_dir, "student")


def read_student(path: str | Path, device: str = "cpu") -> tuple[nn.Module, dict]:
    """(student module, checkpoint dict) of a checkpoint file or a run folder (its latest checkpoint)."""
    p, saved = load_numbered_checkpoint(path, "student", FORMAT, "distilled student", device)
    model = build_student(saved["kind"], saved["model_cfg"])
    model.load_state_dict(saved["model"])
    saved["path"] = p
    return model.to(device).eval(), saved


class StudentPolicy(nn.Module):
    """Policy-protocol wrapper of a flow or MLP student; the flow's initial noise comes from a seeded
    generator, so a rollout is reproducible (`seed`)."""

    obs_groups = ("student",)

    def __init__(self, model: nn.Module, train_config: dict | None = None, checkpoint: Path | None = None,
                 iteration: int | None = None, seed: int = 0):
        super().__init__()
        self.model = model.eval()
        self.train_config = train_config
        self.checkpoint = checkpoint
        self.iteration = iteration
        device = next(model.parameters()).device
        self.generator = torch.Generator(device=device)
        self.generator.manual_seed(int(seed))

    @classmethod
    def can_load(cls, path: Path) -> bool:
        path = Path(path)
        if path.is_dir():
            return bool(student_checkpoints(path))
        return is_numbered_checkpoint(path, "student")

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str = "cpu") -> "StudentPolicy":
        model, saved = read_student(path, device)
        return cls(model, saved.get("train_config"), saved["path"], saved.get("iteration"))

    @torch.no_grad()
    def forward(self, obs: TensorDict) -> torch.Tensor:
        return self.model.act(obs["student"], generator=self.generator)

    def reset(self, dones: torch.Tensor) -> None:  # the history lives in the env's observation
        pass


register_policy("flow_student", StudentPolicy)
