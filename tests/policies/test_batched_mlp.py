"""Batched experts: each expert is an independent MLP, exportable as a plain rsl-rl actor."""

import torch
from rsl_rl.models import MLPModel
from tensordict import TensorDict

from omnixtreme.policies.batched_mlp import BatchedMLPModel

GAUSSIAN = {"class_name": "GaussianDistribution", "init_std": 1.0}


def batch(n_per_expert=4, experts=3, dim=10):
    ids = torch.arange(experts).repeat_interleave(n_per_expert).float().unsqueeze(-1)
    return TensorDict({"policy": torch.randn(len(ids), dim), "expert_id": ids}, batch_size=[len(ids)])


def test_each_expert_matches_a_plain_actor_with_its_weights():
    obs = batch()
    model = BatchedMLPModel(obs, {"actor": ["policy"]}, "actor", 5, num_experts=3, hidden_dims=[16, 8],
                            obs_normalization=True, distribution_cfg=GAUSSIAN)
    model.update_normalization(obs)
    out = model(obs)
    plain = MLPModel(obs, {"actor": ["policy"]}, "actor", 5, hidden_dims=[16, 8], obs_normalization=True,
                     distribution_cfg=GAUSSIAN)
    for e in range(3):
        plain.load_state_dict(model.expert_actor_state(e))
        rows = obs["expert_id"].squeeze(-1) == e
        torch.testing.assert_close(plain(obs[rows]), out[rows])
    # Different experts really are different functions of the same input.
    same = obs.clone()
    same["policy"][:] = obs["policy"][0]
    y = model(same)
    assert not torch.allclose(y[0], y[4]) and torch.allclose(y[0], y[1])


def test_gradients_stay_inside_each_expert():
    obs = batch()
    model = BatchedMLPModel(obs, {"actor": ["policy"]}, "actor", 5, num_experts=3, hidden_dims=[8])
    rows = obs["expert_id"].squeeze(-1) == 1
    model(obs)[rows].sum().backward()
    grad = model.mlp.layers[0].weight.grad
    assert grad[1].abs().sum() > 0
    assert grad[0].abs().sum() == 0 and grad[2].abs().sum() == 0


def test_shuffled_unequal_groups_match_the_plain_actors():
    """PPO minibatches are shuffled: groups of any size (one expert absent) in any order, one packed pass."""
    g = torch.Generator().manual_seed(0)
    ids = torch.tensor([2, 0, 2, 2, 0, 3, 2, 0, 3, 2, 2]).float().unsqueeze(-1)  # expert 1: no sample
    obs = TensorDict({"policy": torch.randn(len(ids), 10, generator=g), "expert_id": ids}, batch_size=[len(ids)])
    model = BatchedMLPModel(obs, {"actor": ["policy"]}, "actor", 5, num_experts=4, hidden_dims=[16, 8],
                            distribution_cfg=GAUSSIAN)
    out = model(obs)
    plain = MLPModel(obs, {"actor": ["policy"]}, "actor", 5, hidden_dims=[16, 8], distribution_cfg=GAUSSIAN)
    for e in (0, 2, 3):
        plain.load_state_dict(model.expert_actor_state(e))
        rows = ids.squeeze(-1) == e
        torch.testing.assert_close(plain(obs[rows]), out[rows])
    out.sum().backward()
    assert model.mlp.layers[0].weight.grad[1].abs().sum() == 0  # the absent expert gets no gradient


class HostReads(torch.utils._python_dispatch.TorchDispatchMode):
    """Counts ops that read a tensor value back to the host (a GPU stall on CUDA)."""

    def __init__(self):
        super().__init__()
        self.count = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.count += func._schema.name in ("aten::_local_scalar_dense", "aten::item", "aten::is_nonzero")
        return func(*args, **(kwargs or {}))


