"""Flow-matching student: sizes, the 5-step Euler sampler, the loss, the normaliser and the checkpoint loader."""

import pytest
import torch

from omnixtreme.policies import load_policy
from omnixtreme.policies.flow import FlowConfig, FlowPolicy, RunningNormalizer, euler_times
from omnixtreme.policies.student import MLPStudent, MLPStudentConfig, StudentPolicy, read_student, save_student


def tiny(**kw) -> FlowPolicy:
    torch.manual_seed(0)
    return FlowPolicy(FlowConfig.tiny(**kw))


def test_default_size_and_shapes():
    model = FlowPolicy()
    count = model.param_count()
    print(f"flow policy default size: {count / 1e6:.2f} M parameters")
    assert 14.5e6 < count < 17e6  # "about 15 M" (the 3072 -> 2048 x 3 -> 29 head alone is 14.7 M)
    head = sum(p.numel() for p in model.head.parameters())
    assert head == 3072 * 2048 + 2048 + 2 * (2048 * 2048 + 2048) + 2048 * 29 + 29
    assert model.cfg.obs_dim == 1504 and model.cfg.depth == 2 and model.cfg.heads == 4
    m = tiny()
    obs = torch.randn(5, 1504)
    assert m.tokens(obs).shape == (5, 17, m.cfg.d_model)
    emb = m.encode(obs)
    assert emb.shape == (5, m.cfg.embed_dim)
    assert m.velocity(emb, torch.randn(5, 29), torch.rand(5)).shape == (5, 29)
    assert m.sample(obs).shape == (5, 29)
    assert 3e6 < MLPStudent().param_count() < 3.3e6  # 1504 -> 1024 -> 1024 -> 512 -> 29


def test_every_token_has_its_own_weights():
    m = tiny()
    obs = torch.randn(1, 1504)
    p = obs[:, :90]
    same = torch.cat([p, obs[:, 90:154], p.repeat(1, 15)], dim=1)  # p and every history step identical
    m.normalizer.eval()
    tokens = m.tokens(same)[0]
    assert not torch.allclose(tokens[0], tokens[2]) and not torch.allclose(tokens[2], tokens[3])


def test_sample_is_deterministic_given_the_noise():
    m = tiny()
    obs, noise = torch.randn(4, 1504), torch.randn(4, 29)
    torch.manual_seed(1)
    a = m.sample(obs, noise)
    torch.manual_seed(2)
    b = m.sample(obs, noise)
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert not torch.allclose(a, m.sample(obs, torch.randn(4, 29)))


