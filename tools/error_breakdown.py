"""Where a tracking policy's body error sits: per body, height vs horizontal, feet spacing, timing.

Rolls a policy out from a clip's first frame (no DR, no observation noise and no terminations by default, so the
numbers are the policy's own and not the disturbances') and writes one JSON:
- `mpjpe_mm`: mean body error against the re-anchored reference (the eval's MPJPE, without its DR);
- `per_body_mm`: the same per tracked body, `z_mm`: its height part;
- `feet`: the lateral spacing of the two feet in the anchor's heading frame, reference vs robot (a policy that
  keeps a wide stance where the clip crosses its feet shows here: the fixed-sigma JazzWalk expert stood 0.39 m
  wide where the clip is 0.16 m);
- `lag_mm`: the anchor-relative body error of robot frame t against reference frame t + k, k = -3..3 (a policy
  that lags shows its minimum at k < 0).

    python tools/error_breakdown.py --checkpoint data/experts/h100_8clips_adaptive/walk__gmt_walk_stand.safetensors \
        --motion ../shared/motions/walk__gmt_walk_stand.csv --out /tmp/walk_breakdown.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from omnixtreme.eval.metrics import rotate_bodies  # noqa: E402
from omnixtreme.eval.runner import EvalSettings, eval_env_config  # noqa: E402
from omnixtreme.utils.math import quat_conjugate, yaw_quat  # noqa: E402

LAGS = range(-3, 4)


def heading_frame(pos: torch.Tensor, anchor_pos: torch.Tensor, anchor_quat: torch.Tensor) -> torch.Tensor:
    """(N, B, 3) body positions relative to the anchor, in the anchor's heading (yaw) frame."""
    return rotate_bodies(quat_conjugate(yaw_quat(anchor_quat)), pos - anchor_pos.unsqueeze(1))


def breakdown(checkpoint: str, motion: str, rollouts: int = 8, steps: int = 500, dr: str = "none") -> dict:
    from omnixtreme.envs import make_env
    from omnixtreme.envs.registry import load_motion
    from omnixtreme.policies.base import load_policy
    from omnixtreme.robot import load_robot

    policy = load_policy(checkpoint)
    cfg = eval_env_config(policy, motion, EvalSettings(dr=dr, obs_noise=dr != "none", terminations=False), rollouts)
    robot = load_robot(cfg.robot)
    lib = load_motion(cfg, robot)
    steps = min(int(steps), int(lib.clip_num_frames[0]) - 2)
    if steps < 2 * max(LAGS) + 1:
        raise ValueError(f"{motion}: clip too short for a breakdown ({steps} control steps)")
    cfg.episode_length_s = (steps + 1) * cfg.physics_dt * cfg.decimation
    env = make_env("g1_tracking", cfg, motion=lib, robot=robot)
    zeros = torch.zeros(rollouts, dtype=torch.long, device=env.device)
    obs, _ = env.reset_to(zeros, zeros)
    policy.reset(torch.ones(rollouts, dtype=torch.bool, device=env.device))
    robot_local, ref_local, err, err_z = [], [], [], []
    with torch.no_grad():
        for _ in range(steps):
            obs, _, _, _ = env.step(policy(obs))
            s, a = env.state, env.state.anchor_index
            robot_local.append(heading_frame(s.body_pos_w, s.body_pos_w[:, a], s.body_quat_w[:, a]))
            ref_local.append(heading_frame(s.ref_body_pos_w, s.ref_body_pos_w[:, a], s.ref_body_quat_w[:, a]))
            d = s.ref_body_pos_rel_w - s.body_pos_w
            err.append(d.norm(dim=-1))
            err_z.append(d[..., 2].abs())
    env.close()
    robot_local, ref_local = torch.stack(robot_local), torch.stack(ref_local)  # (T, N, B, 3)
    err, err_z = torch.stack(err), torch.stack(err_z)
    names = list(env.body_names)
    out = {"checkpoint": str(checkpoint), "motion": str(motion), "rollouts": rollouts, "steps": steps, "dr": dr,
           "mpjpe_mm": 1000 * float(err.mean()), "z_mm": 1000 * float(err_z.mean()),
           "per_body_mm": {n: 1000 * float(v) for n, v in zip(names, err.mean((0, 1)))},
           "per_body_z_mm": {n: 1000 * float(v) for n, v in zip(names, err_z.mean((0, 1)))}}
    feet = [names.index(b) for b in robot.foot_bodies if b in names]
    if len(feet) == 2:
        left, right = feet
        ref_gap = (ref_local[:, 0, left, 1] - ref_local[:, 0, right, 1])
        robot_gap = (robot_local[:, :, left, 1] - robot_local[:, :, right, 1]).flatten()
        out["feet"] = {"bodies": [names[left], names[right]],
                       "ref_lateral_gap_m": {"min": float(ref_gap.min()), "median": float(ref_gap.median()),
                                             "max": float(ref_gap.max())},
                       "robot_lateral_gap_m": {"min": float(robot_gap.min()), "median": float(robot_gap.median()),
                                               "max": float(robot_gap.max())}}
    lag = {}
    for k in LAGS:  # robot frame t against reference frame t + k
        r, f = (robot_local[:len(robot_local) - k], ref_local[k:]) if k >= 0 else (robot_local[-k:], ref_local[:k])
        lag[str(k)] = 1000 * float((r - f).norm(dim=-1).mean())
    out["lag_mm"] = lag
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True, help="an expert .safetensors, run folder or model_N.pt")
    parser.add_argument("--motion", required=True, help="the clip to roll out on (its first frame on)")
    parser.add_argument("--rollouts", type=int, default=8)
    parser.add_argument("--steps", type=int, default=500, help="control steps (capped by the clip)")
    parser.add_argument("--dr", default="none", help="DR preset (none: no DR and no observation noise)")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    result = breakdown(args.checkpoint, args.motion, args.rollouts, args.steps, args.dr)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    worst = sorted(result["per_body_mm"].items(), key=lambda kv: -kv[1])[:3]
    print(f"MPJPE {result['mpjpe_mm']:.1f} mm (height part {result['z_mm']:.1f}); worst: "
          + ", ".join(f"{n} {v:.0f}" for n, v in worst)
          + (f"; feet gap median ref {result['feet']['ref_lateral_gap_m']['median']:.3f} m, robot "
             f"{result['feet']['robot_lateral_gap_m']['median']:.3f} m" if "feet" in result else "")
          + f"; best lag {min(result['lag_mm'], key=result['lag_mm'].get)} frames -> {args.out}")


if __name__ == "__main__":
    main()
