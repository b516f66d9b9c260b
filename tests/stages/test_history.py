import torch

from omnixtreme.stages.history import TrainingHistory


class FakeLogger:
    rewbuffer = [1.0, 2.0]
    lenbuffer = [10, 20]


def test_per_clip_error_and_sustained_time_to_target():
    h = TrainingHistory(["a", "b"])
    errors = [0.03, 0.03, 0.045, 0.03, 0.03]  # clip a [m]; clip b always 0.1
    for it, e in enumerate(errors):
        h.record_step(torch.tensor([0, 0, 1]), torch.tensor([e, e, 0.1]))
        row = h.end_iteration(it, FakeLogger(), collect_time=0.5, learn_time=0.5, num_envs=3, steps_per_env=2)
    assert abs(row["per_clip_mpjpe_mm"]["a"] - 30.0) < 1e-3 and abs(row["per_clip_mpjpe_mm"]["b"] - 100.0) < 1e-3
    assert abs(row["mpjpe_mm"] - (30 + 30 + 100) / 3) < 1e-3
    assert row["env_steps_per_s"] == 6.0 and row["reward"] == 1.5
    reached = h.time_to_mm
    # <= 50 mm from iteration 0 on: reached at the third iteration; <= 40 mm is broken at iteration 2.
    assert reached["a"]["50"] == h.rows[2]["wall_s"]
    assert reached["a"]["40"] is None
    assert reached["b"]["50"] is None


def test_wall_clock_throughput_counts_time_outside_rsl_rl_clocks():
    import time

    h = TrainingHistory(["a"], torch.device("cpu"))
    first = h.end_iteration(0, FakeLogger(), collect_time=1e-3, learn_time=1e-3, num_envs=4, steps_per_env=2)
    time.sleep(0.05)  # logging / checkpoints between rsl-rl's clocks: wall throughput must see them
    second = h.end_iteration(1, FakeLogger(), collect_time=1e-3, learn_time=1e-3, num_envs=4, steps_per_env=2)
    assert "wall_env_steps_per_s" not in first
    assert second["wall_env_steps_per_s"] < 8 / 0.05 < second["env_steps_per_s"]
    assert h.summary()["wall_env_steps_per_s"] == second["wall_env_steps_per_s"]


def test_rows_carry_the_policy_std_learning_rate_and_losses():
    h = TrainingHistory(["a"], torch.device("cpu"))
    learning = {"action_std": torch.tensor([0.04, 0.06]), "learning_rate": torch.tensor(3e-4),
                "loss_dict": {"value": torch.tensor(0.5), "surrogate": -0.01}}
    row = h.end_iteration(0, FakeLogger(), collect_time=1.0, learn_time=1.0, num_envs=1, steps_per_env=1,
                          learning=learning)
    assert abs(row["action_std"] - 0.05) < 1e-6 and abs(row["learning_rate"] - 3e-4) < 1e-9
    assert row["loss_value"] == 0.5 and row["loss_surrogate"] == -0.01
    assert "action_std" not in h.end_iteration(1, FakeLogger(), 1.0, 1.0, 1, 1)
