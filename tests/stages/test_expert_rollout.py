"""The expert stage's rollout hooks: rsl-rl's logger calls deferred to once per iteration (same calls, same order),
the whole-rollout NaN guard, and the runner config without rsl-rl's per-step NaN check."""

from types import SimpleNamespace

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from omnixtreme.stages.expert import _attach_progress_bar, rollout_is_finite, runner_config
from omnixtreme.stages.history import TrainingHistory


class FakeLogger:
    def __init__(self):
        self.calls, self.logged, self.writer = [], [], None
        self.rewbuffer, self.lenbuffer = [], []

    def process_env_step(self, rewards, dones, extras, *args):
        self.calls.append((rewards, dones))

    def log(self, **kwargs):
        self.logged.append((kwargs["it"], len(self.calls)))


def fake_runner(steps: int):
    storage = SimpleNamespace(rewards=torch.zeros(steps, 2, 1), actions=torch.zeros(steps, 2, 3),
                              observations=TensorDict({"policy": torch.zeros(steps, 2, 4)}, batch_size=[steps, 2]))
    returns = []
    alg = SimpleNamespace(storage=storage, compute_returns=lambda obs: returns.append(obs))
    env = SimpleNamespace(clip_ids=torch.zeros(2, dtype=torch.long), num_envs=2)
    return SimpleNamespace(logger=FakeLogger(), alg=alg, env=env, cfg={"num_steps_per_env": steps,
                                                                         "save_interval": 100}), returns


def test_logger_steps_are_replayed_in_order_at_log_time():
    runner, _ = fake_runner(3)
    history = TrainingHistory(["clip"])
    bar = _attach_progress_bar(runner, 2, history, desc="t")
    logger = runner.logger
    steps = [(torch.full((2,), float(k)), torch.tensor([k == 1, False])) for k in range(3)]
    for r, d in steps:
        runner.logger.process_env_step(r, d, {"body_pos_error": torch.ones(2), "log": {}})
    assert logger.calls == []  # nothing read back during the rollout
    runner.logger.log(it=0, collect_time=1.0, learn_time=1.0)
    assert [c[0][0].item() for c in logger.calls] == [0.0, 1.0, 2.0] and logger.logged == [(0, 3)]
    runner.logger.log(it=1, collect_time=1.0, learn_time=1.0)  # nothing pending: no replay twice
    assert len(logger.calls) == 3
    bar.close()


def test_rollout_guard_stops_before_the_update():
    runner, returns = fake_runner(2)
    _attach_progress_bar(runner, 1, TrainingHistory(["clip"]), desc="t").close()
    runner.current_learning_iteration = 4
    runner.alg.compute_returns("obs")
    assert returns == ["obs"] and rollout_is_finite(runner.alg.storage)
    runner.alg.storage.observations["policy"][1, 0, 2] = float("nan")
    with pytest.raises(FloatingPointError, match="iteration 4"):
        runner.alg.compute_returns("obs")
    assert returns == ["obs"]


def test_runner_config_leaves_the_nan_check_to_the_guard():
    stage = OmegaConf.load("configs/stage/expert.yaml")
    assert runner_config(stage)["check_for_nan"] is False
