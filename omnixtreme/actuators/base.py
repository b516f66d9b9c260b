"""The actuator interface every model implements, and the registry Hydra picks models from.

An actuator model turns (q, qd, q_target) into joint torques once per physics substep. Models are torch
modules with per-world buffers (kp, kd, ...) so domain randomisation can write into them, and they use only
static-shape tensor ops so the simulator can capture them in one CUDA graph with the physics.
"""

from __future__ import annotations

import importlib

import torch
from torch import nn

from omnixtreme.robot import RobotConfig


class ActuatorModel(nn.Module):
    """Base class: PD gains per world, effort limit per joint, `torque(...)` per substep."""

    def __init__(self, robot: RobotConfig, num_worlds: int, device: torch.device | str = "cpu"):
        super().__init__()
        self.robot = robot
        self.num_worlds = num_worlds
        self.num_joints = robot.num_joints
        ones = torch.ones(num_worlds, 1, device=device)
        # Per-world copies so DR (kp/kd scaling) and identified models can differ per world.
        self.register_buffer("kp", ones * robot.tensor("kp", device))
        self.register_buffer("kd", ones * robot.tensor("kd", device))
        self.register_buffer("effort_limit", robot.tensor("effort_limit", device))

    def pd(self, q: torch.Tensor, qd: torch.Tensor, q_target: torch.Tensor, tau_ff: torch.Tensor | None = None):
        tau = self.kp * (q_target - q) - self.kd * qd
        return tau if tau_ff is None else tau + tau_ff

    def torque(
        self, q: torch.Tensor, qd: torch.Tensor, q_target: torch.Tensor, tau_ff: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Joint torques (num_worlds, num_joints) for measured q, qd and commanded PD targets."""
        raise NotImplementedError

    def torque_into(self, out: torch.Tensor, q: torch.Tensor, qd: torch.Tensor, q_target: torch.Tensor,
                    tau_ff: torch.Tensor | None = None) -> None:
        """Write torque(...) into `out` (the simulator's ctrl buffer); models may override it to compute the
        last op straight into `out` (one copy less per substep)."""
        out.copy_(self.torque(q, qd, q_target, tau_ff))

    def forward(self, q, qd, q_target, tau_ff=None):
        return self.torque(q, qd, q_target, tau_ff)

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Clear internal state (delay buffers, filters) of the worlds where `mask` is True."""

    def set_gains(self, kp: torch.Tensor | None = None, kd: torch.Tensor | None = None) -> None:
        """Overwrite gains in place (keeps the buffers' storage, so captured CUDA graphs stay valid)."""
        if kp is not None:
            self.kp.copy_(kp.expand_as(self.kp))
        if kd is not None:
            self.kd.copy_(kd.expand_as(self.kd))


_REGISTRY: dict[str, str] = {
    "ideal_pd": "omnixtreme.actuators.ideal_pd:IdealPDActuator",
    "envelope": "omnixtreme.actuators.envelope:EnvelopeActuator",
    "delayed": "omnixtreme.actuators.delayed:DelayedActuator",
    "identified": "omnixtreme.actuators.identified:IdentifiedActuator",
}


def register_actuator(name: str, target: str) -> None:
    """Register a model under a short name; `target` is "module.path:ClassName"."""
    _REGISTRY[name] = target


def _resolve(name: str) -> type[ActuatorModel]:
    target = _REGISTRY.get(name, name)
    if ":" not in target:
        raise ValueError(
            f"unknown actuator model '{name}': use one of {sorted(_REGISTRY)} or 'package.module:ClassName'"
        )
    module, cls = target.split(":", 1)
    return getattr(importlib.import_module(module), cls)


def make_actuator(
    name: str, robot: RobotConfig, num_worlds: int, device: torch.device | str = "cpu", **params
) -> ActuatorModel:
    """Build an actuator model by registry name or class path. `delayed` takes `inner=<name>` and its params."""
    cls = _resolve(name)
    try:
        return cls(robot, num_worlds, device, **params)
    except TypeError as exc:
        raise ValueError(f"bad parameters for actuator model '{name}': {exc}") from exc
