"""Observation terms (pure functions of EnvState) and the three observation groups.

Groups (term order = layout order; `GROUP_TERMS` is the single source of the layouts):
- policy  (160): BeyondMimic expert actor, with training noise.
- critic  (286): the policy terms noise-free (and without the joint calibration offset) + robot body
  positions / 6-D orientations in the anchor frame.
- teacher (316): ExBody2's privileged teacher: the critic terms + friction (1) + motor strength (29).
- student (1504): OmniXtreme student, p (90) | c (64) | h (K=15 x 90, oldest first), with noise.
  p = (q - q0, qd, base ang vel, last action); c = (q_ref, qd_ref, 6-D torso orientation error);
  h = the K proprioceptive frames p *before* this step, zeros before the episode start.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from omnixtreme.envs import fastmath as fm
from omnixtreme.envs.state import EnvState
from omnixtreme.utils.math import matrix_to_6d, quat_to_matrix, subtract_frame_transforms


# ------------------------------------------------------------------------------------------------ terms
def ref_joint_pos(s: EnvState) -> torch.Tensor:
    return s.ref_joint_pos


def ref_joint_vel(s: EnvState) -> torch.Tensor:
    return s.ref_joint_vel


def anchor_pos_error_b(s: EnvState) -> torch.Tensor:
    """Reference anchor position in the robot anchor frame (3)."""
    pos, _ = subtract_frame_transforms(s.anchor_pos_w, s.anchor_quat_w, s.ref_anchor_pos_w, s.ref_anchor_quat_w)
    return pos


def anchor_ori_error_b(s: EnvState) -> torch.Tensor:
    """Reference anchor orientation in the robot anchor frame as 6-D rotation (first two matrix columns)."""
    _, quat = subtract_frame_transforms(s.anchor_pos_w, s.anchor_quat_w, s.ref_anchor_pos_w, s.ref_anchor_quat_w)
    return matrix_to_6d(quat_to_matrix(quat))


def base_lin_vel(s: EnvState) -> torch.Tensor:
    return s.root_lin_vel_b


def base_ang_vel(s: EnvState) -> torch.Tensor:
    return s.root_ang_vel_b


def joint_pos_rel(s: EnvState) -> torch.Tensor:
    """q - q0 as the robot's encoders report it (with the DR calibration offset)."""
    return s.joint_pos + s.joint_bias - s.default_joint_pos


def joint_pos_rel_true(s: EnvState) -> torch.Tensor:
    """q - q0 without the calibration offset (privileged critic)."""
    return s.joint_pos - s.default_joint_pos


def joint_vel(s: EnvState) -> torch.Tensor:
    return s.joint_vel


def last_action(s: EnvState) -> torch.Tensor:
    return s.action


def body_pos_b(s: EnvState) -> torch.Tensor:
    """Robot tracked-body positions in the robot anchor frame, flattened (B*3)."""
    n, b = s.body_pos_w.shape[:2]
    pos, _ = subtract_frame_transforms(
        s.anchor_pos_w.unsqueeze(1).expand(n, b, 3), s.anchor_quat_w.unsqueeze(1).expand(n, b, 4),
        s.body_pos_w, s.body_quat_w,
    )
    return pos.reshape(n, b * 3)


def body_ori_b(s: EnvState) -> torch.Tensor:
    """Robot tracked-body orientations in the robot anchor frame, 6-D each, flattened (B*6)."""
    n, b = s.body_pos_w.shape[:2]
    _, quat = subtract_frame_transforms(
        s.anchor_pos_w.unsqueeze(1).expand(n, b, 3), s.anchor_quat_w.unsqueeze(1).expand(n, b, 4),
        s.body_pos_w, s.body_quat_w,
    )
    return matrix_to_6d(quat_to_matrix(quat)).reshape(n, b * 6)


def friction(s: EnvState) -> torch.Tensor:
    """World sliding friction (1), privileged; 1.0 where the state carries none."""
    return s.friction if s.friction is not None else torch.ones(s.num_envs, 1, device=s.joint_pos.device)


