"""The whole tracking-env step as one CUDA graph.

At thousands of worlds the physics is one graph replay, but the env's own work (state, rewards,
terminations, masked resets, observations) is hundreds of small torch kernels whose launch cost on the CPU
would rival the physics. Every one of them is static-shape and sync-free, so the full step — action ->
PD targets -> physics substeps -> state -> reward -> termination -> reset -> observations — is captured
once and replayed. The simulator's own graphs are bypassed inside the capture (`Simulator.inline`), so the
physics is recorded into this graph rather than launched as a nested graph.
"""

from __future__ import annotations

import logging

import torch
from tensordict import TensorDict

from omnixtreme.sim.cuda_graph import capture_or_none

log = logging.getLogger(__name__)


class GraphedStep:
    """`step(actions)` replays a captured env step; outputs are cloned so callers may keep them (the scalar
    logs as views of one clone)."""

    def __init__(self, env, eager_step):
        self.env = env
        self.actions = torch.zeros(env.num_envs, env.num_actions, device=env.device)
        self._outputs = None

        def body():
            with env.sim.inline():
                self._outputs = eager_step(self.actions)
            # The eager step rebinds env._obs; replays rewrite these captured tensors in place. env.state
            # is not read here: the step leaves it stale and the first reader after a replay rebuilds it
            # (eagerly, from the simulator buffers the replay wrote).
            self._obs = env._obs
            # The scalar logs (~20 0-d tensors) in one tensor, inside the graph: one clone per replay.
            self._log_keys, self._log_flat = pack_log(self._outputs[3]["log"])

        self.graph = capture_or_none(body, env.device, "TrackingEnv.step", generators=(env.generator,))

    @property
    def captured(self) -> bool:
        return self.graph is not None

    def step(self, actions: torch.Tensor):
        self.actions.copy_(actions)
        self.graph.replay()
        self.env._invalidate_state()  # what readers of env.state must see: rebuilt from this step's buffers
        self.env._obs = self._obs
        obs, reward, done, extras = self._outputs
        obs = TensorDict({k: v.clone() for k, v in obs.items()}, batch_size=obs.batch_size, device=obs.device)
        if self._log_flat is not None:  # views of one fresh tensor: callers may keep them
            log = dict(zip(self._log_keys, self._log_flat.clone().unbind(0)))
        else:
            log = {k: v.clone() if isinstance(v, torch.Tensor) else v for k, v in extras["log"].items()}
        extras = {k: v.clone() if isinstance(v, torch.Tensor) else v for k, v in extras.items() if k != "log"} | {
            "log": log}
        return obs, reward.clone(), done.clone(), extras


def pack_log(log: dict) -> tuple[list[str] | None, torch.Tensor | None]:
    """(keys, (L,) stack of the values) when every value of `log` is a 0-d tensor of one dtype and device, else
    (None, None); `dict(zip(keys, flat.unbind(0)))` gives the same values back."""
    vals = list(log.values())
    if not vals or not all(isinstance(v, torch.Tensor) and v.dim() == 0 for v in vals):
        return None, None
    if len({(v.dtype, v.device) for v in vals}) != 1:
        return None, None
    return list(log), torch.stack(vals)
