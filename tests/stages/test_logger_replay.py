"""replay_env_steps: rsl-rl's per-step episode bookkeeping (rewards, lengths, extras) over a rollout at once."""

import copy
from collections import deque
from types import SimpleNamespace

import pytest
import torch
from rsl_rl.utils.logger import Logger

from omnixtreme.stages.expert import replay_env_steps

N, T = 7, 24


def fresh_logger():
    return SimpleNamespace(writer=object(), ep_extras=[], rewbuffer=deque(maxlen=100), lenbuffer=deque(maxlen=100),
                           cur_reward_sum=torch.rand(N), cur_episode_length=torch.randint(0, 30, (N,)).float())


def rollout(seed: int):
    g = torch.Generator().manual_seed(seed)
    steps = []
    for t in range(T):
        extras = {"log": {"x": torch.tensor(float(t))}} if t % 3 else {"episode": {"y": torch.tensor(1.0)}}
        steps.append((torch.randn(N, generator=g), (torch.rand(N, generator=g) < 0.15).long(), extras, None))
    return steps


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_same_buffers_as_rsl_rl_step_by_step(seed):
    torch.manual_seed(seed)
    ours = fresh_logger()
    theirs = copy.deepcopy(ours)
    steps = rollout(seed)
    for step in steps:
        Logger.process_env_step(theirs, *step)
    calls = []
    replay_env_steps(ours, steps, lambda *a: calls.append(a))
    assert not calls and len(ours.rewbuffer) > 5  # episodes ended, all without the fallback
    assert list(ours.rewbuffer) == pytest.approx(list(theirs.rewbuffer), abs=1e-6)
    assert list(ours.lenbuffer) == list(theirs.lenbuffer)
    torch.testing.assert_close(ours.cur_reward_sum, theirs.cur_reward_sum)
    torch.testing.assert_close(ours.cur_episode_length, theirs.cur_episode_length)
    assert ours.ep_extras == theirs.ep_extras


def test_intrinsic_rewards_and_no_writer_keep_rsl_rl_behaviour():
    logger = fresh_logger()
    steps = [(r, d, e, torch.zeros(N)) for r, d, e, _ in rollout(0)]
    calls = []
    replay_env_steps(logger, steps, lambda *a: calls.append(a))
    assert len(calls) == T and not logger.rewbuffer  # handed to rsl-rl's own method, step by step
    silent = fresh_logger()
    silent.writer = None
    replay_env_steps(silent, rollout(0), lambda *a: calls.append(a))
    assert not silent.rewbuffer and len(calls) == T
