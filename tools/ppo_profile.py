"""Where the wall-clock of one expert PPO iteration goes: env step, policy act, storage, logging, returns, update.

`python -m omnixtreme.train stage=expert` reports PPO throughput (collect + update); this says which part to cut.
It builds the expert runner exactly as the expert stage does (batched experts by default, one clip per world
group), runs a few warm-up iterations, then:

1. `plain`: iterations as in training; rsl-rl's own collect / learn clocks and the iteration's wall-clock
   (which also holds the logging that runs after rsl-rl's clocks stop);
2. `phases`: the same iterations with every phase bracketed by a device synchronize (exclusive times: they
   add up to the iteration, but overlap between host and GPU is lost, so their sum is above `plain`);
3. `update_profile` (CUDA only): torch.profiler over one `alg.update()`: device-to-host copies / synchronizes
   (each one idles the GPU while Python launches the next kernels), GPU-busy share and the top kernels;
4. `update_ops` (any device): the aten ops one `alg.update()` dispatches (tools/env_ops.py's counter), per
   mini-batch and by name. Launch-bound on a GPU, the update's host time follows this count.

    python tools/ppo_profile.py --device cuda --worlds 8192 --motion shared_motions --out $OUT/ppo_profile.json
    python tools/ppo_profile.py --device cpu --worlds 16 --iterations 1 --warmup 1 stage.size=tiny  # plumbing

Extra arguments are Hydra overrides of configs/train.yaml (e.g. `stage.batched=false`).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PHASES = (("env", "step"), ("alg", "act"), ("alg", "process_env_step"), ("logger", "process_env_step"),
          ("alg", "compute_returns"), ("alg", "update"), ("logger", "log"))
"""(owner, method) pairs of the rsl-rl loop that get a timer: owner 'env' / 'alg' / 'logger' of the runner."""


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def build_runner(device: str, worlds: int, motion: str, overrides: list[str], log_dir: str):
    """The expert stage's runner (omnixtreme/stages/expert.py make_runner) with its logging hooks."""
    from hydra import compose, initialize_config_dir

    from omnixtreme import train
    from omnixtreme.stages.expert import _attach_progress_bar, make_runner
    from omnixtreme.stages.history import TrainingHistory

    # importing omnixtreme.train registers the config's resolvers (run_name)
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base=None):
        cfg = compose("train", overrides=["stage=expert", "stage.batched=true", f"device={device}",
                                          f"motion={motion}", f"num_envs={worlds}", *overrides])
    train.apply_matmul_precision(cfg)  # as training does (TF32 matmuls by default)
    runner, env = make_runner(cfg, Path(log_dir))
    history = TrainingHistory(list(env.motion.clip_names), env.device)
    bar = _attach_progress_bar(runner, 10 ** 6, history, "profile")  # the training loop's own logging hooks
    bar.disable = True
    return runner, env, cfg, history


class PhaseTimer:
    """Wraps the loop's methods with synchronize-bracketed wall clocks (seconds per call, summed per iteration)."""

    def __init__(self, runner, device: torch.device):
        self.device, self.totals, self.calls, self._undo = device, defaultdict(float), defaultdict(int), []
        owners = {"env": runner.env, "alg": runner.alg, "logger": runner.logger}
        for owner, name in PHASES:
            obj = owners[owner]
            original = getattr(obj, name)
            setattr(obj, name, self._timed(f"{owner}.{name}", original))
            self._undo.append((obj, name, original))

    def _timed(self, label: str, fn):
        def timed(*args, **kwargs):
            sync(self.device)
            t0 = time.perf_counter()
            out = fn(*args, **kwargs)
            sync(self.device)
            self.totals[label] += time.perf_counter() - t0
            self.calls[label] += 1
            return out
        return timed

    def restore(self) -> None:
        for obj, name, original in reversed(self._undo):
            setattr(obj, name, original)


def learn(runner, iterations: int) -> list[float]:
    """Wall-clock of each of `iterations` PPO iterations (rsl-rl's learn loop, logging included)."""
    walls, original_log = [], runner.logger.log
    mark = [time.perf_counter()]

    def log(**kwargs):
        original_log(**kwargs)
        now = time.perf_counter()
        walls.append(now - mark[0])
        mark[0] = now

    runner.logger.log = log
    try:
        runner.learn(num_learning_iterations=iterations)
    finally:
        runner.logger.log = original_log
    return walls


