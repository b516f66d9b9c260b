"""End to end: the tracking env on the real (CPU) MuJoCo-Warp simulator with synthetic clips, 4 worlds."""

import pytest
import torch
from tensordict import TensorDict

from omnixtreme.envs import TrackingEnvConfig, coerce_config, make_env, register_configs
from omnixtreme.robot import load_robot

pytestmark = pytest.mark.slow

NUM = 4


@pytest.fixture(scope="module")
def robot():
    return load_robot()


@pytest.fixture(scope="module")
def motion(robot):
    from omnixtreme.motion import MotionLibrary
    from omnixtreme.motion.synthetic import make_clip

    return MotionLibrary.from_clips([make_clip("squat", robot, duration=3.0), make_clip("wave", robot, duration=2.0)],
                                    robot, "cpu", control_dt=0.02)


@pytest.fixture(scope="module")
def env(robot, motion):
    cfg = TrackingEnvConfig(num_envs=NUM, dr="none", seed=1)
    return make_env("g1_tracking", cfg, motion=motion, robot=robot)


def test_vecenv_interface_and_dims(env):
    assert env.num_envs == NUM and env.num_actions == 29 and env.max_episode_length == 500
    obs = env.get_observations()
    assert isinstance(obs, TensorDict)
    assert obs["policy"].shape == (NUM, 160) and obs["critic"].shape == (NUM, 286)
    assert obs["student"].shape == (NUM, 90 + 64 + 15 * 90)
    assert env.obs_layouts["policy"].dim == 160
    meta = env.export_metadata()
    assert meta["observation_layouts"]["student"]["slices"]["h"] == [154, 1504] and len(meta["kp"]) == 29


def test_reset_to_reference_gives_max_tracking_reward(env):
    env.reset()
    terms = env.reward_terms_now()
    for name in ("anchor_pos", "anchor_ori", "body_pos", "body_ori"):
        assert (terms[name] > 0.999).all(), (name, terms[name])
    # Velocities: the sim's body velocities vs the library's finite differences of the same clip.
    assert (terms["body_lin_vel"] > 0.98).all() and (terms["body_ang_vel"] > 0.98).all()
    assert (env.body_pos_error() < 1e-4).all()
    # Reference joint state is what the policy obs carries, and q - q0 matches q_ref - q0.
    obs = env.get_observations()["policy"]
    sl = env.obs_layouts["policy"].slices
    ref = env.reference()
    torch.testing.assert_close(obs[:, sl["ref_joint_pos"]], ref.joint_pos)
    assert (obs[:, sl["anchor_pos_error"]].abs() < 1e-4).all()


def test_random_actions_steps_finite(env):
    env.reset()
    g = torch.Generator().manual_seed(0)
    total_done = 0
    for _ in range(20):
        a = torch.randn(NUM, 29, generator=g) * 0.5
        obs, rew, dones, extras = env.step(a)
        for k in ("policy", "critic", "student"):
            assert torch.isfinite(obs[k]).all(), k
        assert rew.shape == (NUM,) and torch.isfinite(rew).all()
        assert dones.shape == (NUM,) and extras["time_outs"].shape == (NUM,)
        total_done += int(dones.sum())
    log = extras["log"]
    assert "/Episode_Reward/body_pos" in log and "/Metrics/mpjpe_mm" in log
    assert all(torch.as_tensor(v).numel() == 1 for v in log.values())
    assert 0 < float(log["/Metrics/mpjpe_mm"]) < 1000
    # Episode length / frame counters moved; last action is in the obs.
    sl = env.obs_layouts["policy"].slices
    torch.testing.assert_close(obs["policy"][:, sl["last_action"]],
                               torch.where(dones.unsqueeze(-1), torch.zeros_like(a), a))


