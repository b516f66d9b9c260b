"""Replay-based per-joint fallback on a standing robot: in double stance a knee's torque error is an internal force
between the legs that the one-tick torque map drowns in noise, but the 0.4-s window replay sees it; the fallback
fits the flagged joint's library effects by replay and names a concealed knee kp_scale within 20 %."""

import pytest

from omnixtreme.mismatch.diagnose import diagnose
from omnixtreme.mismatch.effects import make_effect
from omnixtreme.mismatch.floating import FloatingExcitation
from omnixtreme.mismatch.plant import Plant
from omnixtreme.mismatch.simulate import simulate_recording


def test_floating_knee_kp_scale_named_by_replay_fallback():
    plant = Plant()
    rec = simulate_recording(plant, FloatingExcitation(duration_s=8.0),
                             [make_effect("kp_scale", plant.robot, ["left_knee_joint"], scale=0.6)], seed=22)
    report = diagnose(plant, rec).report
    top = report["effects"][0]
    assert top["effect"] == "kp_scale" and top["joints"] == ["left_knee_joint"]
    assert top["params"]["scale"][0] == pytest.approx(0.6, rel=0.2)
    lo, hi = top["ci"]["scale"][0]
    assert lo < top["params"]["scale"][0] < hi and not lo <= 1.0 <= hi
