"""The expert stage's rollout hooks: rsl-rl's logger bookkeeping deferred to once per iteration (same buffers),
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
        self.calls, self.logged, self.writer, self.ep_extras = [], [], object(), []
        self.rewbuffer, self.lenbuffer = [], []
        self.cur_reward_sum, self.cur_episode_length = torch.zeros(2), torch.zeros(2)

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
    assert logger.calls == [] and logger.rewbuffer == []  # nothing read back during the rollout
    runner.logger.log(it=0, collect_time=1.0, learn_time=1.0)
    # world 0's episode ended at step 1 (rewards 0 + 1, 2 steps); world 1's runs on (0 + 1 + 2, 3 steps)
    assert logger.rewbuffer == [1.0] and logger.lenbuffer == [2.0] and logger.logged == [(0, 0)]
    assert logger.cur_reward_sum.tolist() == [2.0, 3.0] and logger.cur_episode_length.tolist() == [1.0, 3.0]
    assert len(logger.ep_extras) == 3
    runner.logger.log(it=1, collect_time=1.0, learn_time=1.0)  # nothing pending: no replay twice
    assert logger.rewbuffer == [1.0] and len(logger.ep_extras) == 3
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