def update_profile(runner, device: torch.device, top: int = 12) -> dict:
    """torch.profiler over one PPO update: host syncs, GPU-busy share, top kernels by device time."""
    from torch.profiler import ProfilerActivity, profile

    runner.alg.compute_returns(runner.env.get_observations().to(runner.device))
    sync(device)
    with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA]) as prof:
        t0 = time.perf_counter()
        runner.alg.update()
        sync(device)
        wall = time.perf_counter() - t0
    events = prof.key_averages()

    def count(name: str) -> int:
        return int(sum(e.count for e in events if e.key == name))

    kernels = [e for e in events if getattr(e, "device_type", None) == torch.autograd.DeviceType.CUDA]
    busy_us = sum(float(getattr(e, "self_device_time_total", 0.0)) for e in kernels)
    kernels.sort(key=lambda e: -float(getattr(e, "self_device_time_total", 0.0)))
    return {"wall_s": wall, "gpu_busy_share": busy_us / 1e6 / wall if wall > 0 else None,
            # the GPU waits at each synchronize; `.item()` calls also count reads of CPU tensors (Adam's step counts)
            "device_syncs": count("cudaStreamSynchronize"), "cuda_memcpy_async": count("cudaMemcpyAsync"),
            "item_calls": count("aten::_local_scalar_dense"),
            "kernel_launches": int(sum(e.count for e in kernels)),
            "top_kernels_us": {e.key[:120]: float(getattr(e, "self_device_time_total", 0.0)) for e in kernels[:top]}}


def update_ops(runner, top: int = 15) -> dict:
    """Aten ops of one PPO update (kernels only: views, allocations and metadata calls do not launch one)."""
    from env_ops import OpCounter

    runner.alg.compute_returns(runner.env.get_observations().to(runner.device))
    counter = OpCounter()
    counter.enabled = True
    with counter, counter.phase("update"):
        runner.alg.update()
    names = counter.names["update"]
    kernels = sum(names.values())
    mini_batches = runner.alg.num_learning_epochs * runner.alg.num_mini_batches
    return {"algorithm": type(runner.alg).__name__, "mini_batches": mini_batches, "kernel_ops": kernels,
            "kernel_ops_per_mini_batch": kernels / mini_batches, "top_ops": dict(names.most_common(top))}


def run(device: str, worlds: int, motion: str, overrides: list[str], iterations: int = 5, warmup: int = 3) -> dict:
    """The profile as a dict (module docstring: plain / phases / update_profile)."""
    log_dir = tempfile.mkdtemp(prefix="ppo_profile_")
    t_build = time.perf_counter()
    runner, env, cfg, history = build_runner(device, worlds, motion, overrides, log_dir)
    dev = torch.device(env.device)
    learn(runner, warmup)
    build_s = time.perf_counter() - t_build
    samples = int(cfg.stage.num_steps_per_env) * env.num_envs

    walls = learn(runner, iterations)
    rows = history.rows[-iterations:]
    plain = {"wall_s_per_iteration": walls,
             "collect_s": [r["collect_s"] for r in rows], "learn_s": [r["learn_s"] for r in rows],
             "ppo_env_steps_per_s": [r["env_steps_per_s"] for r in rows],
             "wall_env_steps_per_s": [samples / w for w in walls]}

    timer = PhaseTimer(runner, dev)
    learn(runner, iterations)
    timer.restore()
    phases = {k: v / iterations for k, v in timer.totals.items()}
    out = {"device": torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu",
           "matmul_precision": torch.get_float32_matmul_precision(),
           "num_envs": env.num_envs, "experts": env.motion.num_clips, "samples_per_iteration": samples,
           "overrides": overrides, "build_and_warmup_s": build_s, "plain": plain,
           "phases_s_per_iteration": phases,
           "phase_calls_per_iteration": {k: v / iterations for k, v in timer.calls.items()},
           "phases_sum_s": sum(phases.values())}
    if dev.type == "cuda":
        out["update_profile"] = update_profile(runner, dev)
    learn(runner, 1)  # a fresh rollout in the storage (update() clears it)
    out["update_ops"] = update_ops(runner)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--worlds", type=int, default=8192)
    ap.add_argument("--motion", default="shared_motions")
    ap.add_argument("--iterations", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=3, help="iterations before timing (compile, graph capture)")
    ap.add_argument("--out", default=None)
    args, overrides = ap.parse_known_args()
    out = run(args.device, args.worlds, args.motion, overrides, args.iterations, args.warmup)
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
