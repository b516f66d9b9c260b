"""Masked resets and NaN/overflow recovery."""

import mujoco
import numpy as np
import torch


def _kinematics(sim, qpos):
    d = mujoco.MjData(sim.mj_model)
    d.qpos[:] = qpos.double().numpy()
    mujoco.mj_kinematics(sim.mj_model, d)
    return d


def test_masked_reset_touches_only_masked_worlds(make_sim, standing_target):
    sim = make_sim(num_worlds=4, actuator="delayed", actuator_kwargs={"delay": 2})
    sim.q_target.copy_(standing_target(wave=0.5).expand_as(sim.q_target))
    for _ in range(3):
        sim.step()
    assert bool(sim.actuator.primed.all())
    before = {k: getattr(sim, k).clone() for k in ("qpos", "qvel", "body_pos_w", "body_quat_w", "ctrl")}

    qpos = sim.default_qpos.expand(4, -1).clone()
    qpos[:, 0:3] = torch.tensor([1.0, 2.0, 0.9])
    half = torch.tensor([np.cos(0.3), 0.0, 0.0, np.sin(0.3)], dtype=torch.float32)  # yaw 0.6 rad
    qpos[:, 3:7] = half
    qpos[:, 7 + 3] = 1.1  # left knee
    qvel = torch.full((4, sim.nv), 0.25)
    mask = torch.tensor([False, True, False, True])
    qpos[3, 0] = -1.0
    sim.reset(mask, qpos, qvel)

    for k, old in before.items():
        new = getattr(sim, k)
        assert torch.equal(new[~mask], old[~mask]), f"{k} of unmasked worlds changed"
    assert torch.equal(sim.qpos[mask], qpos[mask])
    assert torch.equal(sim.qvel[mask], qvel[mask])
    assert torch.all(sim.ctrl[mask] == 0)
    assert sim.actuator.primed.tolist() == [True, False, True, False]
    # body poses valid immediately, without a step
    for w in (1, 3):
        d = _kinematics(sim, qpos[w])
        np.testing.assert_allclose(sim.body_pos_w[w].numpy(), d.xpos, atol=1e-5)
        np.testing.assert_allclose(sim.body_quat_w[w].numpy(), d.xquat, atol=1e-5)
    assert sim.body_pos_w[1, sim.body_id("pelvis")].tolist() == [1.0, 2.0, 0.8999999761581421]


def test_reset_defaults_and_indices(make_sim):
    sim = make_sim(num_worlds=3)
    sim.qpos[:, 0] += 0.5
    sim.qvel[:] = 1.0
    sim.reset(torch.tensor([2]))  # world indices are accepted too; qpos/qvel None -> default pose, rest
    assert torch.equal(sim.qpos[2], sim.default_qpos)
    assert torch.all(sim.qvel[2] == 0)
    assert torch.all(sim.qvel[:2] == 1.0)
    sim.reset()
    assert torch.equal(sim.qpos, sim.default_qpos.expand_as(sim.qpos))


def test_nan_world_is_reset_and_counted(make_sim, standing_target):
    qt = standing_target(wave=0.5)
    sims = [make_sim(num_worlds=3) for _ in range(2)]
    for s in sims:
        s.q_target.copy_(qt.expand_as(s.q_target))
        s.step()
        s.step()
    sim, ref = sims
    sim.qvel[1, 10] = float("nan")
    sim.step()
    ref.step()

    assert sim.bad_world_mask.tolist() == [False, True, False]
    assert int(sim.nan_resets) == 1
    assert torch.equal(sim.qpos[1], sim.default_qpos)
    assert torch.all(sim.qvel[1] == 0)
    assert torch.isfinite(sim.body_pos_w).all() and torch.isfinite(sim.applied_torque).all()
    d = _kinematics(sim, sim.default_qpos)
    np.testing.assert_allclose(sim.body_pos_w[1].numpy(), d.xpos, atol=1e-5)
    for w in (0, 2):  # the other worlds stepped exactly as without the NaN
        torch.testing.assert_close(sim.qpos[w], ref.qpos[w], atol=1e-6, rtol=0)
        torch.testing.assert_close(sim.qvel[w], ref.qvel[w], atol=1e-5, rtol=0)

    # overflow (finite but absurd velocity) counts as well; the mask is per step
    sim.qvel[2, 0] = 5.0 * sim.cfg.max_qvel
    sim.step()
    assert sim.bad_world_mask.tolist() == [False, False, True]
    assert int(sim.nan_resets) == 2
    sim.step()
    assert not bool(sim.bad_world_mask.any())
    assert int(sim.nan_resets) == 2
    assert torch.isfinite(sim.qpos).all() and torch.isfinite(sim.qvel).all()


def test_frames_only_reset_then_com_kinematics_equals_full_reset(make_sim, standing_target):
    fields = ("body_pos_w", "body_quat_w", "cvel", "subtree_com")
    out = []
    for com in (True, False):
        sim = make_sim(num_worlds=3)
        sim.q_target.copy_(standing_target(wave=0.5).expand_as(sim.q_target))
        for _ in range(2):
            sim.step()
        qpos, qvel = sim.qpos.clone(), torch.full((3, sim.nv), 0.3)
        qpos[:, 0] += 0.4
        mask = torch.tensor([True, False, True])
        stale = sim.cvel.clone()
        sim.reset(mask, qpos, qvel, com=com)
        if not com:
            assert torch.equal(sim.cvel, stale)  # velocities of the reset worlds not recomputed yet
            sim.com_kinematics()
        out.append({k: getattr(sim, k).clone() for k in fields})
    for k in fields:
        assert torch.equal(out[0][k], out[1][k]), k
