"""geom_in_contact(): contact flags per world and geom, checked against classic MuJoCo."""

import mujoco
import numpy as np
import torch


def test_standing_robot_touches_the_floor_with_its_feet(make_sim, standing_target):
    sim = make_sim(num_worlds=3)
    sim.q_target.copy_(standing_target().expand_as(sim.q_target))
    for _ in range(3):
        sim.step()
    contact = sim.geom_in_contact()
    feet = sim.geom_ids(r"(left|right)_foot\d_collision")
    left = sim.geom_ids(r"left_foot\d_collision")
    right = sim.geom_ids(r"right_foot\d_collision")
    floor = sim.geom_ids("floor")
    others = [g for g in range(sim.ngeom) if g not in feet + floor]
    assert contact.dtype == torch.bool and contact.shape == (3, sim.ngeom)
    assert contact[:, floor].all()
    assert contact[:, left].any(dim=1).all() and contact[:, right].any(dim=1).all()
    assert not contact[:, others].any(), "only the feet should touch the floor when standing"


def test_contact_flags_match_mujoco_and_are_per_world(make_sim, standing_target):
    sim = make_sim(num_worlds=3)
    sim.q_target.copy_(standing_target().expand_as(sim.q_target))
    sim.step()
    qpos = sim.qpos.clone()
    qpos[1, 2] += 0.5  # world 1 lifted into the air
    sim.reset(qpos=qpos)
    sim.forward()  # contacts for the current state
    contact = sim.geom_in_contact()
    assert not contact[1].any()
    assert contact[0].any() and contact[2].any()
    for w in (0, 2):
        d = mujoco.MjData(sim.mj_model)
        d.qpos[:] = sim.qpos[w].double().numpy()
        mujoco.mj_forward(sim.mj_model, d)
        expected = np.zeros(sim.ngeom, dtype=bool)
        for c in d.contact[: d.ncon]:
            if c.dist < 0:
                expected[c.geom1] = expected[c.geom2] = True
        np.testing.assert_array_equal(contact[w].numpy(), expected)


def test_contact_indicator_is_geom_in_contact_as_float(make_sim, standing_target):
    sim = make_sim(num_worlds=3)
    sim.q_target.copy_(standing_target().expand_as(sim.q_target))
    qpos = sim.qpos.clone()
    qpos[1, 2] += 0.5  # world 1 in the air: no contacts there
    sim.reset(qpos=qpos)
    for _ in range(2):
        sim.step()
        ind = sim.geom_contact_indicator()
        assert ind.dtype == torch.float32 and ind.shape == (3, sim.ngeom)
        assert torch.equal(ind, sim.geom_in_contact().to(torch.float32))
        assert ind.sum() > 0
