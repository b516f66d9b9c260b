"""Floating base (robot standing on the floor): recordings carry the base state, a clean case is "none",
concealed ground_friction and mass_offset are named with their parameter within 20 %, bad floating-base
files get one error naming the file; the fixed-base path is untouched by the floating code."""

import numpy as np
import pytest

from omnixtreme.mismatch.diagnose import diagnose
from omnixtreme.mismatch.effects import make_effect
from omnixtreme.mismatch.floating import FloatingExcitation, FloatingReplayer
from omnixtreme.mismatch.plant import Plant
from omnixtreme.mismatch.recording import RecordingError, load_recording, save_recording
from omnixtreme.mismatch.replay import ReplayConfig
from omnixtreme.mismatch.simulate import SensorNoise, simulate_recording

DURATION = 12.0


@pytest.fixture(scope="module")
def plant():
    return Plant()


def test_floating_recording_has_base_state_and_replays_exactly(plant, tmp_path):
    rec = simulate_recording(plant, FloatingExcitation(duration_s=4), [], SensorNoise(0, 0, 0, 0, 0, 0), seed=2)
    assert not rec.fixed_base and rec.get("base_quat").shape == (rec.num_ticks, 4)
    assert np.allclose(np.linalg.norm(rec.get("base_quat"), axis=1), 1.0)
    assert rec.get("base_pos")[:, 2].min() > 0.6  # standing
    back = load_recording(save_recording(rec, tmp_path / "f.npz"), plant.robot.joint_names)
    res = FloatingReplayer(plant.floating_twin(), back, ReplayConfig(0.4)).run()
    assert np.abs(res.res_q).max() < 1e-9  # full-state resets reproduce noise-free data


def test_floating_kd_schedule_steps_the_damping_and_replays_exactly(plant):
    """A standing recording can step kd (as the gantry one): the recording carries the stepped gains, and the
    replay, which reads them per tick, reproduces noise-free data."""
    exc = FloatingExcitation(duration_s=2.0, kd_schedule=(1.0, 0.5), gain_block_s=1.0)
    rec = simulate_recording(plant, exc, [], SensorNoise(0, 0, 0, 0, 0, 0), seed=2)
    half = int(round(1.0 / rec.control_dt))
    assert np.allclose(rec.kd[:half], plant.robot.kd) and np.allclose(rec.kd[half:], 0.5 * plant.robot.kd)
    assert np.allclose(rec.kp, plant.robot.kp)
    res = FloatingReplayer(plant.floating_twin(), rec, ReplayConfig(0.4)).run()
    assert np.abs(res.res_q).max() < 1e-9
    constant = simulate_recording(plant, FloatingExcitation(duration_s=2.0), [], SensorNoise(0, 0, 0, 0, 0, 0), seed=2)
    assert np.allclose(constant.kd, plant.robot.kd) and np.abs(constant.q - rec.q)[half + 5:].max() > 1e-6
    for bad in [FloatingExcitation(kd_schedule=()), FloatingExcitation(kd_schedule=(1.0, -0.5)),
                FloatingExcitation(gain_block_s=0.0)]:
        with pytest.raises(ValueError, match="kd_schedule|gain_block_s"):
            bad.gains(plant, 10)


def test_floating_clean_is_none(plant):
    rec = simulate_recording(plant, FloatingExcitation(duration_s=DURATION), [], seed=21)
    report = diagnose(plant, rec).report
    assert report["verdict"] == "none" and report["effects"] == []


@pytest.mark.parametrize("name,params,key", [
    ("ground_friction", {"mu": 0.2}, "mu"),
    ("mass_offset", {"body": "torso_link", "delta_kg": 2.0}, "delta_kg"),
])
def test_floating_concealed_effect_is_named(plant, name, params, key):
    rec = simulate_recording(plant, FloatingExcitation(duration_s=DURATION), [make_effect(name, plant.robot, **params)],
                             seed=22)
    report = diagnose(plant, rec).report
    assert report["verdict"] == "explained"
    top = report["effects"][0]
    assert top["effect"] == name and top["joints"] == []
    assert top["params"][key] == pytest.approx(params[key], rel=0.2)
    if name == "mass_offset":
        assert top["params"]["body"] == params["body"]
    assert report["fit"]["improvement"] > 0.1


