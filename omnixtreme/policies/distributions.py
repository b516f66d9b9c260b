"""rsl-rl output distributions without host syncs.

`torch.normal(mean, std)` (what `Normal.sample()` calls) checks `std >= 0` with a host read of `std.min()`: on
CUDA every action sample of a rollout step, and every PPO mini-batch (rsl-rl's update re-runs the actor with
`stochastic_output=True`), waits for the GPU to drain. The reparameterised draw mean + std * eps is the same
distribution without that read; the std is clamped positive by rsl-rl's `update` anyway.
"""

from __future__ import annotations

import torch
from rsl_rl.modules.distribution import GaussianDistribution


class SyncFreeGaussian(GaussianDistribution):
    """rsl-rl's GaussianDistribution (same parameters, log-prob, entropy, KL) whose `sample` never reads the
    device back."""

    def sample(self) -> torch.Tensor:
        d = self._distribution
        return d.loc + d.scale * torch.randn_like(d.loc)


__all__ = ["SyncFreeGaussian"]
