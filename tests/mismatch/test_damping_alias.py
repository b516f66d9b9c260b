"""A claimed kd_scale / viscous_friction says what it means physically: at a constant recorded kd the two are one
torque (the note converts one into the other), a kd_scale below 1 is no friction, and a stepped kd adds no note."""

from types import SimpleNamespace

import numpy as np

from omnixtreme.mismatch.diagnose import damping_alias_notes

NAMES = ["a_joint", "b_joint"]


def recording(kd):
    return SimpleNamespace(joint_names=NAMES, q=np.zeros((len(kd), 2)), kd=np.asarray(kd, float))


def entry(effect, joints, values):
    key = "scale" if effect == "kd_scale" else "b"
    return {"effect": effect, "joints": joints, "params": {key: values}}


def test_constant_kd_converts_between_the_two():
    rec = recording([[2.0, 4.0]] * 5)
    notes = damping_alias_notes(rec, [entry("kd_scale", ["b_joint"], [1.5]),
                                      entry("viscous_friction", ["a_joint"], [1.0])])
    assert len(notes) == 2
    assert notes[0].startswith("b_joint: kd_scale 1.5") and "viscous_friction b 2 N m s/rad" in notes[0]
    assert notes[1].startswith("a_joint: viscous_friction b 1") and "kd_scale 1.5" in notes[1]


def test_reduced_damping_is_no_friction_and_stepped_kd_is_silent():
    rec = recording([[2.0, 4.0]] * 5)
    (note,) = damping_alias_notes(rec, [entry("kd_scale", ["a_joint"], [0.5])])
    assert "no friction does" in note and "-1 N m s/rad" in note
    stepped = recording([[2.0, 4.0]] * 3 + [[1.0, 4.0]] * 3)
    assert damping_alias_notes(stepped, [entry("kd_scale", ["a_joint"], [1.5])]) == []
    assert damping_alias_notes(rec, [entry("kp_scale", ["a_joint"], [1.5])]) == []
