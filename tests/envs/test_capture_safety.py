"""The env step builds no tensor from host data and reads no value back to the host (CPU check of what a CUDA-graph
capture of the step refuses): `torch.tensor(list)`, `x[:, python_list]`, `.item()` inside step would copy
host<->device on a GPU every step, and the capture falls back to eager (it did for reward=exbody2)."""

import traceback
from collections import Counter
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from torch.utils._python_dispatch import TorchDispatchMode

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
HOST_OPS = {"aten::lift_fresh", "aten::_local_scalar_dense", "aten::item"}


class HostTraffic(TorchDispatchMode):
    """Counts ops that take data from, or give data to, the host, with where they were called."""

    def __init__(self):
        super().__init__()
        self.hits: Counter = Counter()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func._schema.name in HOST_OPS:
            caller = next((f for f in reversed(traceback.extract_stack()[:-1]) if "omnixtreme" in f.filename), None)
            self.hits[(func._schema.name, f"{caller.filename}:{caller.lineno}" if caller else "?")] += 1
        return func(*args, **(kwargs or {}))


@pytest.mark.parametrize("reward", ["beyondmimic", "exbody2"])
def test_env_step_has_no_host_traffic(reward):
    from omnixtreme.envs import make_env

    with initialize_config_dir(config_dir=str(CONFIGS), version_base=None):
        cfg = compose("train", overrides=[f"reward={reward}", "dr=moderate"])
    env = make_env("g1_tracking", {"num_envs": 4, "rewards": cfg.rewards, "dr": "moderate",
                                   "observations": {"groups": ["policy", "critic", "student"]}})
    g = torch.Generator().manual_seed(0)
    for _ in range(2):  # warm-up: lazily built buffers may come from the host once
        env.step(torch.randn(4, env.num_actions, generator=g))
    mode = HostTraffic()
    with mode:
        for _ in range(6):  # random actions: some worlds terminate and reset inside these steps
            env.step(torch.randn(4, env.num_actions, generator=g) * 2.0)
    env.close()
    assert not mode.hits, f"host traffic inside env.step: {dict(mode.hits)}"
