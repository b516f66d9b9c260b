"""The env step captured as one CUDA graph gives the same step as the eager step (GPU only).

MuJoCo-Warp on a GPU is not bitwise deterministic (contact atomics): two eager envs fed the same actions agree
to ~1e-5 for two steps and then drift apart by up to 0.2 in a joint velocity (measured on an H100). So the
step is compared from the same state: before every step the graphed env gets the eager env's physics state."""

import pytest
import torch

from omnixtreme.envs import make_env
from omnixtreme.motion import MotionLibrary, synthetic

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def sync_physics(dst, src) -> None:
    """Copy src's physics state (and solver warm start) into dst's buffers in place (the graph reads them)."""
    for name in ("qpos", "qvel", "_qacc_warmstart"):
        getattr(dst.sim, name).copy_(getattr(src.sim, name))
    dst.sim.kinematics()


def deterministic_env(graph: bool, motion):
    cfg = {"num_envs": 64, "device": "cuda", "dr": "none", "cuda_graph": graph,
           "observations": {"noise_enabled": False}, "sampler": {"mode": "start"}}
    return make_env("g1_tracking", {"env": cfg}, motion=motion)


@cuda
def test_graph_step_matches_eager():
    motion = MotionLibrary.from_clips([synthetic.make_clip("squat", duration=3.0)], device="cuda")
    graphed, eager = deterministic_env(True, motion), deterministic_env(False, motion)
    assert graphed.step_graph_captured and not eager.step_graph_captured
    g = torch.Generator(device="cuda").manual_seed(0)
    for _ in range(20):
        a = torch.randn(64, 29, device="cuda", generator=g) * 0.3
        sync_physics(graphed, eager)
        obs_g, rew_g, done_g, ex_g = graphed.step(a)
        obs_e, rew_e, done_e, ex_e = eager.step(a)
        torch.testing.assert_close(obs_g["policy"], obs_e["policy"], atol=2e-3, rtol=1e-3)
        torch.testing.assert_close(rew_g, rew_e, atol=1e-4, rtol=1e-3)
        assert torch.equal(done_g, done_e)
    # Outputs are copies: a later step must not overwrite what the caller kept.
    kept = obs_g["policy"].clone()
    graphed.step(torch.zeros(64, 29, device="cuda"))
    assert torch.equal(kept, obs_g["policy"])


@cuda
def test_graph_keeps_env_state_live_and_follows_pinned_starts():
    """Readers of env.state (eval metrics) see every replayed step; reset_to (pinned clips and frames after
    sampled ones) re-captures, and later pins are copied into the storage the graph reads."""
    motion = MotionLibrary.from_clips([synthetic.make_clip("squat", duration=3.0),
                                       synthetic.make_clip("wave", duration=3.0)], device="cuda")
    graphed, eager = deterministic_env(True, motion), deterministic_env(False, motion)
    for frame in (10, 40):
        clips = torch.arange(64, device="cuda") % 2
        frames = torch.full((64,), frame, device="cuda")
        graphed.reset_to(clips, frames)
        eager.reset_to(clips, frames)
        assert graphed.step_graph_captured
        g = torch.Generator(device="cuda").manual_seed(frame)
        for _ in range(5):
            a = torch.randn(64, 29, device="cuda", generator=g) * 0.3
            sync_physics(graphed, eager)
            graphed.step(a)
            eager.step(a)
            torch.testing.assert_close(graphed.state.body_pos_w, eager.state.body_pos_w, atol=2e-3, rtol=1e-3)
            assert torch.equal(graphed.frame_ids, eager.frame_ids)


def test_pack_log_round_trip_and_fallbacks():
    from omnixtreme.envs.graphed import pack_log

    log = {"a": torch.tensor(1.5), "b": torch.tensor(-2.0), "c": torch.tensor(0.25)}
    keys, flat = pack_log(log)
    assert keys == ["a", "b", "c"] and flat.shape == (3,)
    back = dict(zip(keys, flat.clone().unbind(0)))
    assert all(torch.equal(back[k], log[k]) and back[k].dim() == 0 for k in log)
    assert pack_log({"a": torch.tensor(1.0), "n": 3}) == (None, None)  # not all tensors
    assert pack_log({"a": torch.tensor(1.0), "i": torch.tensor(2)}) == (None, None)  # mixed dtypes
    assert pack_log({"v": torch.ones(2)}) == (None, None)  # not 0-d
    assert pack_log({}) == (None, None)
