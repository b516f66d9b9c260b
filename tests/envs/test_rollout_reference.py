"""A fixed-seed rollout (DR moderate: pushes, reset noise, joint calibration, action delay; observation noise
on; adaptive sampler; short episodes so that worlds reset) reproduces a reference recorded from the env as it
was before the op-count refactor (commit efee5cd): observations of every group, rewards, dones, time-outs,
per-term reward values, the logged metrics and the post-step env.state.

Regenerate (only when behaviour is meant to change): `python tests/envs/test_rollout_reference.py`.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

DATA = Path(__file__).parent / "data" / "rollout_reference.pt"
NUM, STEPS = 4, 30
STATE_FIELDS = ("joint_pos", "joint_vel", "root_lin_vel_b", "body_pos_w", "body_quat_w", "body_lin_vel_w",
                "body_ang_vel_w", "ref_joint_pos", "ref_body_pos_rel_w", "ref_body_quat_rel_w",
                "undesired_contacts", "action", "prev_action")

ATOL = 2e-3
"""The float32 rounding of MuJoCo-Warp's CPU kernels differs between CPU models: on an AMD EPYC (2026-12-19) the
joint and body angular velocities of the reference (recorded on another CPU) came out up to 3.9e-4 off from the
first step on, not growing over the 30 steps; positions, rewards and errors stayed within 2e-5. A behaviour change
moves them by far more."""

pytestmark = pytest.mark.slow


def make_reference_env(compile_: bool = False):
    from omnixtreme.envs import make_env
    from omnixtreme.motion import MotionLibrary, synthetic
    from omnixtreme.robot import load_robot

    robot = load_robot()
    motion = MotionLibrary.from_clips([synthetic.make_clip("squat", robot, duration=1.2),
                                       synthetic.make_clip("wave", robot, duration=2.0)], robot, "cpu")
    cfg = {"env": {"num_envs": NUM, "seed": 3, "compile": compile_, "dr": "moderate", "episode_length_s": 0.4,
                   "observations": {"groups": ["policy", "critic", "teacher", "student"]},
                   "terminations": {"scale": 0.5}}}
    return make_env("g1_tracking", cfg, motion=motion, robot=robot)


def rollout(env) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(11)
    rec: dict[str, list[torch.Tensor]] = {}

    def put(k, v):
        rec.setdefault(k, []).append(v.detach().clone().float())

    obs = env.get_observations()
    for k in ("policy", "critic", "teacher", "student"):
        put(f"obs0/{k}", obs[k])
    for _ in range(STEPS):
        a = torch.randn(NUM, env.num_actions, generator=g) * 0.8
        obs, rew, done, extras = env.step(a)
        for k in ("policy", "critic", "teacher", "student"):
            put(f"obs/{k}", obs[k])
        put("reward", rew)
        put("done", done)
        put("time_outs", extras["time_outs"])
        put("body_pos_error", extras["body_pos_error"])
        put("reward_values", env.rewards.values)
        put("log", torch.stack([torch.as_tensor(extras["log"][k]).float() for k in sorted(extras["log"])]))
        for f in STATE_FIELDS:
            put(f"state/{f}", torch.as_tensor(getattr(env.state, f)))
    out = {k: torch.stack(v) for k, v in rec.items()}
    # Keep the file small: the student's p and c at every step, its history at every tenth step.
    student = out.pop("obs/student")
    out["obs/student_pc"] = student[..., :154].clone()  # clone: torch.save keeps a view's whole storage
    out["obs/student_every10"] = student[9::10].clone()
    out["log_keys"] = sorted(extras["log"])
    return out


def compare(got: dict, ref: dict) -> None:
    assert got["log_keys"] == ref["log_keys"]
    assert int(ref["done"].sum()) >= 4, "the reference rollout should contain resets"
    for k, v in ref.items():
        if k == "log_keys":
            continue
        if k in ("done", "time_outs"):
            assert torch.equal(got[k], v), k
        else:
            torch.testing.assert_close(got[k], v, atol=ATOL, rtol=1e-5, msg=lambda m, k=k: f"{k}: {m}")


def test_rollout_matches_reference():
    ref = torch.load(DATA, weights_only=False)
    compare(rollout(make_reference_env()), ref)


if __name__ == "__main__":
    DATA.parent.mkdir(exist_ok=True)
    data = rollout(make_reference_env())
    torch.save(data, DATA)
    print({k: tuple(v.shape) for k, v in data.items() if isinstance(v, torch.Tensor)},
          "dones", int(data["done"].sum()), "time-outs", int(data["time_outs"].sum()))