def test_euler_integration_is_five_steps_at_the_stated_times():
    """`sample` (the head's first layer folded) is the hand-written integration a <- a - v(a, t) / 5 of the
    velocity field at t = 1, 0.8, ..., 0.2, with the encoder run once."""
    m = tiny()
    assert euler_times(5) == pytest.approx([1.0, 0.8, 0.6, 0.4, 0.2])
    obs, noise = torch.randn(3, 1504), torch.randn(3, 29)
    encodes, real_encode = [], m.encode

    def spy_encode(o):
        encodes.append(o)
        return real_encode(o)

    m.encode = spy_encode
    out = m.sample(obs, noise)
    assert len(encodes) == 1  # the encoder runs once per control step, not once per Euler step
    emb, a, path = real_encode(obs), noise, []
    for t in [1.0, 0.8, 0.6, 0.4, 0.2]:
        a = a - m.velocity(emb, a, torch.full((3,), t)) / 5
        path.append(a)
    torch.testing.assert_close(out, a, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(m.denoise(emb, noise, steps=1), noise - m.velocity(emb, noise, torch.ones(3)),
                               rtol=1e-5, atol=1e-6)  # one step: the field at t = 1 alone
    assert not torch.allclose(path[0], path[-1])


def test_folded_head_is_the_default_size_field():
    """At the default size (3072 -> 2048 head) the folded integration matches the unfolded one in float64."""
    torch.manual_seed(0)
    m = FlowPolicy().double()
    obs, noise = torch.randn(2, 1504, dtype=torch.float64), torch.randn(2, 29, dtype=torch.float64)
    emb, a = m.encode(obs), noise
    for t in euler_times(5):
        a = a - m.velocity(emb, a, torch.full((2,), t, dtype=torch.float64)) / 5
    torch.testing.assert_close(m.denoise(emb, noise), a, rtol=1e-10, atol=1e-12)


def test_loss_is_the_flow_matching_objective():
    m = tiny()
    obs, a = torch.randn(6, 1504), torch.randn(6, 29)
    t, eps = torch.rand(6), torch.randn(6, 29)
    a_t = (1 - t)[:, None] * a + t[:, None] * eps
    expected = (m.velocity(m.encode(obs), a_t, t) - (eps - a)).square().mean()
    torch.testing.assert_close(m.loss(obs, a, t=t, noise=eps), expected)
    ts = m.sample_times(20000, "cpu")  # Beta(1.5, 1): mean 0.6, P(t < 0.2) = 0.2^1.5
    assert ts.mean().item() == pytest.approx(0.6, abs=0.01)
    assert (ts < 0.2).float().mean().item() == pytest.approx(0.2 ** 1.5, abs=0.01)


@pytest.mark.parametrize("kind", ["flow", "mlp"])
def test_loss_decreases_when_overfitting_a_fixed_batch(kind):
    torch.manual_seed(0)
    m = tiny() if kind == "flow" else MLPStudent(MLPStudentConfig.tiny())
    obs, a = torch.randn(32, 1504), 0.5 * torch.randn(32, 29)
    t, eps = torch.rand(32), torch.randn(32, 29)
    m.normalizer.update(obs)
    opt = torch.optim.Adam(m.parameters(), lr=1e-2)

    def loss():
        return m.loss(obs, a, t=t, noise=eps) if kind == "flow" else m.loss(obs, a)

    first = loss().item()
    for _ in range(60):
        value = loss()
        opt.zero_grad()
        value.backward()
        opt.step()
    assert loss().item() < 0.3 * first, (first, loss().item())


def test_running_normalizer_matches_the_data_and_freezes():
    norm = RunningNormalizer(3, eps=0.0)
    x = torch.randn(1000, 3) * torch.tensor([1.0, 2.0, 0.5]) + torch.tensor([0.0, 3.0, -1.0])
    for chunk in x.split(128):
        norm.update(chunk)
    torch.testing.assert_close(norm.mean, x.mean(0), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(norm.std, x.std(0, unbiased=False), atol=1e-5, rtol=1e-5)
    before = norm.mean.clone()
    norm(torch.randn(10, 3) + 100)  # evaluating never moves the stats
    torch.testing.assert_close(norm.mean, before)


def test_checkpoint_round_trip_and_loader(tmp_path):
    m = tiny()
    m.normalizer.update(torch.randn(50, 1504) * 3 + 1)
    path = tmp_path / "student_7.pt"
    save_student(path, m, iteration=7, train_config={"robot": "unitree_g1"})
    loaded, saved = read_student(tmp_path)
    assert saved["iteration"] == 7 and saved["kind"] == "flow"
    obs, noise = torch.randn(4, 1504), torch.randn(4, 29)
    torch.testing.assert_close(loaded.sample(obs, noise), m.sample(obs, noise))
    policy = load_policy(path)  # "auto" must pick the student loader, not rsl_rl_expert
    assert isinstance(policy, StudentPolicy) and policy.obs_groups == ("student",) and policy.iteration == 7
    from tensordict import TensorDict

    assert policy(TensorDict({"student": obs}, batch_size=[4])).shape == (4, 29)
    assert isinstance(load_policy(tmp_path, class_name="flow_student"), StudentPolicy)
    tagged = tmp_path / "flow_student_7.pt"  # a slim copy named by its run, as tools/gpu_pipeline.sh returns them
    path.rename(tagged)
    assert isinstance(load_policy(tagged), StudentPolicy)


def test_numbered_checkpoint_names():
    from omnixtreme.policies.base import is_numbered_checkpoint

    assert is_numbered_checkpoint("runs/student_12.pt", "student")
    assert is_numbered_checkpoint("flow_student_168.pt", "student")
    assert not is_numbered_checkpoint("student_final.pt", "student")
    assert not is_numbered_checkpoint("model_12.pt", "student")
    assert not is_numbered_checkpoint("my_student_12.pt.bak", "student")


def test_run_folder_listing_skips_unnumbered_files(tmp_path):
    from omnixtreme.policies.base import numbered_checkpoints

    for name in ["student_10.pt", "student_final.pt", "student_2.pt", "student_best_3.pt", "model_5.pt"]:
        (tmp_path / name).touch()
    assert [p.name for p in numbered_checkpoints(tmp_path, "student")] == ["student_2.pt", "student_10.pt"]


def test_folded_layer_is_kept_until_the_weights_change():
    m = tiny()
    obs, noise = torch.randn(3, 1504), torch.randn(3, 29)
    with torch.no_grad():
        first = m.sample(obs, noise)
        kept = m._fold_cache[1]
        assert m.sample(obs, noise).equal(first) and m._fold_cache[1] is kept  # same weights: not refolded
        optimizer = torch.optim.SGD(m.parameters(), lr=0.1)
    m.loss(obs, noise).backward()
    optimizer.step()  # in-place weight update: the fold must follow
    with torch.no_grad():
        after = m.sample(obs, noise)
        w_e, mm, c = m.folded_first_layer(5)
        torch.testing.assert_close(m._fold_cache[1][1], mm)
        assert not after.allclose(first)
        m.load_state_dict(tiny().state_dict())  # copied-in weights: refolded too
        torch.testing.assert_close(m.sample(obs, noise), first)
