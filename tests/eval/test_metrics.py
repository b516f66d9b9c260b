"""Metric math against hand-computed values."""

import math

import pytest
import torch

from omnixtreme.eval.metrics import (
    MetricAccumulator, acc_mm_per_frame2, aggregate, finite_difference, heading_alignment, mean_body_error,
    mpjpe_mm, ratio_standard_error, rotate_bodies, summarize, vel_mm_per_frame, window_starts,
)
from omnixtreme.utils.math import quat_from_euler_xyz


def test_mean_body_error_and_units():
    ref = torch.zeros(1, 2, 3)
    robot = torch.tensor([[[3.0, 4.0, 0.0], [0.0, 0.0, 1.0]]])
    assert mean_body_error(ref, robot).tolist() == [3.0]  # (5 + 1) / 2
    assert mpjpe_mm(0.05) == pytest.approx(50.0)
    assert vel_mm_per_frame(0.5, 0.02) == pytest.approx(10.0)  # 0.5 m/s * 0.02 s = 10 mm per frame
    assert acc_mm_per_frame2(10.0, 0.02) == pytest.approx(4.0)  # 10 m/s^2 * 0.02^2 s^2 = 4 mm per frame^2
    v1, v0 = torch.tensor([[1.0, 2.0, 3.0]]), torch.tensor([[0.0, 2.0, 5.0]])
    assert finite_difference(v1, v0, 0.5).tolist() == [[2.0, 0.0, -4.0]]


def test_heading_alignment_keeps_only_yaw():
    z = torch.zeros(1)
    ref = quat_from_euler_xyz(z, z, z)
    robot = quat_from_euler_xyz(z, torch.full((1,), 0.3), torch.full((1,), math.pi / 2))  # pitched and turned 90 deg
    dq = heading_alignment(ref, robot)
    x = torch.tensor([[[1.0, 0.0, 0.0]]])
    torch.testing.assert_close(rotate_bodies(dq, x), torch.tensor([[[0.0, 1.0, 0.0]]]), atol=1e-6, rtol=0)


def test_accumulator_pools_alive_steps_only():
    acc = MetricAccumulator(2)
    f, t = False, True
    # step 1 (no acceleration yet): both alive
    acc.update(torch.tensor([0.01, 0.10]), torch.tensor([1.0, 2.0]), None, torch.tensor([f, f]), torch.tensor([f, f]))
    # step 2: world 1 terminates -> this step is not counted for it
    acc.update(torch.tensor([0.03, 9.0]), torch.tensor([3.0, 9.0]), torch.tensor([5.0, 9.0]), torch.tensor([f, t]),
               torch.tensor([f, f]))
    # step 3: world 0 times out (success); world 1 is done for good (auto-reset episodes are ignored)
    acc.update(torch.tensor([9.0, 9.0]), torch.tensor([9.0, 9.0]), torch.tensor([9.0, 9.0]), torch.tensor([t, f]),
               torch.tensor([t, f]))
    assert acc.all_ended
    assert acc.steps.tolist() == [2, 1] and acc.acc_steps.tolist() == [1, 0]
    assert acc.success.tolist() == [True, False]
    both = summarize(acc, torch.tensor([True, True]), dt=0.02)
    assert both.mpjpe_mm == pytest.approx(1000 * (0.01 + 0.03 + 0.10) / 3)
    assert both.dvel_mm_per_frame == pytest.approx(1000 * 0.02 * (1.0 + 3.0 + 2.0) / 3)
    assert both.dacc_mm_per_frame2 == pytest.approx(1000 * 0.02 ** 2 * 5.0)
    assert both.success == 0.5 and both.rollouts == 2 and both.alive_steps == 3
    only1 = summarize(acc, torch.tensor([False, True]), dt=0.02)
    assert only1.mpjpe_mm == pytest.approx(100.0) and math.isnan(only1.dacc_mm_per_frame2) and only1.success == 0.0
    assert math.isnan(only1.mpjpe_se_mm) and math.isnan(only1.success_se)  # one rollout: no spread to read
    # two rollouts: per-rollout sums (0.04 m over 2 steps, 0.10 m over 1), pooled R = 0.14 / 3
    r = 0.14 / 3
    se = math.sqrt(((0.04 - 2 * r) ** 2 + (0.10 - r) ** 2) / 2) / 1.5
    assert both.mpjpe_se_mm == pytest.approx(1000 * se) and both.success_se == pytest.approx(math.sqrt(0.25 / 2))


def test_ratio_standard_error():
    steps = torch.tensor([100.0, 100.0, 100.0, 100.0])
    assert ratio_standard_error(0.05 * steps, steps) == 0.0  # every rollout the same error
    errors = torch.tensor([0.04, 0.05, 0.06, 0.05])  # equal lengths: the standard error of the mean
    assert ratio_standard_error(errors * steps, steps) == pytest.approx(errors.std().item() / 2, rel=1e-6)
    assert math.isnan(ratio_standard_error(torch.tensor([1.0]), torch.tensor([10.0])))
    # a long rollout weighs more: the pooled ratio, and the spread around it, follow its steps
    se_even = ratio_standard_error(torch.tensor([1.0, 3.0]), torch.tensor([10.0, 10.0]))
    se_long_good = ratio_standard_error(torch.tensor([1.0, 0.3]), torch.tensor([10.0, 1.0]))
    assert se_long_good < se_even


def test_window_starts():
    assert window_starts(501, 500) == [0]  # 500 steps = exactly one window
    assert window_starts(1001, 500) == [0, 500]
    assert window_starts(601, 500, min_frames=50) == [0, 500]  # trailing 100 steps kept
    assert window_starts(550, 500, min_frames=100) == [0]  # trailing 49 steps dropped
    assert window_starts(10, 500, min_frames=50) == [0]  # short clip: one (short) window
    with pytest.raises(ValueError):
        window_starts(10, 0)


def test_aggregate_means_over_clips_and_median():
    rows = [{"mpjpe_mm": 10.0, "dvel_mm_per_frame": 1.0, "dacc_mm_per_frame2": 0.1, "success": 1.0, "windows": 2,
             "rollouts": 20},
            {"mpjpe_mm": 30.0, "dvel_mm_per_frame": 3.0, "dacc_mm_per_frame2": float("nan"), "success": 0.5,
             "windows": 1, "rollouts": 10},
            {"mpjpe_mm": 80.0, "dvel_mm_per_frame": 5.0, "dacc_mm_per_frame2": 0.3, "success": 0.0, "windows": 1,
             "rollouts": 10}]
    a = aggregate(rows)
    assert a["mpjpe_mm"] == pytest.approx(40.0) and a["median_mpjpe_mm"] == 30.0
    assert a["dacc_mm_per_frame2"] == pytest.approx(0.2)  # NaN rows left out
    assert a["success"] == pytest.approx(0.5) and a["windows"] == 4 and a["rollouts"] == 40 and a["clips"] == 3
    assert a["mpjpe_se_mm"] is None  # rows without standard errors: none for the mean either
    for row, se in zip(rows, (3.0, 4.0, 0.0)):
        row["mpjpe_se_mm"], row["success_se"] = se, 0.1
    a = aggregate(rows)
    assert a["mpjpe_se_mm"] == pytest.approx(5.0 / 3) and a["success_se"] == pytest.approx(math.sqrt(0.03) / 3)
