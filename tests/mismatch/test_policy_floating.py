"""Policy-driven floating excitation: a committed tracking expert on a synthetic clip in the classic-MuJoCo plant."""

from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from omnixtreme import PROJECT_ROOT
from omnixtreme.mismatch import Plant, PolicyExcitation, diagnose, load_recording, make_effect, policy_recording
from omnixtreme.mismatch import save_recording, simulate_recording
from omnixtreme.mismatch.floating import check_floating
from omnixtreme.mismatch.policy_floating import ExpertDriver

EXPERTS = PROJECT_ROOT / "data" / "experts" / "h100_8clips"
WALK = EXPERTS / "walk__gmt_walk_stand.safetensors"
WALTZ = EXPERTS / "dance__gmt_dance_waltz.safetensors"
LEGS = slice(0, 12)


@pytest.fixture(scope="module")
def plant():
    return Plant()


@pytest.fixture(scope="module")
def motion(plant):
    from omnixtreme.motion import MotionLibrary
    from omnixtreme.motion.synthetic import make_clip

    return MotionLibrary.from_clips([make_clip("stand", plant.robot), make_clip("step", plant.robot)], plant.robot,
                                    "cpu", control_dt=plant.control_dt)


def test_observation_equals_the_envs(plant, motion):
    """The driver's policy observation of a state equals the tracking env's own policy observation of the same
    state and reference frame: after a reset to a mid-clip frame and after a step with a nonzero action."""
    import warp as wp

    if not wp.is_cpu_available():
        pytest.skip("Warp built without its CPU (LLVM) backend")
    from omnixtreme.envs import TrackingEnvConfig, make_env

    cfg = TrackingEnvConfig(num_envs=1, dr="none", seed=0)
    cfg.observations.groups = ["policy"]
    cfg.observations.noise_enabled = False
    env = make_env("g1_tracking", cfg, motion=motion, robot=plant.robot)
    fp = plant.floating_twin()
    driver = ExpertDriver(PolicyExcitation(WALK, motion, clip=1), fp)
    data = mujoco.MjData(fp.model)
    clip, frame = torch.tensor([1]), torch.tensor([37])
    obs, _ = env.reset_to(clip, frame)
    action = 0.3 * torch.sin(torch.arange(29.0)).unsqueeze(0)
    for step in range(2):
        data.qpos[:] = env.sim.qpos[0].double().numpy()
        data.qvel[:] = env.sim.qvel[0].double().numpy()
        mujoco.mj_kinematics(fp.model, data)
        ref, _ = driver.reference(int(env.frame_ids[0]))
        mine = driver.observe(data, fp, ref)
        assert int(env.frame_ids[0]) == 37 + step
        torch.testing.assert_close(mine, obs["policy"], atol=2e-5, rtol=1e-5)
        driver.prev_action, driver.action = driver.action, action.clone()
        obs, *_ = env.step(action)


def test_loop_reference_is_continuous(plant, motion):
    """Looping re-anchors the clip: the root of pass 2's first frame sits where pass 1's last frame ended."""
    driver = ExpertDriver(PolicyExcitation(WALTZ, motion, clip=1), plant.floating_twin())
    last = driver.n_frames - 1
    end, _ = driver.reference(last)
    start, passes = driver.reference(last + 1)
    assert passes == 1
    torch.testing.assert_close(start.root_pos[:, :2], end.root_pos[:, :2], atol=1e-5, rtol=0)


def test_policy_recording_is_a_floating_recording_that_walks(plant, motion, tmp_path: Path):
    exc = PolicyExcitation(WALTZ, motion, clip=1, duration_s=3.0, start_frame=20)
    rec, info = policy_recording(plant, exc, seed=1)
    assert not info["fell"] and info["terminated_s"] is None and info["mpjpe_mm"] < 100
    loaded = load_recording(save_recording(rec, tmp_path / "walk.npz"), plant.robot.joint_names)
    check_floating(loaded)
    assert not loaded.fixed_base and loaded.num_ticks == 150
    assert np.all(loaded.get("base_pos")[:, 2] > 0.6)
    swing = np.ptp(loaded.q[:, LEGS], axis=0)
    assert swing.max() > 0.2 and np.mean(swing > 0.05) > 0.5  # the legs step, not just balance
    # simulate_recording takes the excitation (same physics and noise draws)
    np.testing.assert_array_equal(simulate_recording(plant, exc, seed=1).q, rec.q)


def test_policy_recording_payload_named(plant, motion):
    """The walking expert tracking a standing clip with a concealed 6-kg payload on the torso: diagnose (blind)
    names mass_offset on the torso. (A clean recording of the same run comes back 'none'; the benchmark's clean
    controls check that.)"""
    exc = PolicyExcitation(WALK, motion, clip=0, duration_s=4.0)
    payload = [make_effect("mass_offset", plant.robot, body="torso_link", delta_kg=6.0)]
    rec, info = policy_recording(plant, exc, payload, seed=3)
    assert not info["fell"]
    rep = diagnose(plant, rec).report
    top = rep["effects"][0]
    assert top["effect"] == "mass_offset" and top["params"]["body"] == "torso_link"
    assert abs(top["params"]["delta_kg"] - 6.0) < 0.6


