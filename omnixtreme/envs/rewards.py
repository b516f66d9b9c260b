"""Reward terms: pure functions `term(state: EnvState, **params) -> (N,)`, and the reward manager.

Tracking terms are exp(-e / std^2) kernels of BeyondMimic; `RewardManager` weights them with
`RewardsConfig`, sums them, and keeps per-term episode sums for extras["log"].
"""

from __future__ import annotations

from typing import Callable

import torch

from omnixtreme.envs.adaptive_std import AdaptiveKernelStd
from omnixtreme.envs.config import RewardsConfig, RewardTermConfig
from omnixtreme.envs.state import EnvState
from omnixtreme.envs import fastmath as fm
from omnixtreme.envs.fastmath import quat_error_angle_sq


def anchor_pos(s: EnvState, std: float) -> torch.Tensor:
    """exp(-|p_ref,anchor - p_anchor|^2 / std^2), world frame."""
    err = (s.ref_anchor_pos_w - s.anchor_pos_w).square().sum(-1)
    return torch.exp(-err / std**2)


def anchor_ori(s: EnvState, std: float) -> torch.Tensor:
    """exp(-angle(q_ref,anchor, q_anchor)^2 / std^2)."""
    return torch.exp(-quat_error_angle_sq(s.ref_anchor_quat_w, s.anchor_quat_w) / std**2)


def body_pos(s: EnvState, std: float) -> torch.Tensor:
    """exp(-mean_b |p_ref,rel,b - p_b|^2 / std^2)."""
    err = (s.ref_body_pos_rel_w - s.body_pos_w).square().sum(-1).mean(-1)
    return torch.exp(-err / std**2)


def body_ori(s: EnvState, std: float) -> torch.Tensor:
    """exp(-mean_b angle(q_ref,rel,b, q_b)^2 / std^2)."""
    err = quat_error_angle_sq(s.ref_body_quat_rel_w, s.body_quat_w).mean(-1)
    return torch.exp(-err / std**2)


def body_lin_vel(s: EnvState, std: float) -> torch.Tensor:
    """exp(-mean_b |v_ref,b - v_b|^2 / std^2), world frame."""
    err = (s.ref_body_lin_vel_w - s.body_lin_vel_w).square().sum(-1).mean(-1)
    return torch.exp(-err / std**2)


def body_ang_vel(s: EnvState, std: float) -> torch.Tensor:
    """exp(-mean_b |w_ref,b - w_b|^2 / std^2), world frame."""
    err = (s.ref_body_ang_vel_w - s.body_ang_vel_w).square().sum(-1).mean(-1)
    return torch.exp(-err / std**2)


def action_rate(s: EnvState) -> torch.Tensor:
    """|a_t - a_{t-1}|^2."""
    return (s.action - s.prev_action).square().sum(-1)


def joint_limit(s: EnvState) -> torch.Tensor:
    """Sum over joints of how far q lies outside the soft limits [rad]."""
    lo, hi = s.soft_joint_limits[:, 0], s.soft_joint_limits[:, 1]
    below = (lo - s.joint_pos).clamp_min(0.0)
    above = (s.joint_pos - hi).clamp_min(0.0)
    return (below + above).sum(-1)


def undesired_contacts(s: EnvState) -> torch.Tensor:
    """Number of undesired (non-foot) geoms in contact."""
    return s.undesired_contacts


def tracking_errors(s: EnvState, kinds) -> dict[str, torch.Tensor]:
    """(N,) error e of the built-in tracking kernels named in `kinds` (exp(-e / std^2) = the term), the
    orientation errors of the anchor and all bodies in one quaternion pass; same values as the terms."""
    out = {}
    a = s.anchor_index
    if "anchor_pos" in kinds:
        out["anchor_pos"] = (s.ref_anchor_pos_w - s.anchor_pos_w).square().sum(-1)
    if "body_pos" in kinds:
        out["body_pos"] = (s.ref_body_pos_rel_w - s.body_pos_w).square().sum(-1).mean(-1)
    if "anchor_ori" in kinds or "body_ori" in kinds:
        ref = torch.cat([s.ref_body_quat_w[:, a:a + 1], s.ref_body_quat_rel_w], 1)
        robot = torch.cat([s.body_quat_w[:, a:a + 1], s.body_quat_w], 1)
        e = fm.quat_error_angle_sq(ref, robot)  # (N, 1 + B): anchor (world), then the re-anchored bodies
        out["anchor_ori"], out["body_ori"] = e[:, 0], e[:, 1:].mean(-1)
    if "body_lin_vel" in kinds:
        out["body_lin_vel"] = (s.ref_body_lin_vel_w - s.body_lin_vel_w).square().sum(-1).mean(-1)
    if "body_ang_vel" in kinds:
        out["body_ang_vel"] = (s.ref_body_ang_vel_w - s.body_ang_vel_w).square().sum(-1).mean(-1)
    return out