def _floating_arrays(plant):
    rec = simulate_recording(plant, FloatingExcitation(duration_s=1.0), [], seed=3)
    arrays = {"t": rec.t, "joint_names": np.array(rec.joint_names), "q": rec.q, "qd": rec.qd, "q_target": rec.q_target,
              "kp": rec.kp, "kd": rec.kd, "fixed_base": np.array(False)}
    arrays.update(rec.optional)
    return arrays


@pytest.mark.parametrize("mutate,message", [
    (lambda a: a.pop("base_quat"), "base_quat"),
    (lambda a: a["base_quat"].__setitem__(7, a["base_quat"][7] * 1.2), "not a unit quaternion"),
])
def test_bad_floating_files(plant, tmp_path, mutate, message):
    arrays = _floating_arrays(plant)
    mutate(arrays)
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(RecordingError, match=message) as info:
        load_recording(path, plant.robot.joint_names)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_floating_diagnosis_needs_base_velocities(plant, tmp_path):
    arrays = _floating_arrays(plant)
    arrays.pop("base_linvel")
    path = tmp_path / "novel.npz"
    np.savez(path, **arrays)
    rec = load_recording(path, plant.robot.joint_names)
    with pytest.raises(RecordingError, match="base_linvel") as info:
        diagnose(plant, rec)
    assert str(path) in str(info.value)


def test_floating_replay_threads_match_one_thread(plant, monkeypatch):
    """Windows split over threads give the same predictions bit for bit (each window resets its own MjData); an
    effect that is not thread-safe (state kept on the instance) runs on one thread."""
    from omnixtreme.mismatch.benchmark import CoggingTorque

    fp = plant.floating_twin()
    rec = simulate_recording(plant, FloatingExcitation(duration_s=3.0), [], seed=4)
    effects = [make_effect("kd_scale", fp.robot, [3], scale=[0.6]), make_effect("action_delay", fp.robot, [4],
               delay_s=[0.01]), make_effect("mass_offset", fp.robot, body="pelvis", delta_kg=1.0)]
    one = FloatingReplayer(fp, rec, ReplayConfig(0.4, threads=1), estimate=True).run(effects)
    two_rp = FloatingReplayer(fp, rec, ReplayConfig(0.4, threads=2), estimate=True)
    two = two_rp.run(effects)
    assert np.array_equal(one.q_pred, two.q_pred) and np.array_equal(one.qd_pred, two.qd_pred)
    seen = []
    real = fp.simulate_full
    monkeypatch.setattr(fp, "simulate_full", lambda data, *a, **k: seen.append(id(data)) or real(data, *a, **k))
    two_rp.run(effects)
    assert len(set(seen)) == 2
    seen.clear()
    two_rp.run(effects + [CoggingTorque(fp.robot, [5], amplitude=[0.5])])
    assert len(set(seen)) == 1


