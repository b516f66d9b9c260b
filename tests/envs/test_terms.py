"""Reward / termination / observation terms and the adaptive sampler on small hand-made tensors."""

import math

import pytest
import torch

from omnixtreme.envs import rewards as R
from omnixtreme.envs import terminations as T
from omnixtreme.envs.config import RewardsConfig, SamplerConfig, TerminationConfig
from omnixtreme.envs.observations import (
    CRITIC_TERMS, POLICY_TERMS, ObservationManager, group_layouts, term_dims,
)
from omnixtreme.envs.config import ObservationConfig
from omnixtreme.envs.sampler import AdaptiveSampler
from omnixtreme.envs.state import build_state, relative_reference
from omnixtreme.utils.math import quat_from_axis_angle

N, B, J = 2, 3, 4  # worlds, tracked bodies (0 = anchor), joints
ANCHOR = 0
Z = torch.tensor([0.0, 0.0, 1.0])
X = torch.tensor([1.0, 0.0, 0.0])


def rot(axis, angle):
    return quat_from_axis_angle(axis.expand(N, 3), torch.full((N,), float(angle)))


def make_state(**over):
    ident = torch.tensor([1.0, 0.0, 0.0, 0.0]).expand(N, B, 4).clone()
    body_pos = torch.tensor([[0.0, 0.0, 1.0], [0.2, 0.0, 0.5], [0.0, 0.3, 0.1]]).expand(N, B, 3).clone()
    kw = dict(
        joint_pos=torch.zeros(N, J), joint_vel=torch.zeros(N, J), root_quat_w=ident[:, 0].clone(),
        root_lin_vel_w=torch.zeros(N, 3), root_ang_vel_b=torch.zeros(N, 3),
        body_pos_w=body_pos.clone(), body_quat_w=ident.clone(), body_lin_vel_w=torch.zeros(N, B, 3),
        body_ang_vel_w=torch.zeros(N, B, 3),
        ref_joint_pos=torch.zeros(N, J), ref_joint_vel=torch.zeros(N, J), ref_body_pos_w=body_pos.clone(),
        ref_body_quat_w=ident.clone(), ref_body_lin_vel_w=torch.zeros(N, B, 3), ref_body_ang_vel_w=torch.zeros(N, B, 3),
        action=torch.zeros(N, J), prev_action=torch.zeros(N, J), default_joint_pos=torch.zeros(J),
        soft_joint_limits=torch.tensor([[-1.0, 1.0]] * J), undesired_contacts=torch.zeros(N),
        anchor_index=ANCHOR, ee_index=torch.tensor([1, 2]),
    )
    kw.update(over)
    return build_state(**kw)


# ------------------------------------------------------------------------------------------ rewards
def test_tracking_terms_are_one_when_matching():
    s = make_state()
    for name in ("anchor_pos", "anchor_ori", "body_pos", "body_ori", "body_lin_vel", "body_ang_vel"):
        torch.testing.assert_close(R.REWARD_TERMS[name](s, std=0.3), torch.ones(N), msg=name)


def test_anchor_pos_and_ori_hand_computed():
    ref = torch.tensor([[0.0, 0.0, 1.0], [0.2, 0.0, 0.5], [0.0, 0.3, 0.1]]).expand(N, B, 3).clone()
    ref[:, :, 0] += 0.1  # reference 10 cm ahead in x (all bodies)
    s = make_state(ref_body_pos_w=ref)
    torch.testing.assert_close(R.anchor_pos(s, std=0.3), torch.full((N,), math.exp(-0.01 / 0.09)))
    q = torch.tensor([1.0, 0.0, 0.0, 0.0]).expand(N, B, 4).clone()
    q[:, ANCHOR] = rot(X, 0.3)  # anchor rolled by 0.3 rad
    s = make_state(body_quat_w=q)
    torch.testing.assert_close(R.anchor_ori(s, std=0.4), torch.full((N,), math.exp(-0.09 / 0.16)))