def motor_strength(s: EnvState) -> torch.Tensor:
    """Per-joint PD-gain scale (J), privileged; ones where the state carries none."""
    return s.motor_strength if s.motor_strength is not None else torch.ones_like(s.joint_pos)


OBS_TERMS = {
    "ref_joint_pos": ref_joint_pos,
    "ref_joint_vel": ref_joint_vel,
    "anchor_pos_error": anchor_pos_error_b,
    "anchor_ori_error": anchor_ori_error_b,
    "base_lin_vel": base_lin_vel,
    "base_ang_vel": base_ang_vel,
    "joint_pos": joint_pos_rel,
    "joint_vel": joint_vel,
    "last_action": last_action,
    "body_pos": body_pos_b,
    "body_ori": body_ori_b,
    "friction": friction,
    "motor_strength": motor_strength,
}

POLICY_TERMS = ("ref_joint_pos", "ref_joint_vel", "anchor_pos_error", "anchor_ori_error", "base_lin_vel",
                "base_ang_vel", "joint_pos", "joint_vel", "last_action")
CRITIC_TERMS = POLICY_TERMS + ("body_pos", "body_ori")
STUDENT_P_TERMS = ("joint_pos", "joint_vel", "base_ang_vel", "last_action")
STUDENT_C_TERMS = ("ref_joint_pos", "ref_joint_vel", "anchor_ori_error")
TEACHER_TERMS = CRITIC_TERMS + ("friction", "motor_strength")
GROUP_TERMS = {"policy": POLICY_TERMS, "critic": CRITIC_TERMS, "teacher": TEACHER_TERMS}

# Which NoiseConfig field perturbs a term (terms not listed are noise-free).
TERM_NOISE = {
    "anchor_pos_error": "anchor_pos",
    "anchor_ori_error": "anchor_ori",
    "base_lin_vel": "base_lin_vel",
    "base_ang_vel": "base_ang_vel",
    "joint_pos": "joint_pos",
    "joint_vel": "joint_vel",
}


def term_dims(num_joints: int, num_bodies: int) -> dict[str, int]:
    j = num_joints
    return {
        "ref_joint_pos": j, "ref_joint_vel": j, "anchor_pos_error": 3, "anchor_ori_error": 6, "base_lin_vel": 3,
        "base_ang_vel": 3, "joint_pos": j, "joint_vel": j, "last_action": j,
        "body_pos": 3 * num_bodies, "body_ori": 6 * num_bodies, "friction": 1, "motor_strength": j,
    }


@dataclass(frozen=True)
class ObsLayout:
    """Name -> slice of a flat observation group (for export and for splitting the student obs)."""

    slices: dict[str, slice]
    dim: int

    def as_dict(self) -> dict[str, list[int]]:
        return {k: [v.start, v.stop] for k, v in self.slices.items()}


def make_layout(terms: tuple[str, ...], dims: dict[str, int], prefix: str = "", start: int = 0) -> ObsLayout:
    slices, i = {}, start
    for t in terms:
        slices[prefix + t] = slice(i, i + dims[t])
        i += dims[t]
    return ObsLayout(slices, i)


def group_layouts(num_joints: int, num_bodies: int, history_length: int) -> dict[str, ObsLayout]:
    """Layouts of the policy, critic and student groups. The student layout has the blocks "p", "c",
    "h" and the terms of p and c as "p/<term>", "c/<term>"; h is K x dim(p), oldest frame first."""
    dims = term_dims(num_joints, num_bodies)
    out = {g: make_layout(t, dims) for g, t in GROUP_TERMS.items()}
    p = make_layout(STUDENT_P_TERMS, dims, "p/")
    c = make_layout(STUDENT_C_TERMS, dims, "c/", p.dim)
    h_dim = history_length * p.dim
    slices = {"p": slice(0, p.dim), "c": slice(p.dim, c.dim), "h": slice(c.dim, c.dim + h_dim)}
    slices.update(p.slices)
    slices.update(c.slices)
    out["student"] = ObsLayout(slices, c.dim + h_dim)
    return out


