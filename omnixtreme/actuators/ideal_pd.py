"""Ideal PD: tau = kp (q* - q) - kd qd (+ tau_ff), clipped at the per-joint effort limit."""

from __future__ import annotations

import torch

from omnixtreme.actuators.base import ActuatorModel


class IdealPDActuator(ActuatorModel):
    def __init__(self, robot, num_worlds, device="cpu"):
        super().__init__(robot, num_worlds, device)
        # -effort_limit once, not per substep (effort_limit is a constant of the robot)
        self.register_buffer("neg_effort_limit", -self.effort_limit, persistent=False)

    def torque(self, q, qd, q_target, tau_ff=None):
        tau = self.pd(q, qd, q_target, tau_ff)
        return torch.clamp(tau, self.neg_effort_limit, self.effort_limit)

    def torque_into(self, out, q, qd, q_target, tau_ff=None):
        if type(self).torque is not IdealPDActuator.torque:  # a subclass with its own law: use it
            return super().torque_into(out, q, qd, q_target, tau_ff)
        torch.clamp(self.pd(q, qd, q_target, tau_ff), self.neg_effort_limit, self.effort_limit, out=out)
