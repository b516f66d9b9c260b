"""The env's few-op quaternion helpers (envs/fastmath.py) give the same bits as omnixtreme.utils.math."""

import torch

from omnixtreme.envs import fastmath as fm
from omnixtreme.utils import math as M


def _quats(*shape, seed=0):
    g = torch.Generator().manual_seed(seed)
    return M.normalize(torch.randn(*shape, 4, generator=g))


def test_bitwise_equal_to_utils_math():
    a, b = _quats(257, 14, seed=0), _quats(257, 14, seed=1)
    v = torch.randn(257, 14, 3, generator=torch.Generator().manual_seed(2))
    assert torch.equal(fm.quat_conjugate(a), M.quat_conjugate(a))
    assert torch.equal(fm.quat_mul(a, b), M.quat_mul(a, b))
    assert torch.equal(fm.quat_mul(a[:, :1], b), M.quat_mul(a[:, :1].expand_as(b), b))  # broadcasting
    assert torch.equal(fm.quat_apply(a, v), M.quat_apply(a, v))
    assert torch.equal(fm.quat_apply_inverse(a, v), M.quat_apply_inverse(a, v))
    assert torch.equal(fm.quat_error_angle_sq(a, b), M.quat_error_angle_sq(a, b))
    assert torch.equal(fm.yaw_quat(a), M.yaw_quat(a))
    assert torch.equal(fm.projected_gravity(a), M.projected_gravity(a))
    # 6-D: equal values (a zero may come out as +0 where the matrix path gives -0)
    assert torch.equal(fm.quat_to_6d(a), M.matrix_to_6d(M.quat_to_matrix(a)))
    rpy = torch.randn(257, 3, generator=torch.Generator().manual_seed(3))
    assert torch.equal(fm.quat_from_euler_xyz(rpy), M.quat_from_euler_xyz(rpy[:, 0], rpy[:, 1], rpy[:, 2]))


def test_constants_are_cached_per_device():
    x = torch.zeros(3, 4)
    fm.warm_constants("cpu")
    assert fm.const("qm_b", x) is fm.const("qm_b", x)