def test_reference_lookahead_shows_the_frame_the_next_reward_uses(robot, motion):
    """reference_lookahead=1 (BeyondMimic): the observation carries the reference frame that the reward and
    terminations after the next action compare with; 0 (default): the current frame, one behind it."""
    start = torch.tensor([5, 7, 9, 11])
    for look in (0, 1):
        cfg = coerce_config({"env": {"num_envs": NUM, "dr": "none", "seed": 1,
                                     "observations": {"reference_lookahead": look}}})
        env = make_env("g1_tracking", cfg, motion=motion, robot=robot)
        sl = env.obs_layouts["policy"].slices["ref_joint_pos"]
        obs, _ = env.reset_to(torch.tensor([0, 1, 0, 1]), start)
        shown = obs["policy"][:, sl].clone()
        env.step(torch.zeros(NUM, 29))
        used = env.state.ref_joint_pos  # the frame this step's reward and terminations compared with
        assert env.export_metadata()["reference_lookahead"] == look
        if look:
            torch.testing.assert_close(shown, used)
            # Clamped at the clip's last frame.
            last = env.clip_num_frames[env.clip_ids] - 1
            env.frame_ids.copy_(last)
            env._observe_after_reset(env.reference())
            torch.testing.assert_close(env.get_observations()["policy"][:, sl], env.reference().joint_pos)
        else:
            assert not torch.allclose(shown, used)
            torch.testing.assert_close(shown, motion.get(env.clip_ids, start).joint_pos)
        env.close()


def test_timeout_at_clip_end_and_reset(env, motion):
    env.reset()
    # Put every world two frames before the end of its clip: the next step is not done, the one after is.
    last = env.clip_num_frames[env.clip_ids] - 1
    env.frame_ids.copy_(last - 2)
    _, _, d1, e1 = env.step(torch.zeros(NUM, 29))
    _, _, d2, e2 = env.step(torch.zeros(NUM, 29))
    assert not d1.any()
    assert d2.all() and e2["time_outs"].all()
    assert (env.episode_length_buf == 0).all()
    # new start frames were drawn, off the end of the (possibly newly drawn) clip
    assert (env.frame_ids < env.clip_num_frames[env.clip_ids] - 1).all()
    assert (env.action == 0).all()


def test_termination_scale_and_forced_failure(env):
    env.reset()
    env.termination_scale = 1.5
    assert env.cfg.terminations.scale == 1.5
    # Lift the reference far above the robot: anchor z error > 0.25 * 1.5 -> terminated, not time-out.
    env.frame_ids.zero_()
    env.sim.qpos[:, 2] -= 0.5  # drop the robot 0.5 m relative to its reference
    _, _, d, e = env.step(torch.zeros(NUM, 29))
    assert d.all() and not e["time_outs"].any()
    assert float(e["log"]["/Episode_Termination/anchor_z"]) == 1.0
    env.termination_scale = 1.0


def test_clip_assignment_groups(robot, motion):
    cfg = TrackingEnvConfig(num_envs=NUM, dr="none", clip_assignment="groups")
    env = make_env("g1_tracking", cfg, motion=motion, robot=robot)
    assert env.clip_ids.tolist() == [0, 0, 1, 1]
    for _ in range(3):
        env.reset()
        assert env.clip_ids.tolist() == [0, 0, 1, 1]
    with pytest.raises(ValueError):
        env.set_clip_assignment(torch.tensor([0, 1]))


