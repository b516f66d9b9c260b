"""MotionLibrary: offsets and gather, stored values against MuJoCo, cache behaviour, memory budget, npz input."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from omnixtreme.motion import MotionLibrary, load_clip
from omnixtreme.motion import cache as motion_cache
from omnixtreme.motion.kinematics import Kinematics


@pytest.fixture(scope="module")
def lib(synthetic_dir, tmp_path_factory):
    return MotionLibrary.load(synthetic_dir, cache_dir=tmp_path_factory.mktemp("cache"))


def test_offsets_counts_and_metadata(lib):
    assert lib.clip_names == ("hop", "squat", "stand", "step", "turn", "wave")  # sorted folder order
    # 60 fps source, durations hop 3 s, others 2-4 s -> exactly duration * 50 + 1 frames at 50 Hz.
    expected = [151, 201, 101, 201, 201, 201]
    assert lib.clip_num_frames.tolist() == expected
    assert lib.clip_offsets.tolist() == np.concatenate([[0], np.cumsum(expected)[:-1]]).tolist()
    assert lib.total_frames == sum(expected) and torch.all(lib.clip_fps_source == 60.0)
    assert lib.body_names[0] == "pelvis" and "torso_link" in lib.body_names and len(lib.body_names) == 14


def test_get_gathers_the_right_rows_and_clamps(lib):
    clip_ids = torch.tensor([0, 5, 3, 1, 1, 2])
    frame_ids = torch.tensor([0, 200, 17, 999, -4, 50])
    ref = lib.get(clip_ids, frame_ids)
    expected_frames = [0, 200, 17, 200, 0, 50]  # past the end -> last frame, negative -> first
    for n, (c, f) in enumerate(zip(clip_ids.tolist(), expected_frames)):
        whole = lib.get_clip(c)
        for name in ("joint_pos", "joint_vel", "body_pos_w", "body_quat_w", "body_lin_vel_w", "body_ang_vel_w"):
            assert torch.equal(getattr(ref, name)[n], getattr(whole, name)[f]), name
    assert ref.body_pos_w.shape == (6, 14, 3) and ref.body_quat_w.shape == (6, 14, 4)
    assert torch.equal(ref.root_pos, ref.body_pos_w[:, 0]) and ref.root_quat.dtype == torch.float32


def test_stored_poses_match_mujoco_and_source(lib, model, synthetic_dir):
    """A stored frame = MuJoCo FK of the resampled qpos; at 60 -> 50 Hz frame 30 is source frame 36 exactly."""
    clip = load_clip(synthetic_dir / "squat.csv")
    ref = lib.get(torch.tensor([1]), torch.tensor([30]))
    np.testing.assert_allclose(ref.joint_pos[0].numpy(), clip.joint_pos[36], atol=1e-6)
    data = mujoco.MjData(model)
    data.qpos[:] = np.concatenate([clip.root_pos[36], clip.root_quat[36], clip.joint_pos[36]])
    mujoco.mj_kinematics(model, data)
    ids = [model.body(n).id for n in lib.body_names]
    np.testing.assert_allclose(ref.body_pos_w[0].numpy(), data.xpos[ids], atol=1e-5)
    q, q_ref = ref.body_quat_w[0].double().numpy(), data.xquat[ids]
    assert np.minimum(np.abs(q - q_ref).max(-1), np.abs(q + q_ref).max(-1)).max() < 1e-5


def test_velocities_are_consistent_with_positions(lib):
    turn = lib.get_clip(4)
    # Turning 90 deg in 3 s with a cosine ease: peak yaw rate = (pi/2) * pi / (2 * 3) = 0.822 rad/s.
    yaw_rate = turn.root_ang_vel_w[:, 2]
    assert abs(yaw_rate.max().item() - 0.822) < 0.01 and turn.root_ang_vel_w[:, :2].abs().max() < 1e-4
    hop = lib.get_clip(0)
    pelvis_vz = hop.body_lin_vel_w[:, 0, 2]
    dz = (hop.root_pos[2:, 2] - hop.root_pos[:-2, 2]) / (2 * lib.dt)
    np.testing.assert_allclose(pelvis_vz[1:-1].numpy(), dz.numpy(), atol=1e-4)
    stand = lib.get_clip(2)
    assert stand.joint_vel.abs().max() < 1e-5 and stand.body_lin_vel_w.abs().max() < 1e-5


def test_cache_hit_skips_parsing_and_fk(synthetic_dir, tmp_path, monkeypatch):
    cache_dir = tmp_path / "cache"
    first = MotionLibrary.load(synthetic_dir, cache_dir=cache_dir)
    assert first.load_stats.processed == 6 and first.load_stats.cache_hits == 0
    assert len(list(cache_dir.glob("*.pt"))) == 6 and not list(cache_dir.glob(".*tmp"))

    def boom(*args, **kwargs):
        raise AssertionError("FK / parsing must not run on a cache hit")

    monkeypatch.setattr(Kinematics, "forward", boom)
    monkeypatch.setattr("omnixtreme.motion.library.load_clip", boom)
    second = MotionLibrary.load(synthetic_dir, cache_dir=cache_dir)
    assert second.load_stats.cache_hits == 6 and second.load_stats.processed == 0
    assert torch.equal(first.frames, second.frames)
    # Another control rate is another key: it must miss (and therefore hit the patched FK).
    with pytest.raises(AssertionError, match="must not run"):
        MotionLibrary.load(synthetic_dir, cache_dir=cache_dir, control_dt=0.04)


def test_cache_key_changes_with_content_and_corrupt_entry_recovers(synthetic_dir, tmp_path):
    folder = tmp_path / "clips"
    folder.mkdir()
    for name in ("stand.csv", "index.csv"):
        (folder / name).write_bytes((synthetic_dir / name).read_bytes())
    cache_dir = tmp_path / "cache"
    MotionLibrary.load(folder, cache_dir=cache_dir)
    (entry,) = cache_dir.glob("*.pt")
    entry.write_bytes(b"not a torch file")
    again = MotionLibrary.load(folder, cache_dir=cache_dir)
    assert again.load_stats.processed == 1  # corrupt entry -> recomputed and rewritten
    (folder / "stand.csv").write_text((folder / "stand.csv").read_text().replace("0.000000", "0.000001", 1))
    changed = MotionLibrary.load(folder, cache_dir=cache_dir)
    assert changed.load_stats.processed == 1 and len(list(cache_dir.glob("*.pt"))) == 2


def test_atomic_write_leaves_nothing_on_failure(tmp_path, monkeypatch):
    def failing_save(obj, f):
        f.write(b"half")
        raise OSError("disk full")

    monkeypatch.setattr(motion_cache.torch, "save", failing_save)
    target = tmp_path / "c" / "clip-abc.pt"
    with pytest.raises(OSError, match="disk full"):
        motion_cache.write_entry(target, {"frames": torch.zeros(2)})
    assert list(target.parent.iterdir()) == []


def test_memory_budget_ten_hours_under_4gb(lib):
    per_second = lib.bytes_per_clip_second
    # 240 fp32 values per frame (2 x 29 joints + 14 bodies x 13) at 50 Hz = 48 kB/s; 10 h must fit in 4 GB.
    assert 40_000 < per_second < 50_000 and per_second * 36_000 <= 4e9
    assert lib.memory_bytes() >= lib.frames.numel() * 4


def test_npz_input_matches_csv(lib, synthetic_dir, tmp_path, model):
    """An mjlab npz written from MuJoCo FK of the squat loads to the same library frames as the CSV."""
    clip = load_clip(synthetic_dir / "squat.csv")
    data = mujoco.MjData(model)
    pos, quat = [], []
    for t in range(clip.num_frames):
        data.qpos[:] = np.concatenate([clip.root_pos[t], clip.root_quat[t], clip.joint_pos[t]])
        mujoco.mj_kinematics(model, data)
        pos.append(data.xpos[1:].copy())
        quat.append(data.xquat[1:].copy())
    path = tmp_path / "squat.npz"
    T = clip.num_frames
    np.savez(path, fps=np.array([60.0]), joint_pos=clip.joint_pos.astype(np.float32),
             joint_vel=np.zeros((T, 29), np.float32), body_pos_w=np.array(pos, np.float32),
             body_quat_w=np.array(quat, np.float32), body_lin_vel_w=np.zeros((T, 30, 3), np.float32),
             body_ang_vel_w=np.zeros((T, 30, 3), np.float32))
    from_npz = MotionLibrary.load([path], cache_dir=None)
    assert from_npz.clip_names == ("squat",) and from_npz.clip_fps_source.item() == 60.0
    start, count = int(lib.clip_offsets[1]), int(lib.clip_num_frames[1])
    # fp32 npz vs 6-decimal CSV: poses agree to ~1e-6, finite-difference velocities to ~1e-4.
    np.testing.assert_allclose(from_npz.frames.numpy(), lib.frames[start:start + count].numpy(), atol=2e-4)


def test_reset_state_is_the_root_and_joint_state_of_the_frame(lib):
    from omnixtreme.utils.math import quat_apply_inverse

    clips = torch.arange(lib.num_clips).repeat(3)
    frames = torch.arange(clips.numel()) * 7
    ref = lib.get(clips, frames)
    qpos, qvel = lib.reset_state(ref)
    assert torch.equal(qpos, torch.cat([ref.root_pos, ref.root_quat, ref.joint_pos], dim=-1))
    ang_b = quat_apply_inverse(ref.root_quat, ref.root_ang_vel_w)  # what the env computed on every reset
    assert torch.equal(qvel, torch.cat([ref.root_lin_vel_w, ang_b, ref.joint_vel], dim=-1))
    assert torch.equal(ref.root_ang_vel_b, ang_b)


def _shifted(clip, dz: float):
    import dataclasses

    root = clip.root_pos.copy()
    root[:, 2] += dz
    return dataclasses.replace(clip, name=f"{clip.name}_{dz:+.3f}", root_pos=root)


@pytest.mark.parametrize("dz", [0.06, -0.03])
def test_grounding_puts_a_floating_or_sunken_clip_on_the_floor(robot, dz):
    from omnixtreme.motion.synthetic import make_clip

    clip = make_clip("squat", robot=robot, duration=2.0)
    plain = MotionLibrary.from_clips([clip], robot)
    moved = _shifted(clip, dz)
    as_stored = MotionLibrary.from_clips([moved], robot, ground=False)
    grounded = MotionLibrary.from_clips([moved], robot, ground=True)
    assert as_stored.clip_ground_offsets.tolist() == [0.0]
    # the synthetic squat stands on the floor (its own offset is within tolerance), so grounding undoes dz
    assert float(grounded.clip_ground_offsets[0]) == pytest.approx(-dz, abs=0.005)
    a, b, c = (lib.get_clip(0) for lib in (plain, as_stored, grounded))
    assert torch.allclose(b.body_pos_w[..., 2], a.body_pos_w[..., 2] + dz, atol=1e-5)
    shift = float(grounded.clip_ground_offsets[0])
    assert torch.allclose(c.body_pos_w[..., 2], b.body_pos_w[..., 2] + shift, atol=1e-5)
    for name in ("joint_pos", "joint_vel", "body_quat_w", "body_lin_vel_w", "body_ang_vel_w"):
        assert torch.equal(getattr(c, name), getattr(b, name)), name
    assert torch.equal(c.body_pos_w[..., :2], b.body_pos_w[..., :2])
    qpos, _ = grounded.reset_state(grounded.get(torch.zeros(1, dtype=torch.long), torch.zeros(1, dtype=torch.long)))
    assert float(qpos[0, 2]) == pytest.approx(float(c.root_pos[0, 2]))  # resets start from the grounded root


def test_grounding_leaves_clips_within_tolerance_bit_for_bit(robot, synthetic_dir, tmp_path):
    on = MotionLibrary.load(synthetic_dir, robot, cache_dir=tmp_path, ground=True)
    off = MotionLibrary.load(synthetic_dir, robot, cache_dir=tmp_path, ground=False)
    assert torch.equal(on.frames, off.frames) and not on.clip_ground_offsets.any()
    # the switch is part of the cache key: two entries per clip, neither served for the other
    assert off.load_stats.cache_hits == 0 and len(list(tmp_path.rglob("*.pt"))) == 2 * on.num_clips


def test_floor_level_and_stance_foot_pitch_are_reported(robot):
    """inspect's floor_cm / stance_pitch: a clip's floor level as stored, and how its stance feet are pitched
    (ankle pitch left at 0 under bent knees gives heel-up stance feet a robot standing flat cannot follow)."""
    import dataclasses

    from omnixtreme.motion.synthetic import make_clip

    stand = make_clip("stand", robot=robot, duration=2.0)
    ankles = [robot.joint_names.index(f"{s}_ankle_pitch_joint") for s in ("left", "right")]
    joints = stand.joint_pos.copy()
    joints[:, ankles] += 0.25
    tilted = dataclasses.replace(stand, name="tilted", joint_pos=joints)
    lib = MotionLibrary.from_clips([stand, _shifted(stand, 0.04), tilted], robot, ground=True)
    floors = lib.clip_floor_levels.tolist()
    assert abs(floors[0]) < 0.005 and floors[1] == pytest.approx(floors[0] + 0.04, abs=1e-6)
    pitch = lib.clip_stance_foot_pitch.tolist()
    assert abs(pitch[0]) < 3.0 and pitch[1] == pytest.approx(pitch[0], abs=1e-3)
    assert abs(pitch[2] - pitch[0]) == pytest.approx(14.3, abs=0.5)  # 0.25 rad of ankle pitch tilts the sole


def test_inspect_prints_every_clip_with_floor_and_stance_pitch(synthetic_dir, capsys):
    from omnixtreme.motion.inspect import main

    main([str(synthetic_dir), "--no-cache"])
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[-2:] == ["floor_cm", "stance_pitch"]
    rows = {line.split()[0]: line.split() for line in out[1:7]}
    assert sorted(rows) == ["hop", "squat", "stand", "step", "turn", "wave"]
    assert all(abs(float(r[-2])) < 0.5 for r in rows.values())  # the synthetic clips stand on the floor


def test_stance_level_ignores_brief_dips_and_flight():
    """A clip on the floor whose toe dips 3.5 cm in a tenth of its frames stays put (its 2 % sole would lift it
    3.5 cm: dance__gmt_dance_waltz); one standing 2.3 cm in the floor throughout is lifted by 2.3 cm; flight
    frames (a jump) do not raise the level."""
    from omnixtreme.motion.complexity import ComplexityConfig
    from omnixtreme.motion.library import stance_level

    cfg = ComplexityConfig()
    t = torch.arange(200, dtype=torch.float64)
    on_floor = torch.stack([0.001 * torch.sin(t), 0.05 + 0.001 * torch.cos(t)], dim=-1)
    dipping = on_floor.clone()
    dipping[::10, 0] = -0.035
    assert abs(stance_level(dipping, cfg)) < 0.002
    assert stance_level(on_floor - 0.023, cfg) == pytest.approx(-0.023, abs=0.002)
    jumping = on_floor.clone()
    jumping[50:120] += 0.3
    assert abs(stance_level(jumping, cfg)) < 0.002
