"""Tracking metrics of OmniXtreme App. H as small pure functions, plus a per-world accumulator.

Per control step t and world (B tracked bodies, reference aligned to the robot through the torso/anchor pose,
BeyondMimic's relative-body frame):
    e_pos(t) = mean_i |p_ref,i - p_robot,i|                     [m]
    e_vel(t) = mean_i |v_ref,i - v_robot,i|                     [m/s]
    e_acc(t) = mean_i |a_ref,i - a_robot,i|,  a = (v_t - v_{t-1}) / dt   [m/s^2]  (not on the first step after reset)
Reported per clip, pooled over the alive steps of all its rollouts:
    MPJPE [mm] = 1000 mean e_pos;  dvel [mm/frame] = 1000 dt mean e_vel;  dacc [mm/frame^2] = 1000 dt^2 mean e_acc
    success = fraction of rollouts whose episode ended by time-out (window end), not by termination.
Standard errors treat each rollout as one independent sample: MPJPE's is the ratio estimator's (the pooled
mean is a ratio of per-rollout sums), success's the binomial one; the aggregate's are those of the mean over clips.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass

import torch

from omnixtreme.utils.math import quat_apply, quat_conjugate, quat_mul, yaw_quat

METRIC_KEYS = ("mpjpe_mm", "dvel_mm_per_frame", "dacc_mm_per_frame2", "success")


# ------------------------------------------------------------------------------------------- per step
def heading_alignment(ref_anchor_quat_w: torch.Tensor, robot_anchor_quat_w: torch.Tensor) -> torch.Tensor:
    """(N, 4) yaw rotation taking the reference anchor's heading to the robot anchor's (BeyondMimic)."""
    return yaw_quat(quat_mul(robot_anchor_quat_w, quat_conjugate(ref_anchor_quat_w)))


def rotate_bodies(quat: torch.Tensor, vec: torch.Tensor) -> torch.Tensor:
    """Rotate (N, B, 3) vectors by one (N, 4) quaternion per world."""
    return quat_apply(quat.unsqueeze(1).expand(*vec.shape[:-1], 4), vec)


def mean_body_error(ref: torch.Tensor, robot: torch.Tensor) -> torch.Tensor:
    """(N,) mean over bodies of the Euclidean distance between (N, B, 3) tensors."""
    return (ref - robot).norm(dim=-1).mean(-1)


def finite_difference(x: torch.Tensor, x_prev: torch.Tensor, dt: float) -> torch.Tensor:
    """Backward difference (x_t - x_{t-1}) / dt."""
    return (x - x_prev) / dt


def mpjpe_mm(mean_pos_error_m: float) -> float:
    """Mean body-position error [m] -> MPJPE [mm]."""
    return 1000.0 * mean_pos_error_m


def vel_mm_per_frame(mean_vel_error: float, dt: float) -> float:
    """Mean velocity error [m/s] -> [mm/frame]."""
    return 1000.0 * dt * mean_vel_error


def acc_mm_per_frame2(mean_acc_error: float, dt: float) -> float:
    """Mean acceleration error [m/s^2] -> [mm/frame^2]."""
    return 1000.0 * dt * dt * mean_acc_error


# ------------------------------------------------------------------------------------------ accumulate
class MetricAccumulator:
    """Per-world sums of the step errors over alive steps, and how each world's first episode ended.

    `update()` is called once per control step with the step's errors; a world stops counting after its first
    episode ends (later auto-reset episodes are ignored). Steps that end an episode (done) are not counted:
    after them the env has already reset the world, so the post-step state is not the rollout's.
    """

    def __init__(self, num_worlds: int, device="cpu"):
        z = lambda dtype=torch.float64: torch.zeros(num_worlds, dtype=dtype, device=device)  # noqa: E731
        self.pos_sum, self.vel_sum, self.acc_sum = z(), z(), z()
        self.steps, self.acc_steps = z(torch.long), z(torch.long)
        self.alive = torch.ones(num_worlds, dtype=torch.bool, device=device)
        self.success = torch.zeros(num_worlds, dtype=torch.bool, device=device)
        self.ended = torch.zeros(num_worlds, dtype=torch.bool, device=device)

    def update(self, pos_err: torch.Tensor, vel_err: torch.Tensor, acc_err: torch.Tensor | None,
               done: torch.Tensor, time_out: torch.Tensor) -> None:
        """Errors (N,) of this step; acc_err None on the first step after reset; done / time_out (N,) bool."""
        counted = self.alive & ~done
        c = counted.to(torch.float64)
        self.pos_sum += c * pos_err.to(torch.float64)
        self.vel_sum += c * vel_err.to(torch.float64)
        self.steps += counted.long()
        if acc_err is not None:
            self.acc_sum += c * acc_err.to(torch.float64)
            self.acc_steps += counted.long()
        first_end = self.alive & done
        self.success |= first_end & time_out
        self.ended |= first_end
        self.alive &= ~done

    @property
    def all_ended(self) -> bool:
        return not bool(self.alive.any())


@dataclass
class GroupMetrics:
    """Metrics of one group of worlds (a clip)."""

    mpjpe_mm: float
    dvel_mm_per_frame: float
    dacc_mm_per_frame2: float
    success: float
    rollouts: int
    alive_steps: int
    mpjpe_se_mm: float
    success_se: float


def _ratio(num: float, den: float) -> float:
    return num / den if den > 0 else math.nan


def ratio_standard_error(num: torch.Tensor, den: torch.Tensor) -> float:
    """Standard error of the pooled ratio sum(num) / sum(den) over n independent samples (num_i, den_i):
    sqrt(sum (num_i - R den_i)^2 / (n (n - 1))) / mean(den), the ratio estimator's; nan below 2 samples."""
    n = num.numel()
    total = float(den.sum())
    if n < 2 or total <= 0:
        return math.nan
    r = float(num.sum()) / total
    resid = num.double() - r * den.double()
    return math.sqrt(float((resid ** 2).sum()) / (n * (n - 1))) / (total / n)


