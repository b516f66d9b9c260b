"""Adaptive tracking sigmas (PBHC / KungfuBot's adaptive motion tracking), per clip.

A kernel exp(-e / std^2) only pulls the policy while e is of the order of std^2. BeyondMimic's sigmas (body
positions 0.3 m) are wide enough to get a falling robot going, but once the body error is 5 cm a 1 cm gain moves
the term by ~1 %: the experts of docs/results/experts.md stalled at 50-80 mm with their feet 13 cm off laterally
(a wide stance the kernel barely charges for). PBHC shows the kernel is most informative when std^2 equals the
error the policy currently makes, and sets std^2 <- min(std^2, running mean of e).

Here each clip has its own std^2 per kernel term: a running mean (EMA over env steps of the mean error of the
worlds on that clip) and std^2 = min(std^2, EMA), never below (min_ratio * configured std)^2. The state is two
(clips, terms) tensors updated in place (no host syncs: safe inside the env's CUDA graph) and is saved with the
expert stage's training state so a resumed run keeps its sigmas.
"""

from __future__ import annotations

import torch


class AdaptiveKernelStd:
    """Per-clip std^2 of the exp(-e / std^2) tracking kernels, shrinking with the running mean error."""

    def __init__(self, std2: torch.Tensor, num_clips: int, rate: float, min_ratio: float):
        if not 0.0 < rate <= 1.0:
            raise ValueError(f"rewards.adaptive_std_rate must lie in (0, 1], got {rate}")
        if not 0.0 < min_ratio <= 1.0:
            raise ValueError(f"rewards.adaptive_std_min_ratio must lie in (0, 1], got {min_ratio}")
        self.rate = float(rate)
        self.floor = std2 * min_ratio**2
        self.std2 = std2.expand(num_clips, -1).clone()  # (C, K), from the configured std^2 (its ceiling: min only)
        self.ema = self.std2.clone()  # the running means start at the configured std^2 too

    def per_world(self, clip_ids: torch.Tensor) -> torch.Tensor:
        """(N, K) std^2 of every world's clip."""
        return self.std2.index_select(0, clip_ids)

    def update(self, errors: torch.Tensor, clip_ids: torch.Tensor) -> None:
        """Fold one step's (N, K) kernel errors into the per-clip running means and shrink std^2 to them."""
        sums = torch.zeros_like(self.ema).index_add_(0, clip_ids, errors)
        counts = torch.zeros_like(self.ema[:, 0]).index_add_(0, clip_ids, torch.ones_like(errors[:, 0])).unsqueeze(1)
        step_mean = sums / counts.clamp_min(1.0)
        moved = torch.lerp(self.ema, step_mean, self.rate)
        self.ema.copy_(torch.where(counts > 0, moved, self.ema))  # clips no world tracks now keep their mean
        torch.maximum(torch.minimum(self.std2, self.ema), self.floor, out=self.std2)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"std2": self.std2.detach().cpu(), "ema": self.ema.detach().cpu()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> bool:
        """Restore a saved state; False (and nothing changed) when it is for other clips or terms."""
        if state["std2"].shape != self.std2.shape:
            return False
        self.std2.copy_(state["std2"].to(self.std2.device))
        self.ema.copy_(state["ema"].to(self.ema.device))
        return True