def noise_vector(terms: tuple[str, ...], dims: dict[str, int], noise, scale: float, device) -> torch.Tensor:
    """Per-dimension uniform-noise half-width of a group."""
    parts = [torch.full((dims[t],), getattr(noise, TERM_NOISE[t]) * scale if t in TERM_NOISE else 0.0)
             for t in terms]
    return torch.cat(parts).to(device)


class ObservationManager:
    """Builds the observation groups; keeps the student history (reset per world)."""

    def __init__(self, cfg, num_envs: int, num_joints: int, num_bodies: int, noise_scale: float, device,
                 generator: torch.Generator | None = None):
        self.cfg = cfg
        self.groups = list(cfg.groups)
        unknown = set(self.groups) - {"policy", "critic", "student", "teacher"}
        if unknown:
            raise ValueError(f"unknown observation groups {sorted(unknown)}: use policy, critic, student, teacher")
        self.dims = term_dims(num_joints, num_bodies)
        self.layouts = group_layouts(num_joints, num_bodies, cfg.history_length)
        self.K = cfg.history_length
        self.generator = generator
        scale = noise_scale if cfg.noise_enabled else 0.0
        self.noise_scale = scale
        self.noise = {
            "policy": noise_vector(POLICY_TERMS, self.dims, cfg.noise, scale, device),
            "p": noise_vector(STUDENT_P_TERMS, self.dims, cfg.noise, scale, device),
            "c": noise_vector(STUDENT_C_TERMS, self.dims, cfg.noise, scale, device),
        }
        p_dim = self.layouts["student"].slices["p"].stop
        self.p_dim = p_dim
        self.history = torch.zeros(num_envs, self.K, p_dim, device=device)
        """(N, K, dim p) past noisy p frames, oldest first."""
        self._rand = {k: torch.empty(num_envs, v.numel(), device=device) for k, v in self.noise.items()}
        self._build_gather(num_joints, num_bodies, device)

    # Feature vector: every distinct term once, each group a column gather of it (one kernel per group
    # instead of a cat of many pieces). Anchor and body frames share one transform: rows 0 (reference
    # anchor) and 1.. (robot bodies) of `pos` (3 each) and `ori` (6 each).
    def _build_gather(self, num_joints: int, num_bodies: int, device) -> None:
        j, b = num_joints, num_bodies
        privileged = "critic" in self.groups or "teacher" in self.groups
        rows = 1 + b if privileged else 1
        blocks = [("ref_joint_pos", j), ("ref_joint_vel", j), ("pos", 3 * rows), ("ori", 6 * rows),
                  ("base_lin_vel", 3), ("base_ang_vel", 3), ("joint_pos", j), ("joint_vel", j),
                  ("last_action", j)]
        if privileged:
            blocks += [("joint_pos_true", j), ("friction", 1), ("motor_strength", j)]
        start, off = {}, 0
        for name, d in blocks:
            start[name] = off
            off += d
        cols = {t: list(range(start[t], start[t] + self.dims[t])) for t, _ in blocks if t in self.dims}
        cols["anchor_pos_error"] = list(range(start["pos"], start["pos"] + 3))
        cols["anchor_ori_error"] = list(range(start["ori"], start["ori"] + 6))
        if privileged:
            cols["body_pos"] = list(range(start["pos"] + 3, start["pos"] + 3 * rows))
            cols["body_ori"] = list(range(start["ori"] + 6, start["ori"] + 6 * rows))
            cols["joint_pos_true"] = list(range(start["joint_pos_true"], start["joint_pos_true"] + j))
        self._privileged = privileged

        def idx(terms, true_joints=False):
            out = []
            for t in terms:
                out += cols["joint_pos_true" if (t == "joint_pos" and true_joints) else t]
            return torch.tensor(out, dtype=torch.long, device=device)

        self._gather = {"policy": idx(POLICY_TERMS), "pc": idx(STUDENT_P_TERMS + STUDENT_C_TERMS)}
        if privileged:
            self._gather["critic"] = idx(CRITIC_TERMS, True)
            self._gather["teacher"] = idx(TEACHER_TERMS, True)

    def _features(self, s: EnvState) -> torch.Tensor:
        """(N, F) every distinct observation term once (noise-free), laid out as in _build_gather."""
        n = s.joint_pos.shape[0]
        a = s.anchor_index
        anchor_pos, anchor_quat = s.body_pos_w[:, a:a + 1], s.body_quat_w[:, a:a + 1]
        ref_pos, ref_quat = s.ref_body_pos_w[:, a:a + 1], s.ref_body_quat_w[:, a:a + 1]
        if self._privileged:
            ref_pos = torch.cat([ref_pos, s.body_pos_w], 1)
            ref_quat = torch.cat([ref_quat, s.body_quat_w], 1)
        # Pose of the reference anchor and of every robot body in the robot anchor frame (one transform):
        # the same expressions as subtract_frame_transforms, broadcast over the rows.
        inv = fm.quat_conjugate(anchor_quat)
        pos = fm.quat_apply(inv, ref_pos - anchor_pos)
        ori = fm.quat_to_6d(fm.quat_mul(inv, ref_quat))
        parts = [s.ref_joint_pos, s.ref_joint_vel, pos.reshape(n, -1), ori.reshape(n, -1), s.root_lin_vel_b,
                 s.root_ang_vel_b, joint_pos_rel(s), s.joint_vel, s.action]
        if self._privileged:
            parts += [joint_pos_rel_true(s), friction(s), motor_strength(s)]
        return torch.cat(parts, dim=-1)

    def _noisy(self, key: str, x: torch.Tensor) -> torch.Tensor:
        if self.noise_scale == 0.0:
            return x
        r = self._rand[key]
        r.uniform_(-1.0, 1.0, generator=self.generator)
        return torch.addcmul(x, r, self.noise[key])

    def compute(self, s: EnvState, update_history: bool = True) -> dict[str, torch.Tensor]:
        """Fresh (N, D) tensors per group (callers may keep them across steps; rsl-rl and the DAgger
        buffer do): one feature vector of all distinct terms, one column gather per group; noise buffers
        and the history are preallocated. Noise is drawn in the same order as always: policy, p, c."""
        f = self._features(s)
        out = {}
        # index_select(1, cols): the same column gathers as f[:, cols], a cheaper kernel
        if "policy" in self.groups:
            out["policy"] = self._noisy("policy", f.index_select(1, self._gather["policy"]))
        if "critic" in self.groups:  # privileged: true joint angles, noise-free
            out["critic"] = f.index_select(1, self._gather["critic"])
        if "teacher" in self.groups:  # noise-free, true joint angles, plus the physical parameters
            out["teacher"] = f.index_select(1, self._gather["teacher"])
        if "student" in self.groups:
            pc = f.index_select(1, self._gather["pc"])  # fresh: the noise goes in in place
            p_dim = self.p_dim
            if self.noise_scale != 0.0:
                for key, sl in (("p", slice(0, p_dim)), ("c", slice(p_dim, None))):
                    r = self._rand[key]
                    r.uniform_(-1.0, 1.0, generator=self.generator)
                    pc[:, sl].addcmul_(r, self.noise[key])
            student = torch.cat([pc, self.history.flatten(1)], dim=-1)
            out["student"] = student
            if update_history:
                # Shift by one frame, oldest first: frames 1.. of the old history are already in the student
                # observation just written (copied from there, no temporary), the newest frame is this p.
                k, c_dim = self.K, pc.shape[1]
                if k > 1:
                    self.history[:, :-1].copy_(student[:, c_dim + p_dim:].view(-1, k - 1, p_dim))
                if k > 0:
                    self.history[:, -1].copy_(pc[:, :p_dim])
        return out

    def reset(self, done: torch.Tensor) -> None:
        self.history.masked_fill_(done.view(-1, 1, 1), 0.0)

    def split_student(self, student: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(p (N, dp), c (N, dc), h (N, K, dp)) views of a student observation."""
        sl = self.layouts["student"].slices
        return student[:, sl["p"]], student[:, sl["c"]], student[:, sl["h"]].reshape(-1, self.K, self.p_dim)
