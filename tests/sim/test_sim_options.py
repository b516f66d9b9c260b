"""SimConfig speed switches that must not change the physics: sensors off, the Jacobian layout."""

import mujoco
import pytest
import torch


def _rollout(sim, standing_target, steps=25):
    """qpos after `steps` control steps of a waving, falling-over stand (contacts on, velocities high)."""
    qpos = sim.default_qpos.expand(sim.num_worlds, -1).clone()
    qpos[1, 3:7] = torch.tensor([0.9950, 0.0998, 0.0, 0.0])  # world 1 starts tilted: it falls, more contacts
    sim.reset(None, qpos, torch.zeros(sim.num_worlds, sim.nv))
    for i in range(steps):
        sim.q_target.copy_(standing_target(t=0.02 * i, wave=0.8).expand_as(sim.q_target))
        sim.step()
    return sim.qpos.clone()


def test_sensors_off_by_default_and_dynamics_unchanged(make_sim, standing_target):
    off = make_sim(num_worlds=2)
    assert off.mj_model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_SENSOR
    on = make_sim(num_worlds=2, sensors=True)
    assert not on.mj_model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_SENSOR
    q_off, q_on = _rollout(off, standing_target), _rollout(on, standing_target)
    assert (q_off - off.default_qpos).abs().max() > 0.05  # the rollout moved
    torch.testing.assert_close(q_off, q_on, rtol=0, atol=0)
    assert on.wp_data.sensordata.numpy().any() and not off.wp_data.sensordata.numpy().any()


def test_dense_jacobian_matches_sparse(make_sim, standing_target):
    sparse, dense = make_sim(num_worlds=2), make_sim(num_worlds=2, jacobian="dense")
    assert sparse.wp_model.is_sparse and not dense.wp_model.is_sparse  # auto is sparse for nv = 35
    q_sparse, q_dense = _rollout(sparse, standing_target), _rollout(dense, standing_target)
    torch.testing.assert_close(q_dense, q_sparse, rtol=0, atol=2e-3)


def test_bad_jacobian_name_is_a_clear_error():
    from omnixtreme.sim import SimConfig

    with pytest.raises(ValueError, match="jacobian"):
        SimConfig(jacobian="blocked")
