"""SyncFreeGaussian: rsl-rl's Gaussian head, sampled without reading the device back."""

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
