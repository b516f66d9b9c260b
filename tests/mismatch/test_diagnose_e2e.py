"""End to end on CPU: concealed action_delay and coulomb_friction are named on the right joints with the
right magnitude, a clean control comes back "none"; the CLI writes the report files."""

import json

import numpy as np
import pytest
import torch
import yaml

from omnixtreme.actuators import make_actuator
from omnixtreme.mismatch.__main__ import main
from omnixtreme.mismatch.diagnose import diagnose
from omnixtreme.mismatch.effects import make_effect
from omnixtreme.mismatch.plant import Plant
from omnixtreme.mismatch.recording import save_recording
from omnixtreme.mismatch.simulate import Excitation, simulate_recording

DURATION = 20.0


@pytest.fixture(scope="module")
def plant():
    return Plant()


@pytest.mark.parametrize("name,param,value,joints", [
    ("action_delay", "delay_s", 0.02, ["left_knee_joint", "right_elbow_joint"]),
    ("coulomb_friction", "tau_c", 0.8, ["left_shoulder_pitch_joint"]),
])
def test_concealed_effect_is_named(plant, name, param, value, joints):
    effect = make_effect(name, plant.robot, joints, **{param: value})
    rec = simulate_recording(plant, Excitation(duration_s=DURATION), [effect], seed=7)
    report = diagnose(plant, rec).report
    assert report["verdict"] == "explained"
    top = report["effects"][0]
    assert top["effect"] == name and sorted(top["joints"]) == sorted(joints)
    assert np.allclose(top["params"][param], value, rtol=0.2)
    for est, (lo, hi) in zip(top["params"][param], top["ci"][param]):  # held-out interval: finite, contains truth
        assert lo <= value <= hi and lo < est < hi and hi - lo < 0.5 * value
    assert report["fit"]["improvement"] > 0.5


def test_concealed_torque_limit_is_named_not_a_speed_limit(plant):
    """The saturation family: a torque limit that binds only when the excitation drives the joint hard."""
    j = plant.robot.joint_names.index("right_shoulder_roll_joint")
    exc = Excitation(duration_s=DURATION, amplitude=0.7)
    clean = simulate_recording(plant, exc, [], seed=5)
    demand = np.percentile(np.abs(clean.kp * (clean.q_target - clean.q) - clean.kd * clean.qd)[:, j], 95)
    effect = make_effect("torque_limit", plant.robot, [j], tau_max=0.7 * demand)
    report = diagnose(plant, simulate_recording(plant, exc, [effect], seed=5)).report
    assert report["verdict"] == "explained"
    assert [(e["effect"], e["joints"]) for e in report["effects"]] == [("torque_limit", ["right_shoulder_roll_joint"])]
    assert report["effects"][0]["params"]["tau_max"][0] == pytest.approx(0.7 * demand, rel=0.05)


def test_clean_control_is_none(plant):
    rec = simulate_recording(plant, Excitation(duration_s=DURATION), [], seed=8)
    report = diagnose(plant, rec).report
    assert report["verdict"] == "none" and report["effects"] == []


def test_cli_writes_report_and_identified_actuator(plant, tmp_path):
    effect = make_effect("kp_scale", plant.robot, ["left_elbow_joint"], scale=0.7)
    rec = simulate_recording(plant, Excitation(duration_s=10.0), [effect], seed=9)
    path = save_recording(rec, tmp_path / "rec.npz")
    assert main(["diagnose", f"recording={path}", f"out={tmp_path / 'out'}"]) == 0
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert set(report) == {"baseline", "localization", "effects", "verdict", "fit"}
    assert (tmp_path / "out" / "report.html").exists() and (tmp_path / "out" / "traces.png").exists()
    cfg = yaml.safe_load((tmp_path / "out" / "identified.yaml").read_text())
    act = make_actuator(cfg["name"], plant.robot, 1, **cfg["params"])
    j = plant.robot.joint_names.index("left_elbow_joint")
    assert act.kp[0, j] == pytest.approx(0.7 * plant.robot.kp[j], rel=0.2)


@pytest.mark.parametrize("arg", ["docs=no", "out_of_library=0", "floating_kd_steps=yes"])
def test_benchmark_cli_rejects_a_flag_that_is_not_true_or_false(arg, tmp_path):
    with pytest.raises(SystemExit, match=f"{arg.split('=')[0]}=.*expected true or false"):
        main(["benchmark", f"out={tmp_path}", "cases=0", "controls=0", arg])
    assert not any(tmp_path.iterdir())  # nothing written


def test_identified_actuator_null_equals_ideal_pd(plant):
    robot = plant.robot
    ideal, ident = make_actuator("ideal_pd", robot, 2), make_actuator("identified", robot, 2)
    q, qd, qt = (torch.randn(2, robot.num_joints) for _ in range(3))
    assert torch.allclose(ideal.torque(q, qd, qt), ident.torque(q, qd, qt))
    delayed = make_actuator("identified", robot, 1, delay_s=0.0075)  # 1.5 physics steps
    first, second = torch.zeros(1, robot.num_joints), torch.ones(1, robot.num_joints)
    delayed.torque(q[:1], qd[:1] * 0, first)
    tau = delayed.torque(q[:1], qd[:1] * 0, second)
    expect = delayed.kp * (first - q[:1])  # still the old target one step later
    assert torch.allclose(tau, expect.clamp(-delayed.effort_limit, delayed.effort_limit), atol=1e-5)
