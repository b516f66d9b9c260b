"""Benchmark generator: a concealed draw must leave an identifiable trace the 5-ms step resolves; the docs
writer puts every case in the table."""

import pytest

from omnixtreme.mismatch.benchmark import KD_SCHEDULE, _identifiable, write_docs
from omnixtreme.mismatch.effects import make_effect
from omnixtreme.mismatch.plant import Plant, PlantConfig
from omnixtreme.mismatch.simulate import Excitation


@pytest.fixture(scope="module")
def plants():
    plant = Plant()
    return plant, Plant(PlantConfig(physics_dt=plant.cfg.physics_dt / 2, decimation=2 * plant.cfg.decimation))


@pytest.mark.parametrize("name,joint,params,ok", [
    ("kp_scale", "left_elbow_joint", {"scale": 0.6}, True),
    ("torque_limit", "left_wrist_roll_joint", {"tau_max": 30.0}, False),  # far above the demand: no trace
    ("kd_scale", "left_ankle_roll_joint", {"scale": 2.4}, False),  # explicit PD unstable at 5 ms: chatter
])
def test_identifiable_draws(plants, name, joint, params, ok):
    plant, fine = plants
    exc = Excitation(duration_s=8, kd_schedule=KD_SCHEDULE)
    j = plant.robot.joint_names.index(joint)
    effects = [make_effect(name, plant.robot, [j], **params)]
    assert _identifiable(plant, fine, exc, effects, [j], 1, 2e-4) == ok


def test_docs_table_lists_every_case(tmp_path):
    rows = [{"case": i, "concealed": "none", "joints": [], "named": "none", "found_joints": [], "verdict": "none",
             "improvement": 0.0, "runtime_s": 1.0, "redraws": 0} for i in range(3)]
    result = {"command": "cmd", "device": "cpu", "recording_s": 60, "total_wall_s": 3.0,
              "summary": {"effect_named": 1.0}, "per_effect": {}, "cases": rows}
    write_docs(result, tmp_path)
    lines = (tmp_path / "mismatch.md").read_text().splitlines()
    case_rows = [ln for ln in lines if ln.startswith("| ") and ln.split("|")[1].strip().isdigit()]
    assert len(case_rows) == 3 and all(ln.rstrip().endswith("| 0 |") for ln in case_rows)  # redraws column
    assert (tmp_path / "mismatch.json").exists()


def test_floating_docs_of_another_recording_length_get_their_own_files(tmp_path):
    """The standing benchmark's docs (12-s recordings) are not overwritten by a run of another length."""
    from omnixtreme.mismatch.benchmark import write_floating_docs

    for seconds in (12.0, 60.0):
        write_floating_docs({"command": "c", "device": "CPU", "recording_s": seconds, "total_wall_s": 1.0,
                             "summary": {"effect_named": 1.0}, "cases": [], "excitation": "standing"}, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mismatch_floating.json", "mismatch_floating.md",
                                                          "mismatch_floating_60s.json", "mismatch_floating_60s.md"]
    assert "60-s recordings" in (tmp_path / "mismatch_floating_60s.md").read_text()
    assert "kd stepped" not in (tmp_path / "mismatch_floating.md").read_text()
    write_floating_docs({"command": "c", "device": "CPU", "recording_s": 12.0, "total_wall_s": 1.0, "cases": [],
                         "summary": {}, "excitation": "standing", "kd_schedule": [1.0, 0.6, 1.4], "gain_block_s": 2.5},
                        tmp_path)
    assert "kd stepped through (1.0, 0.6, 1.4) in 2.5-s blocks" in (tmp_path / "mismatch_floating.md").read_text()