def test_rollout_forward_reads_nothing_back_and_matches_the_update_forward():
    g = torch.Generator().manual_seed(1)
    ids = torch.tensor([1, 0, 1, 2, 2, 1, 0]).float().unsqueeze(-1)
    obs = TensorDict({"policy": torch.randn(len(ids), 10, generator=g), "expert_id": ids}, batch_size=[len(ids)])
    model = BatchedMLPModel(obs, {"actor": ["policy"]}, "actor", 5, num_experts=3, hidden_dims=[16, 8],
                            distribution_cfg=GAUSSIAN)
    with HostReads() as reads:
        out_grad = model(obs)  # PPO's update: the block is as large as the largest group (one host read)
    assert reads.count == 1
    with torch.inference_mode(), HostReads() as reads:
        out_rollout = model(obs)  # rsl-rl's rollout: no host read
    assert reads.count == 0
    torch.testing.assert_close(out_rollout, out_grad.detach())


def test_expert_major_view_equals_the_packed_pass():
    obs = batch(n_per_expert=5, experts=4)
    model = BatchedMLPModel(obs, {"actor": ["policy"]}, "actor", 5, num_experts=4, hidden_dims=[16, 8])
    packed = model(obs)
    model.mlp.expert_major = True
    torch.testing.assert_close(model(obs), packed, rtol=0, atol=1e-6)
    import pytest

    with pytest.raises(ValueError, match="equal groups"):
        model(obs[:-1])


def _storage(num_envs=8, steps=6, experts=4):
    from rsl_rl.storage import RolloutStorage

    ids = (torch.arange(num_envs) * experts // num_envs).float().unsqueeze(-1)
    obs = TensorDict({"policy": torch.zeros(num_envs, 3), "expert_id": ids}, batch_size=[num_envs])
    storage = RolloutStorage("rl", num_envs, steps, obs, [2], "cpu")
    for t in range(steps):
        tr = RolloutStorage.Transition()
        tr.observations = obs.clone()
        tr.observations["policy"][:, 0] = t  # (t, world) recoverable from each sample
        tr.observations["policy"][:, 1] = torch.arange(num_envs).float()
        tr.actions, tr.rewards = torch.zeros(num_envs, 2), torch.zeros(num_envs)
        tr.dones, tr.values = torch.zeros(num_envs), torch.zeros(num_envs, 1)
        tr.actions_log_prob = torch.zeros(num_envs, 1)
        tr.distribution_params = (torch.zeros(num_envs, 2), torch.ones(num_envs, 2))
        storage.add_transition(tr)
    storage.returns = torch.zeros(steps, num_envs, 1)
    storage.advantages = torch.arange(steps * num_envs).float().reshape(steps, num_envs, 1)
    return storage


def test_expert_major_mini_batches_are_stratified_and_cover_every_sample_once():
    from omnixtreme.policies.batched_mlp import expert_major_mini_batches

    storage = _storage()
    batches = list(expert_major_mini_batches(storage, 4)(num_mini_batches=3, num_epochs=2))
    assert len(batches) == 6
    seen = []
    for b in batches[:3]:  # one epoch
        ids = b.observations["expert_id"].squeeze(-1)
        assert ids.tolist() == [e for e in range(4) for _ in range(4)]  # 12 samples per expert / 3 = 4 each
        t, world = b.observations["policy"][:, 0], b.observations["policy"][:, 1]
        # every field of a row comes from the same sample (flat index t * N + n)
        torch.testing.assert_close(b.advantages.squeeze(-1), t * 8 + world)
        seen += (t * 8 + world).long().tolist()
    assert sorted(seen) == list(range(48))
    # the second epoch reuses the shuffle (as rsl-rl's generator), so PPO sees the same mini-batches again
    torch.testing.assert_close(batches[3].advantages, batches[0].advantages)


def test_unequal_world_groups_fall_back_unless_each_expert_has_its_own_std():
    from types import SimpleNamespace

    import pytest

    from omnixtreme.config import ConfigError
    from omnixtreme.policies.batched_mlp import use_expert_major_layout

    def runner(num_envs, dist_experts):
        model = SimpleNamespace(mlp=SimpleNamespace(expert_major=False),
                                distribution=SimpleNamespace(num_experts=dist_experts))
        return SimpleNamespace(alg=SimpleNamespace(storage=_storage(num_envs=num_envs, experts=3), actor=model,
                                                   critic=model))

    assert use_expert_major_layout(runner(6, 3), 3) is True
    assert use_expert_major_layout(runner(7, 1), 3) is False  # shared std: the packed path handles it
    with pytest.raises(ConfigError, match="divisible"):
        use_expert_major_layout(runner(7, 3), 3)
