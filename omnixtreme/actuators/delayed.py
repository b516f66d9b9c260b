"""Action delay: wraps any actuator model and feeds it the PD target from `delay` physics steps ago.

The delay is per world (integer physics steps, randomisable). A shift register rather than a ring index
keeps every call the same sequence of tensor ops, so it can live inside a captured CUDA graph.
"""

from __future__ import annotations

import torch

from omnixtreme.actuators.base import ActuatorModel, make_actuator


class DelayedActuator(ActuatorModel):
    def __init__(self, robot, num_worlds, device="cpu", inner: str = "ideal_pd", max_delay: int = 4,
                 delay: int = 0, **inner_params):
        super().__init__(robot, num_worlds, device)
        if not 0 <= delay <= max_delay:
            raise ValueError(f"delay {delay} must lie in [0, max_delay={max_delay}] physics steps")
        self.inner = make_actuator(inner, robot, num_worlds, device, **inner_params)
        # Share the gain buffers with the inner model so set_gains/DR reach the law that uses them.
        self.kp, self.kd = self.inner.kp, self.inner.kd
        self.max_delay = max_delay
        self.register_buffer("delay", torch.full((num_worlds,), delay, dtype=torch.long, device=device))
        self.register_buffer("history", torch.zeros(num_worlds, max_delay + 1, robot.num_joints, device=device))
        self.register_buffer("primed", torch.zeros(num_worlds, dtype=torch.bool, device=device))

    def _delayed_target(self, q_target):
        # After a reset the history is filled with the first target, so a delayed world starts holding it.
        fresh = (~self.primed).view(-1, 1, 1)
        # elementwise where with out aliasing an input exactly: safe, and no copy of a temporary
        torch.where(fresh, q_target.unsqueeze(1).expand_as(self.history), self.history, out=self.history)
        self.primed.fill_(True)
        shifted = torch.cat([q_target.unsqueeze(1), self.history[:, :-1]], dim=1)
        self.history.copy_(shifted)
        index = self.delay.view(-1, 1, 1).expand(-1, 1, self.num_joints)
        return torch.gather(self.history, 1, index).squeeze(1)

    def torque(self, q, qd, q_target, tau_ff=None):
        return self.inner.torque(q, qd, self._delayed_target(q_target), tau_ff)

    def torque_into(self, out, q, qd, q_target, tau_ff=None):
        if type(self).torque is not DelayedActuator.torque:  # a subclass with its own law: use it
            return super().torque_into(out, q, qd, q_target, tau_ff)
        self.inner.torque_into(out, q, qd, self._delayed_target(q_target), tau_ff)

    def set_delay(self, delay: torch.Tensor) -> None:
        self.delay.copy_(delay.clamp(0, self.max_delay).to(self.delay.dtype))

    def reset(self, mask=None):
        if mask is None:
            self.primed.fill_(False)
        else:
            self.primed.masked_fill_(mask, False)
        self.inner.reset(mask)
