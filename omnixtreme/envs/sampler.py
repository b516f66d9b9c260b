"""Failure-weighted (adaptive) start-frame sampling across all clips (BeyondMimic's adaptive sampling).

Every clip is cut into time bins of `bin_duration_s`; the bins of all clips form one global array.
Terminations (not time-outs) add 1 to the bin the failing world was in; once per env step the counts are
folded into an EMA (rate alpha). A bin's raw weight is fail_ema_b + uniform_ratio / bins_in_clip(b); as in
BeyondMimic it is then smoothed by a non-causal kernel (bin b gets sum_i lambda^i w_{b+i} / sum_i lambda^i,
i < kernel_size, the clip's last bin repeated past its end), so a failure also raises the bins leading up to it.
A single clip behaves like BeyondMimic, and with no failures every clip gets equal mass.
A world draws a bin by inverse-CDF on the cumulative weights, restricted to its clip's bins when the world
has a fixed clip, or over all bins otherwise; the frame is uniform inside the bin. Everything is static-shape
tensor code (no host syncs, no boolean indexing).
"""

from __future__ import annotations

import math

import torch

from omnixtreme.envs.config import SamplerConfig


class AdaptiveSampler:
    def __init__(self, cfg: SamplerConfig, clip_num_frames: torch.Tensor, control_dt: float, device,
                 generator: torch.Generator | None = None):
        if cfg.mode not in ("adaptive", "uniform", "start"):
            raise ValueError(f"sampler mode '{cfg.mode}': use adaptive, uniform or start")
        self.cfg = cfg
        self.device = device
        self.generator = generator
        frames = [int(n) for n in clip_num_frames.tolist()]  # init only
        self.bin_frames = max(1, int(round(cfg.bin_duration_s / control_dt)))
        bins = [max(1, math.ceil(n / self.bin_frames)) for n in frames]
        self.num_clips = len(frames)
        self.clip_num_frames = torch.as_tensor(frames, dtype=torch.long, device=device)
        self.clip_num_bins = torch.as_tensor(bins, dtype=torch.long, device=device)
        offsets = [0]
        for b in bins:
            offsets.append(offsets[-1] + b)
        self.clip_bin_offset = torch.as_tensor(offsets[:-1], dtype=torch.long, device=device)
        self.num_bins = offsets[-1]
        self.bin_clip = torch.repeat_interleave(torch.arange(self.num_clips, device=device), self.clip_num_bins)
        self.bin_local = torch.arange(self.num_bins, device=device) - self.clip_bin_offset[self.bin_clip]
        self.uniform = (cfg.uniform_ratio / self.clip_num_bins.float())[self.bin_clip]
        # Smoothing kernel (BeyondMimic: size 3, lambda 0.8): (num_bins, K) indices of bins b..b+K-1, clamped to
        # the last bin of b's clip (replicate padding per clip), and the normalised kernel weights.
        k = max(1, int(cfg.kernel_size))
        clip_last_bin = (self.clip_bin_offset + self.clip_num_bins - 1)[self.bin_clip]
        ahead = torch.arange(self.num_bins, device=device).unsqueeze(1) + torch.arange(k, device=device)
        self._kernel_index = torch.minimum(ahead, clip_last_bin.unsqueeze(1))
        kernel = torch.tensor([float(cfg.kernel_lambda) ** i for i in range(k)], device=device)
        self._kernel = kernel / kernel.sum()
        self.fail_ema = torch.zeros(self.num_bins, device=device)
        # The last frame would time out at once; a world starts at most one frame before it.
        self._last_start_of_clip = (self.clip_num_frames - 2).clamp_min(0)
        self._fail_now = torch.zeros(self.num_bins, device=device)

    # ----------------------------------------------------------------------------------------- updates
    def bin_of(self, clip_ids: torch.Tensor, frame_ids: torch.Tensor) -> torch.Tensor:
        local = torch.minimum(frame_ids // self.bin_frames, self.clip_num_bins[clip_ids] - 1)
        return self.clip_bin_offset[clip_ids] + local

    def record_failures(self, clip_ids: torch.Tensor, frame_ids: torch.Tensor, failed: torch.Tensor) -> None:
        """Count the worlds that terminated (failed, (N,) bool) in the bins they were in."""
        self._fail_now.scatter_add_(0, self.bin_of(clip_ids, frame_ids), failed.to(self._fail_now.dtype))

    def step(self) -> None:
        """Fold this step's failure counts into the EMA (call once per env step)."""
        self.fail_ema.mul_(1.0 - self.cfg.alpha).add_(self._fail_now, alpha=self.cfg.alpha)
        self._fail_now.zero_()

    # ---------------------------------------------------------------------------------------- sampling
    def weights(self) -> torch.Tensor:
        """Unnormalised per-bin sampling weights (failure EMA + uniform mass, smoothed by the kernel)."""
        w = self.fail_ema + self.uniform
        if self._kernel.numel() == 1:
            return w
        return (w[self._kernel_index] * self._kernel).sum(-1)

    def probabilities(self, clip: int | None = None) -> torch.Tensor:
        """Normalised bin probabilities over all bins, or over one clip's bins (for logging / tests)."""
        w = self.weights()
        if clip is not None:
            o, n = int(self.clip_bin_offset[clip]), int(self.clip_num_bins[clip])
            w = w[o:o + n]
        return w / w.sum()

    def sample(self, num: int, clip_ids: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Draw (clip_ids, frame_ids), each (num,). clip_ids given: frames of those clips; else any clip."""
        g = self.generator
        u = torch.rand(num, device=self.device, generator=g)
        if self.cfg.mode == "start" or self.cfg.mode == "uniform":
            if clip_ids is None:
                # Uniform over clips (as the adaptive sampler is with no failures), then over time.
                clip_ids = (u * self.num_clips).long().clamp_(max=self.num_clips - 1)
                u = torch.rand(num, device=self.device, generator=g)
            if self.cfg.mode == "start":
                return clip_ids, torch.zeros_like(clip_ids)
            n = self.clip_num_frames[clip_ids]
            return clip_ids, torch.minimum((u * n).long(), self._last_start(clip_ids))

        cdf = torch.cumsum(self.weights(), 0)
        if clip_ids is None:
            target = u * cdf[-1]  # == 0 + u * (total - 0)
        else:
            cdf0 = torch.cat([cdf.new_zeros(1), cdf])  # cdf0[b] = weight of the bins before b
            first = self.clip_bin_offset[clip_ids]
            lo = cdf0[first]
            hi = cdf0[first + self.clip_num_bins[clip_ids]]
            target = lo + u * (hi - lo)
        bins = torch.searchsorted(cdf, target.unsqueeze(-1), right=True).squeeze(-1).clamp_(0, self.num_bins - 1)
        if clip_ids is not None:  # guard against round-off at the clip's upper edge
            bins = torch.minimum(torch.maximum(bins, first), first + self.clip_num_bins[clip_ids] - 1)
        clips = self.bin_clip[bins]
        v = torch.rand(num, device=self.device, generator=g)
        start = self.bin_local[bins] * self.bin_frames
        width = (self.clip_num_frames[clips] - start).clamp_(max=self.bin_frames)
        frame = start + (v * width).long()
        return clips, torch.minimum(frame, self._last_start(clips))

    def _last_start(self, clips: torch.Tensor) -> torch.Tensor:
        return self._last_start_of_clip[clips]

    def log(self) -> dict[str, torch.Tensor]:
        """Normalised entropy and top-1 probability of the global bin distribution (0-d tensors)."""
        p = self.weights()
        p = p / p.sum()
        h = -(p * (p + 1e-12).log()).sum()
        h = h / math.log(self.num_bins) if self.num_bins > 1 else torch.ones((), device=self.device)
        return {"/Sampler/entropy": h, "/Sampler/top1_prob": p.max()}