def test_relative_body_pos_ignores_xy_offset_and_heading_but_not_shape():
    ref = torch.tensor([[0.0, 0.0, 1.0], [0.2, 0.0, 0.5], [0.0, 0.3, 0.1]]).expand(N, B, 3).clone()
    # Whole reference shifted in xy and turned 90 deg about z: relative terms still perfect.
    yaw = rot(Z, math.pi / 2)
    from omnixtreme.utils.math import quat_apply

    moved = quat_apply(yaw.unsqueeze(1).expand(N, B, 4), ref) + torch.tensor([1.0, -2.0, 0.0])
    s = make_state(ref_body_pos_w=moved, ref_body_quat_w=yaw.unsqueeze(1).expand(N, B, 4).clone())
    torch.testing.assert_close(R.body_pos(s, std=0.3), torch.ones(N))
    torch.testing.assert_close(R.body_ori(s, std=0.4), torch.ones(N))
    assert (R.anchor_pos(s, std=0.3) < 0.01).all()  # the global anchor term does see the shift
    # One body 0.3 m off in z: mean squared error over 3 bodies = 0.09 / 3.
    ref2 = ref.clone()
    ref2[:, 2, 2] += 0.3
    s = make_state(ref_body_pos_w=ref2)
    torch.testing.assert_close(R.body_pos(s, std=0.3), torch.full((N,), math.exp(-(0.09 / 3) / 0.09)))


def test_relative_reference_keeps_reference_anchor_height():
    ref = torch.tensor([[[0.0, 0.0, 1.0], [0.0, 0.0, 0.5]]])
    q = torch.tensor([[[1.0, 0.0, 0.0, 0.0]] * 2])
    pos, _ = relative_reference(ref, q, ref[:, 0], q[:, 0], torch.tensor([[3.0, 4.0, 0.7]]), q[:, 0])
    torch.testing.assert_close(pos, torch.tensor([[[3.0, 4.0, 1.0], [3.0, 4.0, 0.5]]]))


def test_body_ori_and_velocity_terms_hand_computed():
    q = torch.tensor([1.0, 0.0, 0.0, 0.0]).expand(N, B, 4).clone()
    q[:, 1] = rot(X, 0.6)
    s = make_state(body_quat_w=q)
    torch.testing.assert_close(R.body_ori(s, std=0.4), torch.full((N,), math.exp(-(0.36 / 3) / 0.16)))
    v = torch.zeros(N, B, 3)
    v[:, 0, 0] = 1.5
    s = make_state(body_lin_vel_w=v, body_ang_vel_w=2 * v)
    torch.testing.assert_close(R.body_lin_vel(s, std=1.0), torch.full((N,), math.exp(-(2.25 / 3))))
    torch.testing.assert_close(R.body_ang_vel(s, std=3.14), torch.full((N,), math.exp(-(9.0 / 3) / 3.14**2)))


