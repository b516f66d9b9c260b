"""ExBody2's decoupled reward terms on hand-made states, the reward=exbody2 config group, and the env with it."""

import math
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from omnixtreme.envs import rewards_exbody2 as X
from omnixtreme.envs.config import RewardsConfig
from omnixtreme.envs.registry import coerce_config
from omnixtreme.envs.rewards import RewardManager
from omnixtreme.envs.state import build_state
from omnixtreme.utils.math import quat_from_axis_angle

N, B, J = 2, 3, 4  # worlds, bodies (0 = root = anchor), joints
ZAX = torch.tensor([0.0, 0.0, 1.0])
XAX = torch.tensor([1.0, 0.0, 0.0])
CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def rot(axis, angle):
    return quat_from_axis_angle(axis.expand(N, 3), torch.full((N,), float(angle)))


def make_state(**over):
    ident = torch.tensor([1.0, 0.0, 0.0, 0.0]).expand(N, B, 4).clone()
    pos = torch.tensor([[0.0, 0.0, 1.0], [0.2, 0.0, 0.5], [0.0, 0.3, 0.1]]).expand(N, B, 3).clone()
    kw = dict(
        joint_pos=torch.zeros(N, J), joint_vel=torch.zeros(N, J), root_quat_w=ident[:, 0].clone(),
        root_lin_vel_w=torch.zeros(N, 3), root_ang_vel_b=torch.zeros(N, 3),
        body_pos_w=pos.clone(), body_quat_w=ident.clone(), body_lin_vel_w=torch.zeros(N, B, 3),
        body_ang_vel_w=torch.zeros(N, B, 3), ref_joint_pos=torch.zeros(N, J), ref_joint_vel=torch.zeros(N, J),
        ref_body_pos_w=pos.clone(), ref_body_quat_w=ident.clone(), ref_body_lin_vel_w=torch.zeros(N, B, 3),
        ref_body_ang_vel_w=torch.zeros(N, B, 3), action=torch.zeros(N, J), prev_action=torch.zeros(N, J),
        default_joint_pos=torch.zeros(J), soft_joint_limits=torch.tensor([[-1.0, 1.0]] * J),
        undesired_contacts=torch.zeros(N), anchor_index=0, ee_index=torch.tensor([1, 2]),
        feet_contact=torch.zeros(N, 2, dtype=torch.bool), feet_index=torch.tensor([1, 2]),
    )
    kw.update(over)
    return build_state(**kw)


def full(v):
    return torch.full((N,), float(v))


def test_joint_pos_hand_computed():
    q = torch.zeros(N, J)
    q[:, 0], q[:, 1] = 0.3, 0.4  # |dq| = 0.5
    torch.testing.assert_close(X.exb_joint_pos(make_state(joint_pos=q), coef=0.7), full(math.exp(-0.35)))


def test_keypoints_in_root_frame_ignore_root_pose_but_not_shape():
    term = X.KeypointPos(N, 0.02, "cpu", reset_period_s=0.0)
    ref = torch.tensor([[0.0, 0.0, 1.0], [0.2, 0.0, 0.5], [0.0, 0.3, 0.1]]).expand(N, B, 3)
    yaw = rot(ZAX, 1.0)
    from omnixtreme.utils.math import quat_apply

    # Whole reference turned and moved (root included): the local keypoints are identical.
    moved = quat_apply(yaw.unsqueeze(1).expand(N, B, 4), ref) + torch.tensor([3.0, -1.0, 0.2])
    s = make_state(ref_body_pos_w=moved, ref_body_quat_w=yaw.unsqueeze(1).expand(N, B, 4).clone())
    torch.testing.assert_close(term(s), torch.ones(N))
    # Body 2 off by 0.3 m: mean over 3 bodies of |dp| = 0.1.
    ref2 = ref.clone()
    ref2[:, 2, 1] += 0.3
    torch.testing.assert_close(term(make_state(ref_body_pos_w=ref2)), full(math.exp(-0.1)))


def test_global_keypoints_drift_until_the_frame_reset():
    term = X.KeypointPos(N, 0.02, "cpu", reset_period_s=0.06)  # re-align every 3 steps
    s0 = make_state()
    torch.testing.assert_close(term(s0), torch.ones(N))  # step 0: aligned
    drifted = make_state(body_pos_w=s0.body_pos_w + torch.tensor([0.4, 0.0, 0.0]))
    torch.testing.assert_close(term(drifted), full(math.exp(-0.4)))  # step 1: drift counts
    torch.testing.assert_close(term(drifted), full(math.exp(-0.4)))  # step 2
    torch.testing.assert_close(term(drifted), torch.ones(N))  # step 3: frame reset onto the robot
    torch.testing.assert_close(term(drifted), torch.ones(N))
    term.reset(torch.tensor([True, False]))  # world 0 re-aligns at its next step, world 1 keeps its frame
    out = term(s0)
    torch.testing.assert_close(out, torch.tensor([1.0, math.exp(-0.4)]))