def test_gain_only_effects_take_the_nominal_path_with_the_same_numbers(plant, monkeypatch):
    """Effects that act on the motor law only through elementwise gains, or not at all, skip the per-substep hooks
    (their gains are applied once per tick) and predict bit for bit what the per-substep law predicts (gain scales
    that do not declare `elementwise_gains` take that law); the mismatch plants compile without sensors."""
    import mujoco

    from omnixtreme.mismatch.effects import KdScale, KpScale

    class SlowKp(KpScale):
        elementwise_gains = False

    class SlowKd(KdScale):
        elementwise_gains = False

    fp = plant.floating_twin()
    for model in (fp.model, plant.model):
        assert model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
    rec = simulate_recording(plant, FloatingExcitation(duration_s=2.0, kd_schedule=(1.0, 0.6), gain_block_s=1.0), [],
                             seed=5)
    rp = FloatingReplayer(fp, rec, ReplayConfig(0.4, threads=1))
    extra = [make_effect("action_delay", fp.robot, [4], delay_s=[0.01]),
             make_effect("mass_offset", fp.robot, body="pelvis", delta_kg=1.0)]
    fast = rp.run([KpScale(fp.robot, [3], scale=[1.3]), KdScale(fp.robot, [3, 5], scale=[0.6, 1.4])] + extra)
    hooks = []
    monkeypatch.setattr(fp, "actuator_torque", lambda *a, real=fp.actuator_torque: hooks.append(1) or real(*a))
    slow = rp.run([SlowKp(fp.robot, [3], scale=[1.3]), SlowKd(fp.robot, [3, 5], scale=[0.6, 1.4])] + extra)
    assert hooks, "gains not declared elementwise must take the per-substep motor law"
    assert np.array_equal(fast.q_pred, slow.q_pred) and np.array_equal(fast.qd_pred, slow.qd_pred)
    nominal = rp.run([])
    assert np.abs(fast.q_pred - nominal.q_pred).max() > 1e-5  # the gains did act


def test_capped_windows_are_spread_and_replay_as_the_full_set(plant):
    """A long recording keeps `max_windows` windows spread evenly (first and last kept), each replayed exactly as
    in the uncapped replayer; the one-tick parts read only the ticks inside them."""
    from omnixtreme.mismatch.floating_diagnose import OneTick, capped_ticks
    from omnixtreme.mismatch.replay import window_starts, window_ticks

    rec = simulate_recording(plant, FloatingExcitation(duration_s=4), [], seed=2)
    fp = plant.floating_twin()
    full = FloatingReplayer(fp, rec, ReplayConfig(0.4))
    capped = FloatingReplayer(fp, rec, ReplayConfig(0.4, max_windows=4))
    assert len(full.starts) == 9 and capped_ticks(full) is None
    assert capped.starts.tolist() == [full.starts[i] for i in (0, 3, 5, 8)]
    assert np.array_equal(window_starts(rec, full.W, 9), full.starts)
    keep = np.searchsorted(full.starts, capped.starts)
    effect = [make_effect("kp_scale", plant.robot, ["left_knee_joint"], scale=0.7)]
    a, b = full.run(effect), capped.run(effect)
    assert np.array_equal(a.q_pred[keep], b.q_pred) and np.array_equal(a.qd_meas[keep], b.qd_meas)
    ticks = capped_ticks(capped)
    assert np.array_equal(ticks, window_ticks(capped.starts, capped.W)) and len(ticks) == 4 * capped.W
    sub, every = OneTick(fp, rec, ticks=ticks), OneTick(fp, rec)
    assert sub.n == len(ticks) and np.array_equal(sub.v0, every.v0[ticks])
    assert np.array_equal(sub.residual(effect, np.arange(3)), (sub.v_meas[:3] - every._pred(effect, None, ticks[:3])[1]
                                                                + sub.bias[:3]) / sub.sigma)


def test_long_floating_recording_is_diagnosed_on_its_capped_windows(plant):
    """With fewer windows allowed than the recording has, the diagnosis reads that many (its note says so) and
    still names a concealed whole-body effect."""
    from omnixtreme.mismatch.diagnose import DiagnoseConfig

    rec = simulate_recording(plant, FloatingExcitation(duration_s=DURATION),
                             [make_effect("mass_offset", plant.robot, body="torso_link", delta_kg=2.0)], seed=22)
    diag = diagnose(plant, rec, DiagnoseConfig(floating_max_windows=16))
    assert any(n.startswith("long recording: 16 of its 29 replay windows") for n in diag.notes)
    top = diag.report["effects"][0]
    assert top["effect"] == "mass_offset" and top["params"]["body"] == "torso_link"
    assert top["params"]["delta_kg"] == pytest.approx(2.0, rel=0.2)