def test_penalty_terms_hand_computed():
    a = torch.tensor([[0.5, -0.5, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    s = make_state(action=a, prev_action=torch.zeros(N, J))
    torch.testing.assert_close(R.action_rate(s), torch.tensor([1.5, 0.0]))
    q = torch.tensor([[1.2, -1.5, 0.0, 0.9], [0.0, 0.0, 0.0, 0.0]])
    s = make_state(joint_pos=q)
    torch.testing.assert_close(R.joint_limit(s), torch.tensor([0.7, 0.0]))
    s = make_state(undesired_contacts=torch.tensor([2.0, 0.0]))
    torch.testing.assert_close(R.undesired_contacts(s), torch.tensor([2.0, 0.0]))


def test_reward_manager_weights_dt_and_episode_log():
    cfg = RewardsConfig()
    m = R.RewardManager(cfg, N, dt=0.02, device="cpu")
    assert m.names == ["anchor_pos", "anchor_ori", "body_pos", "body_ori", "body_lin_vel", "body_ang_vel",
                       "action_rate", "joint_limit", "undesired_contacts"]
    a = torch.tensor([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    r = m.compute(make_state(action=a, undesired_contacts=torch.tensor([0.0, 3.0])))
    # perfect tracking: 0.5 + 0.5 + 4 x 1.0 = 5; penalties -0.1 x 1 (world 0), -0.1 x 3 (world 1); x dt
    torch.testing.assert_close(r, torch.tensor([(5.0 - 0.1) * 0.02, (5.0 - 0.3) * 0.02]))
    log = m.episode_log(torch.tensor([False, False]), 10.0)
    assert float(log["/Episode_Reward/anchor_pos"]) == 0.0  # nobody finished: hold the old value
    log = m.episode_log(torch.tensor([True, False]), 10.0)
    assert float(log["/Episode_Reward/anchor_pos"]) == pytest.approx(0.5 * 0.02 / 10.0)
    assert float(log["/Episode_Reward/undesired_contacts"]) == 0.0
    m.reset(torch.tensor([True, False]))
    assert m.episode_sums[0].abs().sum() == 0 and m.episode_sums[1].abs().sum() > 0
    # Weight 0 removes a term.
    cfg.action_rate.weight = 0.0
    assert "action_rate" not in R.RewardManager(cfg, N, 0.02, "cpu").names


def test_only_positive_clips_the_total_not_the_terms():
    """legged_gym's only_positive_rewards: a step whose penalties outweigh tracking is worth 0, not less;
    the per-term episode sums (logs) keep the unclipped values."""
    cfg = RewardsConfig(scale_by_dt=False, only_positive=True)
    m = R.RewardManager(cfg, N, dt=0.02, device="cpu")
    a = torch.tensor([[10.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])  # action rate 100 -> -10; 1 -> -0.1
    r = m.compute(make_state(action=a))
    torch.testing.assert_close(r, torch.tensor([0.0, 5.0 - 0.1]))
    assert float(m.episode_sums[0, m.names.index("action_rate")]) == pytest.approx(-10.0)


def test_extra_reward_term_registration():
    from omnixtreme.envs.config import RewardTermConfig

    R.register_reward("const_one", lambda s, value=1.0: torch.full((s.num_envs,), value))
    cfg = RewardsConfig(scale_by_dt=False, extra={"bonus": RewardTermConfig(weight=2.0, func="const_one",
                                                                             params={"value": 0.5})})
    m = R.RewardManager(cfg, N, 0.02, "cpu")
    r = m.compute(make_state())
    torch.testing.assert_close(r, torch.full((N,), 5.0 + 1.0))


# ------------------------------------------------------------------------------------- terminations
def test_termination_thresholds_and_scale():
    ref = torch.tensor([[0.0, 0.0, 1.0], [0.2, 0.0, 0.5], [0.0, 0.3, 0.1]]).expand(N, B, 3).clone()
    ref[0, ANCHOR, 2] += 0.30  # world 0: anchor 0.30 m too low -> beyond 0.25, within 1.5 x 0.25
    s = make_state(ref_body_pos_w=ref)
    cfg = TerminationConfig()
    out, parts = T.compute_terminations(s, cfg)
    assert out.tolist() == [True, False] and parts["anchor_z"].tolist() == [True, False]
    cfg.scale = 1.5
    out, _ = T.compute_terminations(s, cfg)
    assert out.tolist() == [False, False]

    # End effector z: body 2 of world 1 is 0.26 m above its reference.
    pos = ref.clone()
    pos[0, ANCHOR, 2] -= 0.30  # undo
    body = pos.clone()
    body[1, 2, 2] += 0.26
    s = make_state(body_pos_w=body)
    assert T.bad_ee_z(s, 0.25).tolist() == [False, True]
    assert T.bad_ee_z(s, 0.25 * 1.5).tolist() == [False, False]

    # Orientation: pitch by a: projected gravity z goes from -1 to -cos(a); |1 - cos a| > 0.8 <=> a > 1.369.
    for angle, expect in ((1.3, False), (1.45, True)):
        q = torch.tensor([1.0, 0.0, 0.0, 0.0]).expand(N, B, 4).clone()
        q[:, ANCHOR] = rot(torch.tensor([0.0, 1.0, 0.0]), angle)
        s = make_state(body_quat_w=q)
        assert T.bad_anchor_ori(s, 0.8).tolist() == [expect, expect], angle
    assert not T.compute_terminations(s, TerminationConfig(scale=1.5))[0].any()
    assert not T.compute_terminations(s, TerminationConfig(enabled=False))[0].any()


# ------------------------------------------------------------------------------------- observations
def test_observation_layouts_and_dims():
    L = group_layouts(29, 14, 15)
    assert L["policy"].dim == 160 and L["critic"].dim == 286 and L["student"].dim == 90 + 64 + 15 * 90
    p = L["policy"].slices
    assert p["ref_joint_pos"] == slice(0, 29) and p["ref_joint_vel"] == slice(29, 58)
    assert p["anchor_pos_error"] == slice(58, 61) and p["anchor_ori_error"] == slice(61, 67)
    assert p["base_lin_vel"] == slice(67, 70) and p["base_ang_vel"] == slice(70, 73)
    assert p["joint_pos"] == slice(73, 102) and p["joint_vel"] == slice(102, 131)
    assert p["last_action"] == slice(131, 160)
    st = L["student"].slices
    assert st["p"] == slice(0, 90) and st["c"] == slice(90, 154) and st["h"] == slice(154, 1504)
    assert st["p/base_ang_vel"] == slice(58, 61) and st["c/anchor_ori_error"] == slice(148, 154)
    assert L["critic"].slices["body_ori"] == slice(286 - 84, 286)


def test_observation_values_and_history():
    cfg = ObservationConfig(history_length=3, noise_enabled=False)
    m = ObservationManager(cfg, N, J, B, noise_scale=1.0, device="cpu")
    s = make_state(joint_pos=torch.full((N, J), 0.1), action=torch.full((N, J), 0.5),
                   ref_joint_pos=torch.full((N, J), 0.2), root_ang_vel_b=torch.tensor([[1.0, 2.0, 3.0]] * N))
    obs = m.compute(s)
    d = term_dims(J, B)
    assert obs["policy"].shape == (N, sum(d[t] for t in POLICY_TERMS))
    assert obs["critic"].shape == (N, sum(d[t] for t in CRITIC_TERMS))
    pol = m.layouts["policy"].slices
    torch.testing.assert_close(obs["policy"][:, pol["joint_pos"]], torch.full((N, J), 0.1))
    torch.testing.assert_close(obs["policy"][:, pol["anchor_ori_error"]], torch.tensor([[1.0, 0, 0, 1, 0, 0]] * N))
    p, c, h = m.split_student(obs["student"])
    assert (h == 0).all()  # nothing before the episode start
    torch.testing.assert_close(p[:, 2 * J:2 * J + 3], torch.tensor([[1.0, 2.0, 3.0]] * N))
    obs2 = m.compute(s)
    _, _, h2 = m.split_student(obs2["student"])
    torch.testing.assert_close(h2[:, -1], p)  # newest history entry = previous p
    assert (h2[:, :-1] == 0).all()
    m.reset(torch.tensor([True, False]))
    assert (m.history[0] == 0).all() and (m.history[1] != 0).any()


def test_observation_noise_only_on_noisy_groups():
    cfg = ObservationConfig(history_length=2)
    m = ObservationManager(cfg, N, J, B, noise_scale=1.0, device="cpu")
    s = make_state()
    clean = ObservationManager(ObservationConfig(history_length=2, noise_enabled=False), N, J, B, 1.0, "cpu").compute(s)
    noisy = m.compute(s)
    assert torch.equal(noisy["critic"], clean["critic"])
    diff = (noisy["policy"] - clean["policy"]).abs()
    sl = m.layouts["policy"].slices
    assert (diff[:, sl["ref_joint_pos"]] == 0).all() and (diff[:, sl["last_action"]] == 0).all()
    assert (diff[:, sl["joint_vel"]] > 0).all() and (diff[:, sl["joint_vel"]] <= 0.5).all()
    assert (diff[:, sl["anchor_pos_error"]] <= 0.25).all()


# ------------------------------------------------------------------------------------------ sampler
def test_adaptive_sampler_shifts_mass_to_failing_bins():
    frames = torch.tensor([250, 100])  # clip 0: 5 bins of 1 s, clip 1: 2 bins
    cfg = SamplerConfig(alpha=0.1)
    s = AdaptiveSampler(cfg, frames, 0.02, "cpu", torch.Generator().manual_seed(0))
    assert s.num_bins == 7
    p0 = s.probabilities(clip=0)
    torch.testing.assert_close(p0, torch.full((5,), 0.2))
    clips0, frames0 = s.sample(4000)
    assert (clips0 == 0).float().mean().item() == pytest.approx(0.5, abs=0.05)  # equal mass per clip
    # Worlds keep failing in clip 0, bin 3 (frames 150..199).
    for _ in range(50):
        clip_ids = torch.zeros(8, dtype=torch.long)
        frame_ids = torch.full((8,), 170)
        failed = torch.tensor([True] * 4 + [False] * 4)
        s.record_failures(clip_ids, frame_ids, failed)
        s.step()
    p = s.probabilities(clip=0)
    # BeyondMimic's kernel puts the mass on the failing bin and the two before it (1 : 0.8 : 0.64).
    assert p[1:4].sum() > 0.9 and p.argmax() == 3
    clips, fr = s.sample(4000)
    assert (clips == 0).float().mean() > 0.9
    in_bins = ((fr >= 50) & (fr < 200) & (clips == 0)).float().mean()
    assert in_bins > 0.85
    # A world pinned to clip 1 still samples only clip 1's frames.
    c1, f1 = s.sample(1000, torch.ones(1000, dtype=torch.long))
    assert (c1 == 1).all() and (f1 < 99).all() and (f1 >= 0).all()
    assert (f1 < 50).float().mean().item() == pytest.approx(0.5, abs=0.06)
    # Frames always stay inside their clip, one before the last.
    assert (fr <= torch.tensor([248, 98])[clips]).all()


def test_adaptive_sampler_kernel_raises_the_lead_in_bins_within_the_clip():
    """BeyondMimic smooths the bin weights with a non-causal kernel (size 3, lambda 0.8): a failure in bin b
    also raises bins b-1 and b-2, so worlds start a little before the hard part; never across clips."""
    frames = torch.tensor([250, 100])  # clip 0: bins 0..4, clip 1: bins 5..6
    s = AdaptiveSampler(SamplerConfig(), frames, 0.02, "cpu")
    s.fail_ema[3] = 100.0  # clip 0, bin 3
    s.fail_ema[5] = 100.0  # clip 1, bin 0: must not leak into clip 0's last bin
    p = s.probabilities(clip=0)
    assert p[2] / p[3] == pytest.approx(0.8, rel=1e-3)
    assert p[1] / p[3] == pytest.approx(0.64, rel=1e-3)
    assert p[4] < 0.01 and p[0] < 0.01
    # The last bin of a clip is repeated past its end: a failure there keeps its full weight.
    s.fail_ema.zero_()
    s.fail_ema[4] = 100.0
    w = s.weights()
    assert w[4].item() == pytest.approx(100.0 + 0.1 / 5, rel=1e-5)
    assert w[3].item() == pytest.approx(100.0 * 1.44 / 2.44 + 0.1 / 5, rel=1e-5)
    assert w[5].item() == pytest.approx(0.1 / 2, rel=1e-5)
    # kernel_size=1: the plain failure EMA (no smoothing).
    s1 = AdaptiveSampler(SamplerConfig(kernel_size=1), frames, 0.02, "cpu")
    s1.fail_ema[3] = 100.0
    assert s1.probabilities(clip=0)[2] < 0.01


def test_sampler_uniform_and_start_modes():
    frames = torch.tensor([60, 30])
    s = AdaptiveSampler(SamplerConfig(mode="start"), frames, 0.02, "cpu")
    c, f = s.sample(10, torch.tensor([1] * 10))
    assert (f == 0).all() and (c == 1).all()
    s = AdaptiveSampler(SamplerConfig(mode="uniform"), frames, 0.02, "cpu")
    c, f = s.sample(2000)
    assert set(c.tolist()) == {0, 1} and (f <= torch.tensor([58, 28])[c]).all()