def test_root_velocity_direction_roll_pitch_yaw():
    v_ref = torch.zeros(N, B, 3)
    v_ref[:, 0] = torch.tensor([1.0, 0.0, 0.0])
    v = torch.tensor([0.0, 0.5, 0.0]).expand(N, 3)  # |dv| = sqrt(1.25), 90 deg off
    s = make_state(ref_body_lin_vel_w=v_ref, root_lin_vel_w=v.clone())
    torch.testing.assert_close(X.exb_root_lin_vel(s, coef=4.0), full(math.exp(-4 * math.sqrt(1.25))))
    torch.testing.assert_close(X.exb_vel_direction(s, coef=4.0), full(math.exp(-4.0)))
    s = make_state(root_lin_vel_w=v.clone())  # reference at rest: no direction to follow
    torch.testing.assert_close(X.exb_vel_direction(s), torch.ones(N))
    # Root rolled by 0.3 rad, reference upright; yaw rate 0.5 rad/s too slow.
    q = rot(XAX, 0.3)
    s = make_state(root_quat_w=q, body_quat_w=q.unsqueeze(1).expand(N, B, 4).clone())
    torch.testing.assert_close(X.exb_root_roll_pitch(s), full(math.exp(-0.3)))
    w_ref = torch.zeros(N, B, 3)
    w_ref[:, 0, 2] = 0.5
    torch.testing.assert_close(X.exb_root_yaw(make_state(ref_body_ang_vel_w=w_ref)), full(math.exp(-0.5)))
    qy = rot(ZAX, 3.0)  # heading error wraps: reference at +3.0, robot at -3.0 -> 2 pi - 6 = 0.283
    s = make_state(ref_body_quat_w=qy.unsqueeze(1).expand(N, B, 4).clone(), root_quat_w=rot(ZAX, -3.0))
    torch.testing.assert_close(X.exb_root_yaw(s, mode="heading"), full(math.exp(-(2 * math.pi - 6.0))), atol=1e-5,
                               rtol=1e-5)


def test_feet_air_time_and_stumble():
    term = X.FeetAirTime(N, 0.1, "cpu", threshold=0.5, min_ref_speed=0.1)
    v_ref = torch.zeros(N, B, 3)
    v_ref[:, 0, 0] = 1.0
    air = make_state(ref_body_lin_vel_w=v_ref)
    land = torch.zeros(N, 2, dtype=torch.bool)
    land[:, 0] = True
    landed = make_state(ref_body_lin_vel_w=v_ref, feet_contact=land)
    for _ in range(7):
        torch.testing.assert_close(term(air), torch.zeros(N))
    # Foot 0 lands after 8 steps of 0.1 s in the air: 0.8 - 0.5 = 0.3; foot 1 still airborne.
    torch.testing.assert_close(term(landed), full(0.3))
    torch.testing.assert_close(term(landed), torch.zeros(N))  # staying on the ground earns nothing
    # Stumble: foot 1 (body 1) touches while moving 0.6 m/s sideways.
    contact = torch.tensor([[False, False], [True, True]])
    vel = torch.zeros(N, B, 3)
    vel[:, 1, 1] = 0.6
    s = make_state(feet_contact=contact, body_lin_vel_w=vel)
    torch.testing.assert_close(X.feet_stumble(s, max_speed=0.5), torch.tensor([0.0, 1.0]))


def test_waist_penalty():
    q = torch.zeros(N, 15)
    q[:, 13], q[:, 14], q[:, 12] = 0.1, -0.2, 1.0  # waist yaw not penalised
    s = make_state(joint_pos=q, default_joint_pos=torch.zeros(15))
    torch.testing.assert_close(X.waist_roll_pitch(s), full(0.05))


def test_hydra_reward_group_and_yaml_joint_ids():
    from omnixtreme.robot import load_robot

    with initialize_config_dir(config_dir=str(CONFIGS), version_base=None):
        bm = compose("train")
        ex = compose("train", overrides=["reward=exbody2"])
    # the beyondmimic preset: the dataclass defaults with the adaptive sigmas on
    assert coerce_config({"rewards": bm.rewards}).rewards == RewardsConfig(adaptive_std=True)
    rewards = coerce_config({"rewards": ex.rewards}).rewards
    assert rewards.body_pos.weight == 0.0 and rewards.extra["joint_pos"].weight == 3.0
    names = load_robot("unitree_g1").joint_names
    ids = rewards.extra["waist_roll_pitch"].params["joint_ids"]
    assert [names[i] for i in ids] == ["waist_roll_joint", "waist_pitch_joint"]
    manager = RewardManager(rewards, N, 0.02, "cpu")
    assert sorted(manager.names) == sorted(
        ["joint_limit", "action_rate", "joint_pos", "keypoint_pos", "root_lin_vel", "vel_direction",
         "root_roll_pitch", "root_yaw", "feet_air_time", "feet_stumble", "waist_roll_pitch"])


def test_env_steps_with_exbody2_rewards():
    from omnixtreme.envs import make_env

    with initialize_config_dir(config_dir=str(CONFIGS), version_base=None):
        cfg = compose("train", overrides=["reward=exbody2", "num_envs=2", "dr=none"])
    env = make_env("g1_tracking", {"num_envs": 2, "rewards": cfg.rewards, "observations": {"groups": ["policy"]}})
    assert env.state.feet_contact.shape == (2, 2)
    assert bool(env.state.feet_contact.all())  # reference start pose: both soles on the floor
    for _ in range(3):
        _, reward, _, extras = env.step(torch.zeros(2, env.num_actions))
    assert torch.isfinite(reward).all() and (reward > 0).all()
    assert "/Episode_Reward/keypoint_pos" in extras["log"]
    env.close()
