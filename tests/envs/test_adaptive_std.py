"""Adaptive tracking sigmas (PBHC): per-clip std^2 = min(std^2, running mean error), floored, saved on resume."""

import math
from types import SimpleNamespace

import pytest
import torch

from omnixtreme.envs import rewards as R
from omnixtreme.envs.adaptive_std import AdaptiveKernelStd
from omnixtreme.envs.config import RewardsConfig
from tests.envs.test_terms import B, N, make_state


def test_std_follows_the_per_clip_mean_error_and_never_grows_back():
    std2 = torch.tensor([0.09, 1.0])
    a = AdaptiveKernelStd(std2, num_clips=3, rate=0.5, min_ratio=0.1)
    clips = torch.tensor([0, 0, 1, 1])
    errors = torch.tensor([[0.01, 0.2], [0.03, 0.4], [0.5, 2.0], [0.5, 2.0]])
    a.update(errors, clips)
    # clip 0: EMA 0.09 -> 0.5 * 0.09 + 0.5 * 0.02 = 0.055 and 1 -> 0.65; clip 1's errors exceed the config: unchanged
    torch.testing.assert_close(a.std2[0], torch.tensor([0.055, 0.65]))
    torch.testing.assert_close(a.std2[1], std2)
    torch.testing.assert_close(a.std2[2], std2)  # no world on clip 2: its mean and std stay
    torch.testing.assert_close(a.ema[2], std2)
    a.update(torch.full((4, 2), 0.8), clips)  # the error rises again: the std does not follow it up
    torch.testing.assert_close(a.std2[0], torch.tensor([0.055, 0.65]))
    for _ in range(40):  # a vanishing error: the std stops at min_ratio x the configured std
        a.update(torch.zeros(4, 2), clips)
    torch.testing.assert_close(a.std2[0], std2 * 0.01)
    torch.testing.assert_close(a.per_world(torch.tensor([2, 0])), torch.stack([std2, std2 * 0.01]))


def test_bad_rates_are_refused():
    with pytest.raises(ValueError, match="adaptive_std_rate"):
        AdaptiveKernelStd(torch.ones(1), 1, rate=0.0, min_ratio=0.1)
    with pytest.raises(ValueError, match="adaptive_std_min_ratio"):
        AdaptiveKernelStd(torch.ones(1), 1, rate=0.1, min_ratio=1.5)


def test_reward_manager_uses_each_worlds_clip_sigma():
    cfg = RewardsConfig(scale_by_dt=False, adaptive_std=True, adaptive_std_rate=1.0)
    for name in ("anchor_pos", "anchor_ori", "body_ori", "body_lin_vel", "body_ang_vel", "action_rate",
                 "joint_limit", "undesired_contacts"):
        getattr(cfg, name).weight = 0.0
    m = R.RewardManager(cfg, N, 0.02, "cpu", num_clips=2)
    ref = make_state().ref_body_pos_w.clone()
    ref[0, 1:, 0] += 0.1  # world 0 (clip 0): two of three bodies 10 cm off -> e = 0.02 / 3
    s = make_state(ref_body_pos_w=ref)
    e0 = 0.02 / B
    clips = torch.tensor([0, 1])
    r = m.compute(s, clips)  # this step's reward uses the sigma before the update
    torch.testing.assert_close(r, torch.tensor([math.exp(-e0 / 0.09), 1.0]))
    r = m.compute(s, clips)  # rate 1: clip 0's std^2 is now its error; clip 1 (perfect) sits on its floor
    torch.testing.assert_close(r, torch.tensor([math.exp(-1.0), 1.0]))
    log = m.episode_log(torch.tensor([True, True]), 10.0)
    std = float(log["/Reward_std/body_pos"])
    assert std == pytest.approx((math.sqrt(e0) + 0.03) / 2, rel=1e-5)
    # Without clip ids every world counts as clip 0; fixed sigmas log no std.
    assert R.RewardManager(RewardsConfig(), N, 0.02, "cpu").adaptive is None
    assert not any(k.startswith("/Reward_std") for k in
                   R.RewardManager(RewardsConfig(), N, 0.02, "cpu").episode_log(torch.ones(N, dtype=torch.bool), 1.0))


def test_training_state_keeps_the_sigmas(tmp_path):
    from omnixtreme.stages.expert import load_sampler_state, save_training_state
    from omnixtreme.stages.history import TrainingHistory

    def env(clips):
        rewards = R.RewardManager(RewardsConfig(adaptive_std=True), N, 0.02, "cpu", num_clips=clips)
        return SimpleNamespace(sampler=SimpleNamespace(fail_ema=torch.zeros(3)), rewards=rewards)

    trained = env(2)
    trained.rewards.adaptive.update(torch.full((N, 6), 1e-3), torch.tensor([0, 1]))
    save_training_state(tmp_path, TrainingHistory(["a"], "cpu"), trained, 7)
    resumed = env(2)
    assert load_sampler_state(tmp_path, resumed) == 7
    torch.testing.assert_close(resumed.rewards.adaptive.std2, trained.rewards.adaptive.std2)
    assert not torch.equal(resumed.rewards.adaptive.std2, env(2).rewards.adaptive.std2)
    other = env(3)  # another clip set: the configured sigmas, a warning
    assert load_sampler_state(tmp_path, other) == 7
    torch.testing.assert_close(other.rewards.adaptive.std2, env(3).rewards.adaptive.std2)
