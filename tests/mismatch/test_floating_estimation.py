"""Floating-base diagnosis ingredients: sensor noise from the recording's high-frequency content (every group,
base orientation included), the foot-consistent base state (a reset that keeps the feet where they are), and a
small pelvis payload named on its body (the one-tick fit used to prefer a tiny torso mass), with a held-out
interval holding the truth and most of the residual above the noise floor removed."""

import numpy as np
import pytest

from omnixtreme.mismatch.diagnose import diagnose
from omnixtreme.mismatch.effects import make_effect
from omnixtreme.mismatch.floating import (FloatingExcitation, FloatingReplayer, foot_consistent_states, hf_noise,
                                          quat_conj, quat_log, quat_mul)
from omnixtreme.mismatch.plant import Plant
from omnixtreme.mismatch.replay import ReplayConfig
from omnixtreme.mismatch.simulate import SensorNoise, simulate_recording

NOISE = dict(q_std=2.6e-4, qd_std=0.013, base_pos_std=3e-4, base_rot_std=2e-3, base_linvel_std=0.014,
             base_angvel_std=0.012)


@pytest.fixture(scope="module")
def plant():
    return Plant()


def test_hf_noise_recovers_every_group(plant):
    rec = simulate_recording(plant, FloatingExcitation(duration_s=8), [], SensorNoise(**NOISE), seed=41)
    est = hf_noise(rec)
    for g, s in est.items():
        assert s == pytest.approx(NOISE[f"{g}_std"], rel=0.15), g


def test_foot_consistent_state_beats_raw_base_pose(plant):
    fp = plant.floating_twin()
    clean, noisy = (simulate_recording(plant, FloatingExcitation(duration_s=6), [], SensorNoise(**n), seed=42)
                    for n in (dict.fromkeys(NOISE, 0.0), NOISE))
    truth = FloatingReplayer(fp, clean, ReplayConfig(0.4))
    raw = FloatingReplayer(fp, noisy, ReplayConfig(0.4))
    est_p, _ = foot_consistent_states(fp, raw.qpos, raw.qvel, noisy.control_dt)

    def rot_err(qpos):
        return np.sqrt(np.mean(quat_log(quat_mul(quat_conj(truth.qpos[:, 3:7]), qpos[:, 3:7]))[:, :2] ** 2))

    assert rot_err(est_p) < 0.6 * rot_err(raw.qpos)  # roll / pitch: what tilts the feet into the floor
    assert np.sqrt(np.mean((est_p[:, 2] - truth.qpos[:, 2]) ** 2)) < 0.7 * NOISE["base_pos_std"]
    # noise-free data is left (almost) as it is
    p0, _ = foot_consistent_states(fp, truth.qpos, truth.qvel, clean.control_dt)
    assert np.abs(p0[:, :3] - truth.qpos[:, :3]).max() < 1e-3
    # the base twist solved at some ticks only: those ticks come out exactly as with all solved, the rest measured
    full_p, full_v = foot_consistent_states(fp, raw.qpos, raw.qvel, noisy.control_dt)
    ticks = np.array([0, 17, 120, len(raw.qpos) - 1])
    some_p, some_v = foot_consistent_states(fp, raw.qpos, raw.qvel, noisy.control_dt, ticks=ticks)
    np.testing.assert_array_equal(some_p, full_p)
    np.testing.assert_array_equal(some_v[ticks], full_v[ticks])
    rest = np.setdiff1d(np.arange(len(raw.qpos)), ticks)
    np.testing.assert_array_equal(some_v[rest], raw.qvel[rest])
    assert not np.array_equal(full_v[rest], raw.qvel[rest])


def test_small_pelvis_payload_is_named_on_its_body(plant):
    truth = 0.7
    rec = simulate_recording(plant, FloatingExcitation(duration_s=12),
                             [make_effect("mass_offset", plant.robot, body="pelvis", delta_kg=truth)],
                             SensorNoise(**NOISE), seed=43)
    diag = diagnose(plant, rec)
    report = diag.report
    assert report["verdict"] == "explained"
    top = report["effects"][0]
    assert top["effect"] == "mass_offset" and top["params"]["body"] == "pelvis" and top["joints"] == []
    assert top["params"]["delta_kg"] == pytest.approx(truth, rel=0.2)
    assert diag.scores["heldout_excess_gain"] >= 0.5
