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
