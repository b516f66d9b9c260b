"""Training curves of the expert stage: per-iteration reward, episode length, body error (overall and per
clip), PPO throughput, and the wall-clock time at which the body error first reached each target."""

from __future__ import annotations

import json
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

from omnixtreme import distributed

TARGETS_MM = (50.0, 40.0)
SUSTAIN_ITERATIONS = 3
"""A target counts as reached once the body error stays at or below it for this many iterations in a row
(the first iterations look good only because every world has just been reset onto its reference)."""


@dataclass
class TrainingHistory:
    """Collects one row per PPO iteration; `per_clip` errors come from the env's per-world body error (of the
    worlds of all ranks under torchrun: `end_iteration` is then a collective, `num_envs` counts all worlds)."""

    clip_names: list[str]
    device: torch.device | str = "cpu"
    start: float = field(default_factory=time.perf_counter)
    rows: list[dict] = field(default_factory=list)
    time_to_mm: dict[str, dict[str, float | None]] = field(default_factory=dict)
    resumed_wall_s: float = 0.0
    """Training wall-clock of the earlier processes of a resumed run (wall_s goes on from it)."""

    def __post_init__(self):
        # Allocated here, outside rsl-rl's inference_mode rollout, so they can be zeroed between iterations.
        self._sum = torch.zeros(len(self.clip_names), device=self.device)
        self._count = torch.zeros(len(self.clip_names), device=self.device)
        self._seen = False
        self._streak: dict[tuple[str, str], int] = {}
        self._last_wall: float | None = None  # this process's previous end_iteration (none after a resume)
        for name in ["all", *self.clip_names]:
            self.time_to_mm.setdefault(name, {f"{t:.0f}": None for t in TARGETS_MM})

    @classmethod
    def resume(cls, path: Path, clip_names: list[str], device, loaded_iteration: int) -> "TrainingHistory":
        """The history of a stopped run (its history.json, rows up to the checkpoint's iteration), with the
        clock going on from its last row; a fresh history when there is none. rsl-rl numbers the first resumed
        iteration like the checkpoint's, so that number appears twice at the seam."""
        if not path.is_file():
            return cls(clip_names, device)
        saved = json.loads(path.read_text())
        rows = [r for r in saved["iterations"] if r["iteration"] <= loaded_iteration]
        wall = rows[-1]["wall_s"] if rows else 0.0
        reached = {name: {k: (v if v is not None and v <= wall else None) for k, v in targets.items()}
                   for name, targets in saved["summary"]["time_to_mpjpe_s"].items()}
        return cls(clip_names, device, start=time.perf_counter() - wall, rows=rows, time_to_mm=reached,
                   resumed_wall_s=wall)

    def session_wall_s(self) -> float:
        """Wall-clock of this process's training (what stage.max_minutes limits)."""
        return time.perf_counter() - self.start - self.resumed_wall_s

    def record_step(self, clip_ids: torch.Tensor, body_error: torch.Tensor) -> None:
        """Accumulate one env step's per-world body error [m] by clip (device-side, no sync)."""
        self._seen = True
        self._sum.index_add_(0, clip_ids, body_error.float())
        self._count.index_add_(0, clip_ids, torch.ones_like(body_error, dtype=torch.float32))

    def end_iteration(self, it: int, logger, collect_time: float, learn_time: float, num_envs: int,
                      steps_per_env: int, learning: dict | None = None) -> dict:
        """One history row; `learning`: rsl-rl's log() arguments, whose action std, learning rate and losses go
        into the row (a run whose error stays flat can then be told apart: no step size left or no signal)."""
        wall = time.perf_counter() - self.start
        row = {"iteration": it, "wall_s": wall, "collect_s": collect_time, "learn_s": learn_time,
               "env_steps_per_s": steps_per_env * num_envs / (collect_time + learn_time),
               "collect_env_steps_per_s": steps_per_env * num_envs / collect_time}
        if self._last_wall is not None and wall > self._last_wall:
            # iteration to iteration, with what rsl-rl's clocks leave out (logging, checkpoints, the progress bar)
            row["wall_env_steps_per_s"] = steps_per_env * num_envs / (wall - self._last_wall)
        self._last_wall = wall
        learning = learning or {}
        if learning.get("action_std") is not None:
            row["action_std"] = float(learning["action_std"].detach().mean())
        if learning.get("learning_rate") is not None:
            row["learning_rate"] = float(learning["learning_rate"])
        row.update({f"loss_{k}": float(v) for k, v in (learning.get("loss_dict") or {}).items()})
        if logger.rewbuffer:
            row["reward"] = statistics.mean(logger.rewbuffer)
            row["episode_length"] = statistics.mean(logger.lenbuffer)
        if self._seen:
            distributed.sum_over_ranks(self._sum, self._count)
            per_clip = (1000.0 * self._sum / self._count.clamp_min(1)).tolist()
            overall = 1000.0 * float(self._sum.sum() / self._count.sum().clamp_min(1))
            row["mpjpe_mm"] = overall
            row["per_clip_mpjpe_mm"] = dict(zip(self.clip_names, per_clip))
            for name, value in [("all", overall), *zip(self.clip_names, per_clip)]:
                for target in TARGETS_MM:
                    key = f"{target:.0f}"
                    streak = self._streak.get((name, key), 0) + 1 if value <= target else 0
                    self._streak[(name, key)] = streak
                    if self.time_to_mm[name][key] is None and streak >= SUSTAIN_ITERATIONS:
                        self.time_to_mm[name][key] = wall
            self._sum.zero_()
            self._count.zero_()
        self.rows.append(row)
        return row

    def summary(self) -> dict:
        last = self.rows[-1] if self.rows else {}
        throughput = [r["env_steps_per_s"] for r in self.rows[1:]] or [r["env_steps_per_s"] for r in self.rows]
        wall = [r["wall_env_steps_per_s"] for r in self.rows if "wall_env_steps_per_s" in r]
        return {
            "wall_s": last.get("wall_s"),
            "ppo_env_steps_per_s": statistics.median(throughput) if throughput else None,
            "wall_env_steps_per_s": statistics.median(wall) if wall else None,
            "final_mpjpe_mm": last.get("mpjpe_mm"),
            "final_per_clip_mpjpe_mm": last.get("per_clip_mpjpe_mm"),
            "time_to_mpjpe_s": self.time_to_mm,
        }

    def write(self, path: Path) -> None:
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"summary": self.summary(), "iterations": self.rows}, indent=1))
        tmp.replace(path)
