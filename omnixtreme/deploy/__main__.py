"""CLI: python -m omnixtreme.deploy policy=<policy.onnx> motion=<clip> [actuator=envelope physics_dt=0.005
        threads=2 seed=0 start_frame=0 max_steps=N termination_scale=1.0 realtime=false clip=0
        recording=<out.npz> out=<summary.json>]
     python -m omnixtreme.deploy eval policy=<policy.onnx> motion=<clip | folder> out=<dir> [seeds=3
        actuator=envelope compare=<training-sim eval.json>]   (omnixtreme/deploy/evaluate.py)

Sim2sim: the 50 Hz loop (omnixtreme/deploy/loop.py) on classic CPU MuJoCo with the actuator model before
every physics substep; prints MPJPE [mm], success and the policy's per-step latency, writes the run in the
recording format v1 (the mismatch tool's) when recording= is given."""

from __future__ import annotations

import json
import sys
from pathlib import Path

KEYS = {"policy", "motion", "actuator", "physics_dt", "threads", "seed", "start_frame", "max_steps",
        "termination_scale", "realtime", "clip", "recording", "out"}


EVAL_KEYS = {"policy", "motion", "seeds", "actuator", "physics_dt", "threads", "compare", "out"}


def parse(argv: list[str], keys: set[str], required: tuple[str, ...], paths: tuple[str, ...]) -> dict | None:
    """key=value arguments -> dict; None (after one clear error on stderr) for an unknown key, a missing required
    one or a path that does not exist."""
    kv = {}
    for a in argv:
        k, sep, v = a.partition("=")
        if not sep or k not in keys:
            print(f"config error: unknown argument '{a}' (takes {sorted(keys)})\n{__doc__}", file=sys.stderr)
            return None
        kv[k] = v
    missing = [k for k in required if k not in kv]
    if missing:
        print(f"config error: {' and '.join(k + '=' for k in missing)} required\n{__doc__}", file=sys.stderr)
        return None
    for key in paths:
        if key in kv and not Path(kv[key]).exists():
            print(f"config error: {key}: '{kv[key]}' does not exist", file=sys.stderr)
            return None
    return kv


def main_eval(argv: list[str]) -> int:
    kv = parse(argv, EVAL_KEYS, ("policy", "motion", "out"), ("policy", "motion", "compare"))
    if kv is None:
        return 2
    from omnixtreme.deploy.evaluate import attach_training_sim, evaluate_sim2sim, write

    result = evaluate_sim2sim(kv["policy"], kv["motion"], seeds=int(kv.get("seeds", 3)),
                              actuator=kv.get("actuator", "envelope"), physics_dt=float(kv.get("physics_dt", 0.005)),
                              threads=int(kv.get("threads", 2)))
    if "compare" in kv:
        attach_training_sim(result, kv["compare"])
    out = write(result, kv["out"], "python -m omnixtreme.deploy eval " + " ".join(argv))
    a = result["aggregate"]
    print(f"sim2sim eval: {len(result['clips'])} clips x {result['seeds']} seeds, MPJPE {a['mpjpe_mm']:.1f} mm, "
          f"success {100 * a['success']:.1f} % -> {out}/sim2sim.json")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "eval":
        return main_eval(argv[1:])
    kv = parse(argv, KEYS, ("policy", "motion"), ("policy", "motion"))
    if kv is None:
        return 2
    from omnixtreme.deploy.loop import DeployConfig, run_sim2sim

    cfg = DeployConfig(seed=int(kv.get("seed", 0)), start_frame=int(kv.get("start_frame", 0)),
                       max_steps=int(kv["max_steps"]) if "max_steps" in kv else None,
                       termination_scale=float(kv.get("termination_scale", 1.0)),
                       realtime=kv.get("realtime", "false").lower() == "true")
    result = run_sim2sim(kv["policy"], kv["motion"], actuator=kv.get("actuator", "envelope"),
                         physics_dt=float(kv.get("physics_dt", 0.005)), threads=int(kv.get("threads", 2)), cfg=cfg,
                         clip=int(kv.get("clip", 0)), recording=kv.get("recording"))
    print(f"sim2sim {result['motion']} ({result['actuator']}, physics {1 / result['physics_dt']:.0f} Hz): "
          f"{result['steps']} steps, success {result['success']}, MPJPE {result['mpjpe_mm']:.1f} mm, policy "
          f"p50 {result['latency_ms']['p50']:.2f} ms / p99 {result['latency_ms']['p99']:.2f} ms")
    if "out" in kv:
        Path(kv["out"]).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
