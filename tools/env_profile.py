"""Where the GPU time of one tracking-env step goes, by phase and by kernel (torch.profiler, CUDA activity).

The benchmark (`python -m omnixtreme.bench`) says how fast the whole step is; this says what to cut next. The env
runs its step eagerly (the step's own CUDA graph off: a graph replay is one opaque launch to the profiler) with the
simulator's substep graph on, as in training; phases are labelled as in tools/env_ops.py (record_function around
the env's methods) and each kernel's device time is charged to the phase that launched it.

    python tools/env_profile.py --device cuda --worlds 8192 --motion shared_motions --out $OUT/env_profile.json
    python tools/env_profile.py --device cpu --worlds 8 --steps 3      # plumbing check (CPU time only)

Device time per step is in microseconds; `per_world_us` divides by the world count (the bench's 1 / env steps/s).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile, record_function

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))
from env_ops import instrument  # noqa: E402  (the same phase labels as the op counter)


class Labeler:
    """`phase(label)` as a record_function range (the interface tools/env_ops.instrument expects)."""

    @contextlib.contextmanager
    def phase(self, label: str):
        with record_function(f"phase::{label}"):
            yield


def make_env(device: str, worlds: int, motion: str, overrides: list[str]):
    from hydra import compose, initialize_config_dir

    from omnixtreme.envs import make_env as make
    from omnixtreme.stages.expert import env_config

    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base=None):
        cfg = compose("bench", overrides=[f"device={device}", f"motion={motion}", *overrides])
    env_cfg = env_config(cfg)
    env_cfg["num_envs"] = worlds
    env_cfg["env"] = {"cuda_graph": False, "compile": False}
    return make("g1_tracking", env_cfg)


def device_us(evt) -> float:
    for attr in ("device_time_total", "cuda_time_total"):  # torch >= 2.4 / older
        if hasattr(evt, attr):
            return float(getattr(evt, attr))
    return 0.0


def run(device: str, worlds: int, steps: int, motion: str, overrides: list[str]) -> dict:
    env = make_env(device, worlds, motion, overrides)
    labels = instrument(env, Labeler())
    gen = torch.Generator(device=env.device).manual_seed(0)
    actions = torch.zeros(worlds, env.num_actions, device=env.device)
    for _ in range(5):  # warm-up: lazy buffers, Warp module loads, the simulator's substep graph capture
        env.step(actions.normal_(0.0, 0.5, generator=gen))
    cuda = device.startswith("cuda")
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if cuda else [])
    if cuda:
        torch.cuda.synchronize()
    with profile(activities=activities) as prof:
        for _ in range(steps):
            with record_function("phase::env.step"):
                env.step(actions.normal_(0.0, 0.5, generator=gen))
        if cuda:
            torch.cuda.synchronize()
    events = prof.key_averages()
    timed = device_us if cuda else (lambda e: float(e.cpu_time_total))
    phases = {e.key.removeprefix("phase::"): timed(e) / steps for e in events if e.key.startswith("phase::")}
    total = phases.get("env.step", 0.0)
    kernels = sorted(((e.key, timed(e) / steps, e.count / steps) for e in events
                      if not e.key.startswith("phase::") and (not cuda or e.device_type.name == "CUDA")),
                     key=lambda k: -k[1])
    env.close()
    return {
        "device": torch.cuda.get_device_name() if cuda else "cpu", "worlds": worlds, "steps_profiled": steps,
        "motion": motion, "overrides": overrides, "time": "device (CUDA kernels)" if cuda else "cpu",
        "step_us": total, "per_world_us": total / worlds,
        "phases_inclusive_us": dict(sorted(phases.items(), key=lambda kv: -kv[1])),
        "top_kernels": [{"name": n[:120], "us_per_step": round(t, 2), "calls_per_step": c} for n, t, c in kernels[:40]],
        "labelled": labels,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cuda")
    p.add_argument("--worlds", type=int, default=8192)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--motion", default="shared_motions")
    p.add_argument("--out", default=None)
    p.add_argument("overrides", nargs="*", help="bench config overrides, e.g. dr=moderate")
    args = p.parse_args()
    res = run(args.device, args.worlds, args.steps, args.motion, args.overrides)
    res["command"] = "python tools/env_profile.py " + " ".join(sys.argv[1:])
    text = json.dumps(res, indent=1)
    if args.out:
        Path(args.out).write_text(text + "\n")
    print(json.dumps({k: res[k] for k in ("step_us", "per_world_us", "phases_inclusive_us")}, indent=1))
    for k in res["top_kernels"][:15]:
        print(f"{k['us_per_step']:10.1f} us  x{k['calls_per_step']:.1f}  {k['name']}")


if __name__ == "__main__":
    main()
