"""SyncFreeGaussian: rsl-rl's Gaussian head, sampled without reading the device back."""

import pytest
import torch
from rsl_rl.modules.distribution import GaussianDistribution
from torch.profiler import ProfilerActivity, profile

from omnixtreme.policies.distributions import SyncFreeGaussian


def _host_reads(fn) -> int:
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        fn()
    return sum(1 for e in prof.events() if e.name == "aten::_local_scalar_dense")


def test_same_distribution_as_rsl_rl_and_no_host_read():
    torch.manual_seed(0)
    base, fast = GaussianDistribution(3, init_std=0.5), SyncFreeGaussian(3, init_std=0.5)
    mean = torch.tensor([0.0, 1.0, -2.0]).expand(200_000, 3)
    base.update(mean)
    fast.update(mean)
    assert _host_reads(base.sample) > 0  # torch.normal(mean, std) checks std >= 0 on the host
    assert _host_reads(fast.sample) == 0
    x = fast.sample()
    torch.testing.assert_close(x.mean(0), mean[0], atol=0.01, rtol=0)
    torch.testing.assert_close(x.std(0), torch.full((3,), 0.5), atol=0.01, rtol=0)
    torch.testing.assert_close(fast.log_prob(x), base.log_prob(x))
    torch.testing.assert_close(fast.entropy, base.entropy)


def test_gradient_flows_to_the_std_parameter_as_before():
    fast = SyncFreeGaussian(2, init_std=1.0)
    fast.update(torch.zeros(4, 2, requires_grad=True))
    fast.log_prob(torch.full((4, 2), 2.0)).sum().backward()
    assert fast.std_param.grad is not None and fast.std_param.grad.abs().sum() > 0


def test_expert_gaussian_keeps_one_std_per_expert_group():
    from omnixtreme.policies.distributions import ExpertGaussian

    dist = ExpertGaussian(2, num_experts=3, init_std=0.5)
    with torch.no_grad():
        dist.std_param[1] = 2.0
    dist.update(torch.zeros(6, 2))  # expert-major: rows 0-1 expert 0, 2-3 expert 1, 4-5 expert 2
    assert dist.std[:, 0].tolist() == [0.5, 0.5, 2.0, 2.0, 0.5, 0.5]
    dist.log_prob(torch.ones(6, 2))[2:4].sum().backward()  # only expert 1's samples
    grad = dist.std_param.grad
    assert grad[1].abs().sum() > 0 and grad[0].abs().sum() == 0 and grad[2].abs().sum() == 0
    with pytest.raises(ValueError, match="equal expert groups"):
        dist.update(torch.zeros(5, 2))


def test_batched_expert_exports_its_own_std_row():
    from rsl_rl.models import MLPModel
    from tensordict import TensorDict

    from omnixtreme.policies.batched_mlp import BatchedMLPModel

    ids = torch.arange(3).repeat_interleave(2).float().unsqueeze(-1)
    obs = TensorDict({"policy": torch.randn(6, 4), "expert_id": ids}, batch_size=[6])
    cfg = {"class_name": "omnixtreme.policies.distributions:ExpertGaussian", "num_experts": 3, "init_std": 0.5}
    model = BatchedMLPModel(obs, {"actor": ["policy"]}, "actor", 2, num_experts=3, hidden_dims=[8],
                            distribution_cfg=cfg)
    with torch.no_grad():
        model.distribution.std_param[2] = torch.tensor([0.1, 0.2])
    single = MLPModel(obs, {"actor": ["policy"]}, "actor", 2, hidden_dims=[8],
                      distribution_cfg={"class_name": "GaussianDistribution", "init_std": 1.0})
    single.load_state_dict(model.expert_actor_state(2))
    assert single.distribution.std_param.tolist() == pytest.approx([0.1, 0.2])
