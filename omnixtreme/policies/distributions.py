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


class ExpertGaussian(SyncFreeGaussian):
    """One action-noise std per expert for batched experts (`policies/batched_mlp.py`), so each expert's
    exploration is its own, as in a run of its own. std_param is (E, A); `update` expands it over a batch
    laid out expert-major (E equal consecutive groups: `BatchedMLP.expert_major`)."""

    def __init__(self, output_dim: int, num_experts: int = 1, init_std: float = 1.0, **kwargs):
        if kwargs.get("std_type", "scalar") != "scalar":
            raise ValueError("ExpertGaussian supports std_type 'scalar' only")
        super().__init__(output_dim, init_std=init_std, **kwargs)
        self.num_experts = int(num_experts)
        self.std_param = torch.nn.Parameter(init_std * torch.ones(self.num_experts, output_dim),
                                            requires_grad=self.std_param.requires_grad)

    def update(self, mlp_output: torch.Tensor) -> None:
        rows = mlp_output.shape[0]
        if rows % self.num_experts:
            raise ValueError(f"ExpertGaussian: a batch of {rows} rows is not {self.num_experts} equal expert groups")
        std = self.std_param.clamp(self.std_range[0], self.std_range[1])
        std = std.repeat_interleave(rows // self.num_experts, dim=0)
        self._distribution = torch.distributions.Normal(mlp_output, std)


__all__ = ["ExpertGaussian", "SyncFreeGaussian"]