def summarize(acc: MetricAccumulator, weight: torch.Tensor, dt: float) -> GroupMetrics:
    """Pool the worlds selected by `weight` ((N,) bool: this group's worlds, padding excluded)."""
    w = weight.to(torch.bool)
    n = int(w.sum())
    steps, acc_steps = int(acc.steps[w].sum()), int(acc.acc_steps[w].sum())
    success = _ratio(float(acc.success[w].sum()), n)
    return GroupMetrics(
        mpjpe_mm=mpjpe_mm(_ratio(float(acc.pos_sum[w].sum()), steps)),
        dvel_mm_per_frame=vel_mm_per_frame(_ratio(float(acc.vel_sum[w].sum()), steps), dt),
        dacc_mm_per_frame2=acc_mm_per_frame2(_ratio(float(acc.acc_sum[w].sum()), acc_steps), dt),
        success=success, rollouts=n, alive_steps=steps,
        mpjpe_se_mm=mpjpe_mm(ratio_standard_error(acc.pos_sum[w], acc.steps[w])),
        success_se=math.sqrt(success * (1.0 - success) / n) if n > 1 else math.nan)


def aggregate(rows: list[dict]) -> dict:
    """Aggregate row: mean over clips (each clip weighs the same) of every metric, plus the median MPJPE."""
    out: dict = {"clip": "aggregate", "clips": len(rows)}
    for key in METRIC_KEYS:
        values = [r[key] for r in rows if r.get(key) is not None and not math.isnan(r[key])]
        out[key] = statistics.fmean(values) if values else None
    mpjpe = [r["mpjpe_mm"] for r in rows if r.get("mpjpe_mm") is not None and not math.isnan(r["mpjpe_mm"])]
    out["median_mpjpe_mm"] = statistics.median(mpjpe) if mpjpe else None
    for key in ("mpjpe_se_mm", "success_se"):  # of the mean over clips: independent clips
        se = [r.get(key) for r in rows]
        ok = all(x is not None and not math.isnan(x) for x in se) and se
        out[key] = math.sqrt(sum(x * x for x in se)) / len(se) if ok else None
    out["windows"] = sum(r.get("windows", 0) for r in rows)
    out["rollouts"] = sum(r.get("rollouts", 0) for r in rows)
    return out


# ----------------------------------------------------------------------------------------------- windows
def window_starts(num_frames: int, window_frames: int, min_frames: int = 1) -> list[int]:
    """Start frames of the consecutive windows of a clip with `num_frames` frames (steps = num_frames - 1).

    Windows start every `window_frames`; a trailing window shorter than `min_frames` steps is dropped unless
    it is the only one.
    """
    if window_frames < 1:
        raise ValueError(f"window must be at least one frame, got {window_frames}")
    steps = max(num_frames - 1, 0)
    starts = [s for s in range(0, max(steps, 1), window_frames)]
    kept = [s for s in starts if steps - s >= min(min_frames, window_frames)]
    return kept or [0]
