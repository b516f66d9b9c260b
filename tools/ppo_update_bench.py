"""Wall-clock of one PPO update (`alg.update()`), eager vs CUDA-graph replay, on synthetic rollouts.

The expert stage's update with its own sizes (batched experts, 24 steps x worlds, [512, 256, 128] actor and
critic, 5 epochs x 4 mini-batches) but no env: random observations, rewards and dones fill the storage, so the
update's cost can be measured on a GPU host without warp / mujoco. Both variants start from the same weights and
rollouts; the JSON also holds how far their parameters drifted apart after the timed updates (a wrong replay shows
as a large drift, not a small float-order one).

    python tools/ppo_update_bench.py --device cuda --worlds 8192 --out $OUT/ppo_update.json
    python tools/ppo_update_bench.py --device cpu --worlds 64 --updates 1 --warmup 1   # plumbing (eager only)
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDict

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from omnixtreme.algorithms.ppo import SyncFreePPO  # noqa: E402
from omnixtreme.policies.batched_mlp import BatchedMLPModel, use_expert_major_layout  # noqa: E402


def build(args, graph: bool):
    """A batched-expert SyncFreePPO as the expert stage builds it, with an rsl-rl RolloutStorage."""
    from rsl_rl.storage import RolloutStorage

    torch.manual_seed(0)
    dev = args.device
    obs = TensorDict({"policy": torch.randn(args.worlds, args.policy_obs, device=dev),
                      "critic": torch.randn(args.worlds, args.critic_obs, device=dev),
                      "expert_id": (torch.arange(args.worlds, device=dev) // (args.worlds // args.experts))
                      .float().unsqueeze(1)}, batch_size=[args.worlds])
    groups = {"actor": ["policy"], "critic": ["critic"]}
    gaussian = {"class_name": "omnixtreme.policies.distributions:SyncFreeGaussian", "init_std": 0.5,
                "std_type": "scalar"}
    hidden = [512, 256, 128]
    actor = BatchedMLPModel(obs, groups, "actor", args.actions, num_experts=args.experts, hidden_dims=hidden,
                            activation="elu", obs_normalization=True, distribution_cfg=gaussian).to(dev)
    critic = BatchedMLPModel(obs, groups, "critic", 1, num_experts=args.experts, hidden_dims=hidden,
                             activation="elu", obs_normalization=True).to(dev)
    storage = RolloutStorage("rl", args.worlds, args.steps, obs, [args.actions], dev)
    alg = SyncFreePPO(actor, critic, storage, num_learning_epochs=5, num_mini_batches=4, learning_rate=1e-3,
                      desired_kl=0.01, schedule="adaptive", entropy_coef=0.005, max_grad_norm=1.0, device=dev,
                      cuda_graph_update=graph)
    assert use_expert_major_layout(type("Runner", (), {"alg": alg})(), args.experts)
    return alg, obs


def rollout(alg, obs, args, seed: int) -> None:
    """Fill the storage with one synthetic rollout (actions from the policy, random env outcomes)."""
    gen = torch.Generator(device=args.device).manual_seed(seed)
    dev = args.device
    with torch.inference_mode():
        for _ in range(args.steps):
            alg.act(obs)
            obs = obs.clone()
            obs["policy"] = torch.randn(args.worlds, args.policy_obs, device=dev, generator=gen)
            obs["critic"] = torch.randn(args.worlds, args.critic_obs, device=dev, generator=gen)
            dones = (torch.rand(args.worlds, device=dev, generator=gen) < 0.02).float()
            alg.process_env_step(obs, torch.randn(args.worlds, device=dev, generator=gen), dones,
                                 {"time_outs": torch.zeros(args.worlds, device=dev)})
        alg.compute_returns(obs)


def sync(device: str) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def time_updates(alg, obs, args) -> list[float]:
    """Seconds of each timed `alg.update()` (after `--warmup` untimed ones; the first holds a graph capture)."""
    times = []
    for it in range(args.warmup + args.updates):
        rollout(alg, obs, args, seed=10 + it)
        torch.manual_seed(100 + it)
        sync(args.device)
        start = time.perf_counter()
        alg.update()
        sync(args.device)
        if it >= args.warmup:
            times.append(time.perf_counter() - start)
    return times


def parameters(alg) -> torch.Tensor:
    return torch.cat([p.detach().flatten() for p in [*alg.actor.parameters(), *alg.critic.parameters()]])


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--worlds", type=int, default=8192)
    ap.add_argument("--steps", type=int, default=24, help="rollout steps per world (stage.num_steps_per_env)")
    ap.add_argument("--experts", type=int, default=8)
    ap.add_argument("--policy-obs", type=int, default=160)
    ap.add_argument("--critic-obs", type=int, default=286)
    ap.add_argument("--actions", type=int, default=29)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--updates", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.worlds % args.experts:
        ap.error(f"--worlds ({args.worlds}) must be divisible by --experts ({args.experts})")
    from omegaconf import OmegaConf

    from omnixtreme import CONFIGS_DIR
    from omnixtreme.train import apply_matmul_precision

    apply_matmul_precision(OmegaConf.load(CONFIGS_DIR / "train.yaml"))  # as training does (TF32 by default)
    variants = ["eager", "graph"] if torch.device(args.device).type == "cuda" else ["eager"]
    result = {"what": "one PPO update (alg.update()) of batched experts on synthetic rollouts: "
                      "tools/ppo_update_bench.py",
              "device": torch.cuda.get_device_name() if torch.device(args.device).type == "cuda" else "cpu",
              "torch": torch.__version__, "matmul_precision": torch.get_float32_matmul_precision(),
              "config": {k: v for k, v in vars(args).items() if k != "out"}}
    final = {}
    for name in variants:
        alg, obs = build(args, graph=name == "graph")
        times = time_updates(alg, obs, args)
        final[name] = parameters(alg)
        result[name] = {"median_s": statistics.median(times), "min_s": min(times), "times_s": times,
                        "graph_used": alg._graph is not None}
        print(f"{name}: median {result[name]['median_s'] * 1e3:.1f} ms over {len(times)} updates", flush=True)
    if "graph" in final:
        drift = (final["graph"] - final["eager"]).abs()
        result["param_drift"] = {"max_abs": drift.max().item(), "mean_abs": drift.mean().item()}
        result["speedup"] = result["eager"]["median_s"] / result["graph"]["median_s"]
        print(f"speedup {result['speedup']:.2f}x, param drift max {result['param_drift']['max_abs']:.2e}")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
