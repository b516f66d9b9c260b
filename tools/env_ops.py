"""Count the aten ops of one tracking-env step on the CPU, by phase (the GPU cost proxy at 8192 worlds).

At thousands of worlds nearly every elementwise kernel of the env costs a few microseconds of launch /
graph-node time whatever its size, so the number of (non-view) aten ops per env step is what the env's own
overhead scales with. A TorchDispatchMode counts every op that reaches the dispatcher; views and metadata
ops (which launch no kernel) are counted separately, and so are pure allocations (empty*).

    python tools/env_ops.py                       # prints the JSON
    python tools/env_ops.py --out docs/results/env_ops.json --label after

Phases are attributed to the innermost labelled call (`exclusive`); `inclusive` adds nested labels to the
outermost one (e.g. `resets` with its sampler draw, sim.reset and buffer clears). Everything else that
runs inside env.step (action handling, done logic, episode counters) is `step_glue`.
Configuration: DR `moderate` (pushes, reset noise, joint calibration, delay), observation noise on, groups
policy + critic + student, adaptive sampler, env.compile=false, two synthetic clips.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import subprocess
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from torch.utils._python_dispatch import TorchDispatchMode

ALLOC_OPS = {"empty", "empty_strided", "empty_like", "new_empty", "new_empty_strided"}
META_OPS = {"sym_size", "sym_stride", "sym_numel", "sym_storage_offset", "size", "stride", "numel", "dim",
            "is_contiguous", "is_same_size", "is_nonzero", "_local_scalar_dense"}


def _is_view(func) -> bool:
    is_view = getattr(func, "is_view", None)
    if is_view is not None:
        return bool(is_view)
    rets = func._schema.returns
    return bool(rets) and rets[0].alias_info is not None and not rets[0].alias_info.is_write


class OpCounter(TorchDispatchMode):
    """Counts aten ops per (phase, kind) with kind in {kernel, alloc, view, meta}."""

    def __init__(self):
        super().__init__()
        self.stack: list[str] = []
        self.counts: dict[tuple[str, ...], Counter] = defaultdict(Counter)
        self.names: dict[str, Counter] = defaultdict(Counter)
        self.enabled = False

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if self.enabled:
            name = func._schema.name.split("::")[-1]
            if name in META_OPS:
                kind = "meta"
            elif _is_view(func):
                kind = "view"
            elif name in ALLOC_OPS:
                kind = "alloc"
            else:
                kind = "kernel"
            path = tuple(self.stack) or ("step_glue",)
            self.counts[path][kind] += 1
            if kind == "kernel":
                self.names[path[-1]][name] += 1
        return func(*args, **(kwargs or {}))

    @contextlib.contextmanager
    def phase(self, label: str):
        self.stack.append(label)
        try:
            yield
        finally:
            self.stack.pop()


def _wrap(counter: OpCounter, obj, attr: str, label: str) -> bool:
    fn = getattr(obj, attr, None)
    if fn is None or not callable(fn):
        return False

    def wrapped(*a, **k):
        with counter.phase(label):
            return fn(*a, **k)

    setattr(obj, attr, wrapped)
    return True


def instrument(env, counter: OpCounter) -> list[str]:
    """Label the env's phases by wrapping its (instance) methods; returns the wrapped names."""
    spec = [
        (env, "_compute_state", "state"), (env, "_build_state", "state"), (env, "_compute_obs_state", "state"),
        (env, "_terminations", "terminations"),
        (env.rewards, "compute", "rewards"), (env.rewards, "episode_log", "rewards"),
        (env.rewards, "reset", "rewards"),
        (env.observations, "compute", "observations"), (env.observations, "reset", "observations"),
        (env.sampler, "sample", "sampler"), (env.sampler, "record_failures", "sampler"),
        (env.sampler, "step", "sampler"), (env.sampler, "log", "sampler"),
        (env, "_reset_worlds", "resets"), (env.dr, "push", "dr_push"),
        (env.dr, "perturb_reset_state", "dr_reset_noise"), (env.dr, "randomize", "dr_randomize"),
        (env.sim, "step", "actuator/sim"), (env.sim, "reset", "sim.reset"),
        (env.motion, "get", "motion.get"), (env, "_metrics", "metrics"),
    ]
    return [f"{type(o).__name__}.{a}" for o, a, lab in spec if _wrap(counter, o, a, lab)]


