"""Sim2sim eval: the exported policy in the CPU plant, per clip and seed, beside its training-sim eval.

    python -m omnixtreme.deploy eval policy=policy.onnx motion=<clip | folder> [seeds=3] [actuator=envelope]
                                     [compare=<eval.json of the same policy in the training sim>] out=<dir>

Every clip runs from its first frame to its end (or the first termination) once per seed (the seed draws the
flow's initial noise); MPJPE is the deploy loop's (torso-aligned tracked bodies, as the env's eval), success =
no termination. Writes <out>/sim2sim.json and <out>/sim2sim.md.
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

from omnixtreme.deploy.loop import DeployConfig, DeployLoop
from omnixtreme.deploy.backend import MuJoCoBackend
from omnixtreme.export.onnx_io import OnnxPolicy


def evaluate_sim2sim(policy_path: str | Path, motion_path: str | Path, seeds: int = 3, actuator: str = "envelope",
                     physics_dt: float = 0.005, threads: int = 2, progress: bool = True) -> dict:
    from tqdm import tqdm

    from omnixtreme.motion import MotionLibrary
    from omnixtreme.robot import load_robot

    robot = load_robot()
    policy = OnnxPolicy(policy_path, threads=threads)
    dt = float(policy.metadata["control_dt"])
    motion = MotionLibrary.load(motion_path, robot, "cpu", control_dt=dt,
                                ground=bool(policy.metadata.get("ground_motion", False)))
    backend = MuJoCoBackend(robot, actuator, physics_dt, dt)
    clips = []
    bar = tqdm(total=motion.num_clips * seeds, desc="sim2sim", disable=not progress)
    for clip, name in enumerate(motion.clip_names):
        runs = []
        for seed in range(seeds):
            loop = DeployLoop(policy, backend, robot, motion, clip, DeployConfig(seed=seed))
            loop.reset_plant()
            r = loop.run()
            runs.append({"seed": seed, "steps": r["steps"], "success": r["success"], "mpjpe_mm": r["mpjpe_mm"]})
            bar.update()
        errors = [r["mpjpe_mm"] for r in runs if r["mpjpe_mm"] is not None]
        clips.append({"clip": name, "frames": int(motion.clip_num_frames[clip]), "runs": runs,
                      "mpjpe_mm": statistics.fmean(errors) if errors else None,
                      "success": sum(r["success"] for r in runs) / len(runs)})
    bar.close()
    scored = [c["mpjpe_mm"] for c in clips if c["mpjpe_mm"] is not None]
    return {"policy": str(policy_path), "source": policy.metadata.get("source"), "motion": str(motion_path),
            "actuator": actuator, "physics_dt": physics_dt, "control_dt": dt, "seeds": seeds, "clips": clips,
            "aggregate": {"mpjpe_mm": statistics.fmean(scored) if scored else None,
                          "median_mpjpe_mm": statistics.median(scored) if scored else None,
                          "success": statistics.fmean(c["success"] for c in clips)}}


def attach_training_sim(result: dict, eval_json: str | Path) -> dict:
    """Add the training-sim numbers of the same clips (an `omnixtreme.eval` eval.json) beside the sim2sim ones."""
    ev = json.loads(Path(eval_json).read_text())
    by_clip = {Path(c["clip"]).stem: c for c in ev["clips"]}
    for c in result["clips"]:
        row = by_clip.get(Path(c["clip"]).stem)
        c["training_sim"] = {"mpjpe_mm": row["mpjpe_mm"], "success": row["success"]} if row else None
    result["training_sim"] = {"eval_json": str(eval_json), "settings": ev.get("settings"),
                              "aggregate": {k: ev["aggregate"].get(k) for k in ("mpjpe_mm", "median_mpjpe_mm",
                                                                                 "success")}}
    return result


def markdown(r: dict, command: str) -> str:
    ts = r.get("training_sim")
    head = ["clip", "frames", "sim2sim MPJPE [mm]", "sim2sim success [%]"]
    if ts:
        head += ["training sim MPJPE [mm]", "training sim success [%]"]
    fmt = lambda x, s=1.0: "—" if x is None else f"{s * x:.1f}"  # noqa: E731
    lines = ["# Sim2sim: the exported policy in the CPU plant", "", f"Command: `{command}`", "",
             f"Policy: `{r['policy']}` (from `{r['source']}`); plant: classic MuJoCo, actuator `{r['actuator']}`, "
             f"physics {1 / r['physics_dt']:.0f} Hz, control {1 / r['control_dt']:.0f} Hz; {r['seeds']} seeds "
             "(initial flow noise) per clip, whole clip from frame 0, success = no termination.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in r["clips"]:
        cells = [Path(c["clip"]).stem, str(c["frames"]), fmt(c["mpjpe_mm"]), fmt(c["success"], 100.0)]
        if ts:
            t = c["training_sim"] or {}
            cells += [fmt(t.get("mpjpe_mm")), fmt(t.get("success"), 100.0)]
        lines.append("| " + " | ".join(cells) + " |")
    a = r["aggregate"]
    cells = ["**aggregate**", "", fmt(a["mpjpe_mm"]), fmt(a["success"], 100.0)]
    if ts:
        cells += [fmt(ts["aggregate"]["mpjpe_mm"]), fmt(ts["aggregate"]["success"], 100.0)]
    lines.append("| " + " | ".join(cells) + " |")
    if ts:
        lines += ["", f"Training sim: `{ts['eval_json']}` (MuJoCo-Warp env, its own eval settings: "
                  f"{json.dumps(ts['settings'])})."]
    return "\n".join(lines) + "\n"


def write(result: dict, out: str | Path, command: str) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sim2sim.json").write_text(json.dumps({"command": command, **result}, indent=2))
    (out / "sim2sim.md").write_text(markdown(result, command))
    return out


__all__ = ["attach_training_sim", "evaluate_sim2sim", "markdown", "write"]