def test_domain_randomization_moderate(robot, motion):
    from omnixtreme.actuators.envelope import EnvelopeActuator
    from omnixtreme.envs.config import ActuatorConfig

    cfg = TrackingEnvConfig(num_envs=NUM, dr="moderate", seed=3, actuator=ActuatorConfig("envelope"))
    env = make_env("g1_tracking", cfg, motion=motion, robot=robot)
    sim = env.sim
    assert env.dr.missing == []
    assert hasattr(env.actuator, "set_delay")  # wrapped in `delayed` automatically
    assert isinstance(env.actuator.inner, EnvelopeActuator)
    assert (env.actuator.delay >= 0).all() and (env.actuator.delay <= 2).all()
    mu = sim.model_field("geom_friction")[..., 0]
    assert ((mu >= 0.3) & (mu <= 1.2)).all() and mu[:, 0].unique().numel() == NUM
    ipos = sim.model_field("body_ipos")[:, sim.body_id("torso_link")]
    default = sim.default_model_field("body_ipos")[sim.body_id("torso_link")]
    off = (ipos - default).abs()
    assert (off <= torch.tensor([0.025, 0.05, 0.05]) + 1e-6).all() and (off > 0).any()
    zeta = sim.model_field("geom_solref")[..., 1]
    assert ((zeta > 0.2) & (zeta <= 1.0)).all()
    assert (env.dr.joint_bias.abs() <= 0.01).all() and (env.dr.joint_bias != 0).any()
    # Reset noise: the state is near but not at the reference.
    err = env.body_pos_error()
    assert (err > 1e-4).all() and (err < 0.3).all()
    for _ in range(5):
        obs, rew, _, _ = env.step(torch.zeros(NUM, 29))
        assert torch.isfinite(obs["policy"]).all() and torch.isfinite(rew).all()
    # Pushes: a world whose timer runs out gets a root velocity kick, and a new timer in [1, 3] s.
    env.dr.push_timer.copy_(torch.tensor([0.01, 5.0, 5.0, 5.0]))
    before = sim.qvel[:, :6].clone()
    pushed = env.dr.push()
    assert pushed.tolist() == [True, False, False, False]
    assert (sim.qvel[0, :6] != before[0]).any() and torch.equal(sim.qvel[1:, :6], before[1:])
    assert 1.0 <= float(env.dr.push_timer[0]) <= 3.0


def test_rsl_rl_on_policy_runner_iteration(env, tmp_path):
    from rsl_rl.runners import OnPolicyRunner

    cfg = {
        "num_steps_per_env": 4, "save_interval": 100, "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
        "algorithm": {"class_name": "rsl_rl.algorithms:PPO", "num_learning_epochs": 1, "num_mini_batches": 2},
        "actor": {"class_name": "rsl_rl.models:MLPModel", "hidden_dims": [32], "activation": "elu",
                  "distribution_cfg": {"class_name": "rsl_rl.modules:GaussianDistribution", "init_std": 1.0}},
        "critic": {"class_name": "rsl_rl.models:MLPModel", "hidden_dims": [32], "activation": "elu"},
        "multi_gpu": None, "logger": "tensorboard",
    }
    runner = OnPolicyRunner(env, cfg, log_dir=str(tmp_path), device="cpu")
    runner.learn(1)
    assert torch.isfinite(env.get_observations()["policy"]).all()


def test_config_coercion_and_hydra_registration():
    import copy

    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    saved = copy.deepcopy(cs.repo)
    try:
        register_configs()
        assert "g1_tracking.yaml" in cs.repo["env"] and "aggressive.yaml" in cs.repo["dr"]
    finally:  # the structured DR presets would shadow configs/dr/*.yaml for every later compose in this process
        cs.repo = saved
    cfg = coerce_config({"num_envs": 8, "device": "cpu", "dr": {"preset": "aggressive"}, "motion": "a.csv",
                         "actuator": {"name": "envelope", "params": {"friction": True}},
                         "sim": {"physics_dt": 0.005, "decimation": 4, "iterations": 10},
                         "env": {"terminations": {"scale": 1.5}, "rewards": {"action_rate": {"weight": -0.2}}}})
    assert cfg.num_envs == 8 and cfg.dr == "aggressive" and cfg.motion.paths == ["a.csv"]
    assert cfg.actuator.name == "envelope" and cfg.sim == {"iterations": 10}
    assert cfg.terminations.scale == 1.5 and cfg.rewards.action_rate.weight == -0.2
    assert cfg.rewards.anchor_pos.std == 0.3
    assert cfg.dr_config().action_delay == (0, 4)
    assert cfg.motion.ground is False  # a saved config without ground_motion: the clips as stored
    grounded = coerce_config({"motion": "a.csv", "ground_motion": True})
    assert grounded.motion.ground is True and grounded.motion.paths == ["a.csv"]
    with pytest.raises(ValueError, match="ground_motion: must be true or false"):
        coerce_config({"motion": "a.csv", "ground_motion": "yes"})
    with pytest.raises(ValueError):
        coerce_config({"env": {"nonsense": 1}})
    with pytest.raises(ValueError):
        make_env("nope", cfg)