RewardFn = Callable[..., torch.Tensor]

REWARD_TERMS: dict[str, RewardFn] = {
    "anchor_pos": anchor_pos,
    "anchor_ori": anchor_ori,
    "body_pos": body_pos,
    "body_ori": body_ori,
    "body_lin_vel": body_lin_vel,
    "body_ang_vel": body_ang_vel,
    "action_rate": action_rate,
    "joint_limit": joint_limit,
    "undesired_contacts": undesired_contacts,
}


_KERNELS = {anchor_pos: "anchor_pos", anchor_ori: "anchor_ori", body_pos: "body_pos", body_ori: "body_ori",
            body_lin_vel: "body_lin_vel", body_ang_vel: "body_ang_vel"}
"""Built-in exp(-e / std^2) terms -> their error in tracking_errors (the fused path of RewardManager)."""
_PENALTIES = (action_rate, joint_limit, undesired_contacts)


def register_reward(name: str, fn: RewardFn) -> None:
    """Make a term function available to RewardsConfig (e.g. extra={"knee_power": RewardTermConfig(...)}).

    `fn` may also be a class for terms with per-world memory (feet air time, periodic frame resets): the
    manager builds `fn(num_envs=, dt=, device=, **params)` once, calls it with the state each step and calls
    its `reset(done)` with the episode resets; it must update its buffers in place (CUDA graphs)."""
    REWARD_TERMS[name] = fn


def reward_terms(cfg: RewardsConfig) -> dict[str, RewardTermConfig]:
    """The enabled (non-zero weight) terms of a config, by name."""
    names = [n for n in REWARD_TERMS if hasattr(cfg, n) and isinstance(getattr(cfg, n), RewardTermConfig)]
    terms = {n: getattr(cfg, n) for n in names}
    terms.update(cfg.extra)
    return {n: t for n, t in terms.items() if t.weight != 0.0}