def test_noise_free_policy_recording_replays_exactly(plant, motion):
    """The recording is the plant's own trajectory: a noise-free recording with a concealed delay and gain error,
    replayed with the same effects from its true (raw) window starts, reproduces the run to round-off (the
    first window is left out: its delayed targets reach back into the unrecorded settle phase)."""
    from omnixtreme.mismatch.floating import FloatingReplayer
    from omnixtreme.mismatch.replay import ReplayConfig
    from omnixtreme.mismatch.simulate import SensorNoise

    names = plant.robot.joint_names
    effects = [make_effect("action_delay", plant.robot, [names.index("left_knee_joint")], delay_s=[0.013]),
               make_effect("kp_scale", plant.robot, [names.index("right_elbow_joint")], scale=[0.7])]
    exc = PolicyExcitation(WALTZ, motion, clip=1, duration_s=2.0)
    rec, _ = policy_recording(plant, exc, effects, SensorNoise(0, 0, 0, 0, 0, 0), seed=0)
    rp = FloatingReplayer(plant.floating_twin(), rec, ReplayConfig(0.4))
    windows = np.arange(1, len(rp.starts))
    assert np.abs(rp.run(effects, windows).res_q).max() < 1e-9
    assert np.abs(rp.run([], windows).res_q).max() > 1e-3  # and the effects do leave a trace


def test_contact_aware_start_states_follow_a_stepping_robot(plant, motion):
    """The foot-consistent start states use the stance feet only (`floating.foot_stance`, read from the
    recording): on a noise-free recording of the waltz expert stepping, the replay from the estimated window
    starts stays within 5 mrad RMSE of the measured joints (the contact-blind estimate, which smooths and averages
    a swinging foot too, misses by 57 mrad); the swing phases are found; a standing run keeps both feet in stance
    throughout and its estimate is the contact-blind one."""
    from omnixtreme.mismatch.floating import FloatingReplayer, foot_consistent_states, joints_only
    from omnixtreme.mismatch.replay import ReplayConfig
    from omnixtreme.mismatch.simulate import SensorNoise

    fp, clean = plant.floating_twin(), SensorNoise(0, 0, 0, 0, 0, 0)

    def estimated_replay_rmse(exc):
        rec, _ = policy_recording(plant, exc, [], clean, seed=1)
        rp = FloatingReplayer(fp, rec, ReplayConfig(0.4))
        out = {}
        for contact in (False, True):
            info = {}
            p, v = foot_consistent_states(fp, rp.raw_qpos, rp.raw_qvel, rec.control_dt, contact=contact, info=info)
            k0 = rp.starts
            res = joints_only(rp.run([], None, (p[k0], v[k0]))).res_q
            out[contact] = (float(np.sqrt(np.mean(res ** 2))), info["stance"], p, v)
        return out

    step = estimated_replay_rmse(PolicyExcitation(WALTZ, motion, clip=1, duration_s=3.0, start_frame=20))
    assert step[True][0] < 5e-3 < step[False][0]
    assert 0.4 < step[True][1].mean() < 0.9  # both feet swing at times
    stand = estimated_replay_rmse(PolicyExcitation(WALK, motion, clip=0, duration_s=3.0))
    assert stand[True][1].all()
    np.testing.assert_allclose(stand[True][2], stand[False][2], atol=1e-12)
    np.testing.assert_allclose(stand[True][3], stand[False][3], atol=1e-9)


def test_sensor_noise_of_a_policy_run_from_one_tick_predictions(plant, motion):
    """Under a 50-Hz policy every tick's new target puts a kink into every joint's velocity, which a local cubic
    keeps as 'noise' (`floating.hf_noise` overestimates q and qd several-fold on a stepping run);
    `floating_diagnose.sensor_noise` takes the joint groups from the nominal plant's one-tick predictions, which
    know the targets, and keeps the high-frequency estimate where that is the lower one (standing: both agree)."""
    from omnixtreme.mismatch.floating import hf_noise
    from omnixtreme.mismatch.floating_diagnose import sensor_noise
    from omnixtreme.mismatch.simulate import SensorNoise

    noise = SensorNoise(2e-4, 0.01, 2e-4, 1e-3, 0.01, 0.01)
    rec, _ = policy_recording(plant, PolicyExcitation(WALTZ, motion, clip=1, duration_s=3.0, start_frame=20), [],
                              noise, seed=2)
    hf = hf_noise(rec)
    var, how = sensor_noise(plant.floating_twin(), rec)
    for g, true in (("q", noise.q_std), ("qd", noise.qd_std)):
        assert hf[g] > 1.5 * true  # what the high-frequency estimate alone gave
        assert how[g] == "one-tick" and np.sqrt(var[g]) == pytest.approx(true, rel=0.1), g
    for g in ("base_pos", "base_rot", "base_linvel", "base_angvel"):
        assert how[g] == "hf" and var[g] == pytest.approx(hf[g] ** 2)
