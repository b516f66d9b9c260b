"""Per-joint effects on a standing robot (floating base): the gantry's torque-space machinery on the floating
one-tick residual names the effect on the right joint with its parameter within 20 %; the clean floating case
(test_floating.py::test_floating_clean_is_none) runs the same per-joint stage and stays "none"."""

import numpy as np
import pytest

from omnixtreme.mismatch.diagnose import diagnose
from omnixtreme.mismatch.effects import make_effect
from omnixtreme.mismatch.floating import FloatingExcitation, hf_noise
from omnixtreme.mismatch.plant import Plant
from omnixtreme.mismatch.simulate import simulate_recording
from omnixtreme.mismatch.torque_space import floating_torque_residual

DURATION = 12.0


@pytest.fixture(scope="module")
def plant():
    return Plant()


@pytest.mark.parametrize("name,joint,params,key", [
    ("coulomb_friction", "left_shoulder_pitch_joint", {"tau_c": 1.0}, "tau_c"),
    ("kp_scale", "left_elbow_joint", {"scale": 1.5}, "scale"),
])
def test_floating_joint_effect_is_named(plant, name, joint, params, key):
    rec = simulate_recording(plant, FloatingExcitation(duration_s=DURATION),
                             [make_effect(name, plant.robot, [joint], **params)], seed=22)
    report = diagnose(plant, rec).report
    assert report["verdict"] == "explained"
    top = report["effects"][0]
    assert top["effect"] == name and top["joints"] == [joint]
    assert top["params"][key][0] == pytest.approx(params[key], rel=0.2)
    lo, hi = top["ci"][key][0]
    assert lo < top["params"][key][0] < hi


def test_floating_torque_map_noise_is_not_underestimated(plant):
    """On a clean standing recording the contact-aware one-tick torque map's chi-square per tick stays below 1.5
    on every joint (its noise std comes from twins, so it errs on the high side: 0.2-1 was seen)."""
    rec = simulate_recording(plant, FloatingExcitation(duration_s=6), [], seed=5)
    var = {g: s ** 2 for g, s in hf_noise(rec).items()}
    res = floating_torque_residual(plant, rec, var=var, every=2)
    chi = np.array([res.chi2(j) for j in range(29)]) / res.valid.sum(0)
    assert res.H.shape[1:] == (29, 35) and np.all(chi < 1.5)


def test_capped_torque_map_probes_its_covered_ticks_only(plant):
    """A torque map linearised at some ticks (a long recording's capped windows) probes only those by default:
    the same values there as an explicit probe of them, zeros at the others (none of which is valid)."""
    rec = simulate_recording(plant, FloatingExcitation(duration_s=3), [], seed=6)
    var = {g: s ** 2 for g, s in hf_noise(rec).items()}
    ticks = np.arange(40, 80)
    res = floating_torque_residual(plant, rec, var=var, every=2, ticks=ticks)
    assert np.array_equal(res.probe_ticks, ticks) and not res.valid[np.setdiff1d(np.arange(len(res.tau)), ticks)].any()
    effect = [make_effect("kp_scale", plant.robot, ["left_knee_joint"], scale=1.3)]
    sig = res.probe(effect)
    assert sig.shape == res.tau.shape and np.abs(sig[ticks]).max() > 0
    np.testing.assert_array_equal(sig[ticks], res.probe(effect, ticks))
    assert not sig[np.setdiff1d(np.arange(len(sig)), ticks)].any()