def make(num_envs: int, seed: int, compile_: bool = False):
    from omnixtreme.envs import make_env
    from omnixtreme.motion import MotionLibrary, synthetic
    from omnixtreme.robot import load_robot

    robot = load_robot()
    motion = MotionLibrary.from_clips([synthetic.make_clip("squat", robot, duration=3.0),
                                       synthetic.make_clip("wave", robot, duration=2.0)], robot, "cpu")
    cfg = {"env": {"num_envs": num_envs, "seed": seed, "compile": compile_, "dr": "moderate",
                   "observations": {"groups": ["policy", "critic", "student"]}}}
    return make_env("g1_tracking", cfg, motion=motion, robot=robot)


def count(num_envs: int = 8, steps: int = 5, seed: int = 0) -> dict:
    env = make(num_envs, seed)
    counter = OpCounter()
    wrapped = instrument(env, counter)
    g = torch.Generator().manual_seed(seed)
    actions = [torch.randn(num_envs, env.num_actions, generator=g) * 0.5 for _ in range(steps + 2)]
    with counter:
        for a in actions[:2]:  # warm-up (lazy buffers)
            env.step(a)
        counter.enabled = True
        per_step = []
        for a in actions[2:]:
            before = sum(sum(c[k] for k in ("kernel", "alloc")) for c in counter.counts.values())
            env.step(a)
            after = sum(sum(c[k] for k in ("kernel", "alloc")) for c in counter.counts.values())
            per_step.append(after - before)
        counter.enabled = False
    exclusive: dict[str, Counter] = defaultdict(Counter)
    inclusive: dict[str, Counter] = defaultdict(Counter)
    for path, c in counter.counts.items():
        exclusive[path[-1]].update(c)
        inclusive[path[0]].update(c)

    def table(d):
        out = {}
        for k, c in sorted(d.items(), key=lambda kv: -kv[1]["kernel"]):
            out[k] = {"non_view": round((c["kernel"] + c["alloc"]) / steps, 2),
                      "kernel": round(c["kernel"] / steps, 2), "alloc": round(c["alloc"] / steps, 2),
                      "view": round(c["view"] / steps, 2), "meta": round(c["meta"] / steps, 2)}
        return out

    tot = Counter()
    for c in counter.counts.values():
        tot.update(c)
    top = {ph: dict(c.most_common(12)) for ph, c in counter.names.items()}
    return {
        "num_envs": num_envs, "steps_counted": steps,
        "per_step": {"non_view": (tot["kernel"] + tot["alloc"]) / steps, "kernel": tot["kernel"] / steps,
                     "alloc": tot["alloc"] / steps, "view": tot["view"] / steps, "meta": tot["meta"] / steps},
        "per_step_non_view_each_step": per_step,
        "exclusive": table(exclusive), "inclusive": table(inclusive),
        "top_kernel_ops": {ph: {k: v / steps for k, v in c.items()} for ph, c in top.items()},
        "wrapped": wrapped,
    }


def steps_per_s(num_envs: int, steps: int, seed: int = 0) -> float:
    env = make(num_envs, seed)
    a = torch.zeros(num_envs, env.num_actions)
    for _ in range(5):
        env.step(a)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(a)
    return num_envs * steps / (time.perf_counter() - t0)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--worlds", type=int, default=8)
    p.add_argument("--steps", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--label", default="current", help="key under which the result is stored in --out")
    p.add_argument("--out", default=None, help="JSON file to merge the result into (keyed by --label)")
    p.add_argument("--timing-steps", type=int, default=0, help="also time eager CPU env steps/s")
    args = p.parse_args()
    res = count(args.worlds, args.steps, args.seed)
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    res["device"] = f"cpu ({platform.machine()}, {torch.get_num_threads()} threads), torch {torch.__version__}"
    res["commit"] = commit
    res["command"] = "python tools/env_ops.py " + " ".join(
        f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items() if v is not None and k != "out")
    if args.timing_steps:
        res["cpu_env_steps_per_s"] = round(steps_per_s(args.worlds, args.timing_steps, args.seed), 1)
    if args.out:
        path = Path(args.out)
        data = json.loads(path.read_text()) if path.exists() else {}
        data[args.label] = res
        path.write_text(json.dumps(data, indent=1) + "\n")
    print(json.dumps({k: res[k] for k in ("per_step", "inclusive", "exclusive")}, indent=1))


if __name__ == "__main__":
    main()
