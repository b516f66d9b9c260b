"""Few-kernel quaternion helpers for the env's hot loop, bitwise equal to omnixtreme.utils.math.

At thousands of worlds every elementwise op of the env costs a kernel launch (or CUDA-graph node) of a few
microseconds whatever its size, so the op count is what matters. `utils.math.quat_mul` is 29 ops (unbind,
16 products, 12 sums, stack); `quat_mul` here is 6 (one gather, two products, three sums) and evaluates the
same products and the same left-to-right sums, so results are bitwise identical (a + (-b) == a - b and
multiplying by +-1 are exact in IEEE arithmetic). Likewise `quat_to_6d` (7 ops instead of ~40) and
`quat_error_angle_sq` (12 instead of ~37). The little index / sign tensors are built once per device
(before any CUDA-graph capture: the env runs eagerly first) and reused.
"""

from __future__ import annotations

import torch

_CONST: dict[tuple[str, str, torch.dtype], torch.Tensor] = {}

_SPEC = {
    # quat_mul: row r of the product is sum_k a[k] * b[B_IDX[r][k]] * SIGN[r][k] (k = w, x, y, z order of a).
    "qm_b": ([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]], torch.long),
    "qm_s": ([[1, -1, -1, -1], [1, 1, 1, -1], [1, -1, 1, 1], [1, 1, -1, 1]], None),
    "conj": ([1, -1, -1, -1], None),
    # quat_to_6d: entries (m00, m01, m10, m11, m20, m21) = c + k * (q_i q_j + s q_k q_l).
    "6d_idx": ([[[2, 2], [3, 3]], [[1, 2], [0, 3]], [[1, 2], [0, 3]], [[1, 1], [3, 3]], [[1, 3], [0, 2]],
                [[2, 3], [0, 1]]], torch.long),
    "6d_s": ([1, -1, 1, 1, -1, 1], None),
    "6d_k": ([-2, 2, 2, -2, 2, 2], None),
    "6d_c": ([1, 0, 0, 1, 0, 0], None),
    # quat_from_euler_xyz: component r = f[I[r][0]] f[..] f[..] + S[r] f[I[r][1]] ... over
    # f = (cr, cp, cy, sr, sp, sy), products in utils.math's left-to-right order.
    "eul_idx": ([[[2, 0, 1], [5, 3, 4]], [[2, 3, 1], [5, 0, 4]], [[2, 0, 4], [5, 3, 1]], [[5, 0, 1], [2, 3, 4]]],
                torch.long),
    "eul_s": ([1, -1, 1, -1], None),
    "gravity": ([0, 0, -1], None),
}


def const(name: str, like: torch.Tensor) -> torch.Tensor:
    """A cached constant of _SPEC on like's device (float constants in like's dtype)."""
    values, dtype = _SPEC[name]
    dtype = dtype or like.dtype
    key = (name, str(like.device), dtype)
    t = _CONST.get(key)
    if t is None:
        t = _CONST[key] = torch.tensor(values, dtype=dtype, device=like.device)
    return t


def quat_conjugate(q: torch.Tensor) -> torch.Tensor:
    return q * const("conj", q)


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a * b (wxyz), broadcasting over leading dims; bitwise equal to utils.math.quat_mul."""
    bb = b[..., const("qm_b", b).view(-1)].unflatten(-1, (4, 4))  # (..., 4 rows, 4 terms)
    p = a.unsqueeze(-2) * bb * const("qm_s", b)
    return p[..., 0] + p[..., 1] + p[..., 2] + p[..., 3]


def quat_apply(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate v by unit quaternions q (same expression as utils.math.quat_apply)."""
    xyz = q[..., 1:]
    t = 2.0 * torch.linalg.cross(xyz, v, dim=-1)
    return v + q[..., :1] * t + torch.linalg.cross(xyz, t, dim=-1)


def quat_apply_inverse(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    return quat_apply(quat_conjugate(q), v)


def quat_to_6d(q: torch.Tensor) -> torch.Tensor:
    """First two rotation-matrix columns (BeyondMimic's 6-D orientation), == matrix_to_6d(quat_to_matrix(q))
    up to the sign of zeros."""
    qq = q[..., const("6d_idx", q).view(-1)].unflatten(-1, (6, 2, 2))
    prod = qq[..., 0] * qq[..., 1]  # (..., 6, 2)
    inner = prod[..., 0] + prod[..., 1] * const("6d_s", q)
    return const("6d_c", q) + const("6d_k", q) * inner


def quat_error_angle_sq(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Squared rotation angle between orientations a and b (== utils.math.quat_error_angle_sq)."""
    rel = quat_mul(quat_conjugate(a), b)
    angle = 2.0 * torch.atan2(torch.linalg.vector_norm(rel[..., 1:], dim=-1), rel[..., 0].abs())
    return angle * angle


def yaw_quat(q: torch.Tensor) -> torch.Tensor:
    """Heading-only part of q (same expression as utils.math.yaw_quat)."""
    w, x, y, z = q.unbind(-1)
    yaw = torch.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    half = yaw / 2
    zeros = torch.zeros_like(yaw)
    return torch.stack([torch.cos(half), zeros, zeros, torch.sin(half)], dim=-1)


def quat_from_euler_xyz(rpy: torch.Tensor) -> torch.Tensor:
    """Quaternion of the extrinsic x-y-z rotation of rpy (..., 3) = (roll, pitch, yaw); bitwise equal to
    utils.math.quat_from_euler_xyz(roll, pitch, yaw)."""
    half = rpy * 0.5
    f = torch.cat([torch.cos(half), torch.sin(half)], dim=-1)
    g = f[..., const("eul_idx", rpy).view(-1)].unflatten(-1, (4, 2, 3))
    prod = g[..., 0] * g[..., 1] * g[..., 2]  # (..., 4, 2)
    return prod[..., 0] + prod[..., 1] * const("eul_s", rpy)


def projected_gravity(q: torch.Tensor) -> torch.Tensor:
    """Gravity (0, 0, -1) in the frame of q, == utils.math.projected_gravity (no per-call gravity tensor)."""
    g = const("gravity", q)
    return quat_apply_inverse(q, g.view((1,) * (q.dim() - 1) + (3,)))  # linalg.cross wants equal ndim


def warm_constants(device, dtype: torch.dtype = torch.float32) -> None:
    """Build every constant on `device` now (the env calls this at construction, so that no host-to-device
    copy happens inside a CUDA-graph capture or a torch.compile trace)."""
    like = torch.empty(0, dtype=dtype, device=device)
    for name in _SPEC:
        const(name, like)