class RewardManager:
    """Weighted sum of reward terms with per-term episode sums (all preallocated, no host syncs)."""

    def __init__(self, cfg: RewardsConfig, num_envs: int, dt: float, device, num_clips: int = 1):
        self.cfg = cfg
        self.dt = dt
        self.scale = dt if cfg.scale_by_dt else 1.0
        self.only_positive = bool(cfg.only_positive)
        self.terms: list[tuple[str, RewardFn, float, dict]] = []
        for name, term in reward_terms(cfg).items():
            fn_name = term.func or name
            if fn_name not in REWARD_TERMS:
                raise ValueError(f"reward term '{name}': unknown function '{fn_name}' (known: {sorted(REWARD_TERMS)})")
            params = dict(term.params)
            if term.std is not None:
                params["std"] = term.std
            fn = REWARD_TERMS[fn_name]
            if isinstance(fn, type):  # stateful term: one instance per env, its params go to the constructor
                fn, params = fn(num_envs=num_envs, dt=dt, device=device, **params), {}
            self.terms.append((name, fn, float(term.weight), params))
        self.names = [t[0] for t in self.terms]
        # Fused path: the built-in exp(-e / std^2) kernels get their errors from one batched helper and
        # share one exp; the built-in penalties are computed inline; every other term is called as is.
        # All terms' columns are stacked once and weighted with one multiply (same values as term by term).
        self._plan: list[tuple[str, object]] = []
        stds = []
        for name, fn, _, params in self.terms:
            kind = _KERNELS.get(fn)
            if kind is not None and set(params) == {"std"}:
                self._plan.append(("kernel", (kind, len(stds))))
                stds.append(float(params["std"]) ** 2)
            elif fn in _PENALTIES and not params:
                self._plan.append(("penalty", fn))
            else:
                self._plan.append(("call", (fn, params)))
        self._kinds = sorted({k for tag, v in self._plan if tag == "kernel" for k in [v[0]]})
        self._std2 = torch.tensor(stds, device=device)
        self.adaptive = (AdaptiveKernelStd(self._std2, num_clips, cfg.adaptive_std_rate, cfg.adaptive_std_min_ratio)
                         if cfg.adaptive_std and stds else None)
        """Per-clip adaptive std^2 of the kernel terms (RewardsConfig.adaptive_std), or None: fixed sigmas."""
        self._kernel_names = [name for (name, *_), (tag, _) in zip(self.terms, self._plan) if tag == "kernel"]
        self._zero_clips = torch.zeros(num_envs, dtype=torch.long, device=device)
        self._weights = torch.tensor([w * self.scale for _, _, w, _ in self.terms], device=device)
        self.reward = torch.zeros(num_envs, device=device)
        self.values = torch.zeros(num_envs, len(self.terms), device=device)
        """(N, T) weighted (and dt-scaled) value of each term this step."""
        self.episode_sums = torch.zeros(num_envs, len(self.terms), device=device)
        self._logged = torch.zeros(len(self.terms), device=device)

    def compute(self, s: EnvState, clip_ids: torch.Tensor | None = None) -> torch.Tensor:
        """(N,) reward of the step; `clip_ids` (N,) pick each world's adaptive sigmas (default: clip 0)."""
        if not self.terms:
            self.reward.zero_()
            return self.reward
        kernels = None
        if len(self._std2):
            errs = tracking_errors(s, self._kinds)
            e = torch.stack([errs[v[0]] for tag, v in self._plan if tag == "kernel"], dim=-1)
            if self.adaptive is None:
                kernels = torch.exp(-e / self._std2)  # one exp over all kernel terms
            else:
                clips = self._zero_clips if clip_ids is None else clip_ids
                kernels = torch.exp(-e / self.adaptive.per_world(clips))
                self.adaptive.update(e, clips)
        cols = []
        for tag, v in self._plan:
            if tag == "kernel":
                cols.append(kernels[:, v[1]])
            elif tag == "penalty":
                cols.append(v(s))
            else:
                cols.append(v[0](s, **v[1]))
        torch.mul(torch.stack(cols, dim=-1), self._weights, out=self.values)
        torch.sum(self.values, dim=1, out=self.reward)
        if self.only_positive:
            self.reward.clamp_(min=0.0)
        self.episode_sums += self.values
        return self.reward

    def episode_log(self, done: torch.Tensor, episode_length_s: float) -> dict[str, torch.Tensor]:
        """Mean episode sum per term over the worlds that finished now, divided by the max episode length
        (Isaac Lab's convention); holds the last value on steps where no world finished (no host sync)."""
        d = done.to(self.episode_sums.dtype)
        n = d.sum()
        mean = (self.episode_sums * d.unsqueeze(1)).sum(0) / n.clamp_min(1.0) / episode_length_s
        self._logged.copy_(torch.where(n > 0, mean, self._logged))
        logged = self._logged.clone()  # rsl-rl keeps every step's dict until it logs: no shared storage
        out = {f"/Episode_Reward/{name}": logged[i] for i, name in enumerate(self.names)}
        if self.adaptive is not None:  # the sigmas in use, mean over clips
            std = self.adaptive.std2.sqrt().mean(0)
            out.update({f"/Reward_std/{name}": std[i] for i, name in enumerate(self._kernel_names)})
        return out

    def reset(self, done: torch.Tensor) -> None:
        self.episode_sums.masked_fill_(done.unsqueeze(1), 0.0)
        for _, fn, _, _ in self.terms:
            if hasattr(fn, "reset"):
                fn.reset(done)


# ExBody2's decoupled terms register themselves (reward=exbody2); imported last: they use register_reward.
from omnixtreme.envs import rewards_exbody2 as _rewards_exbody2  # noqa: E402,F401
