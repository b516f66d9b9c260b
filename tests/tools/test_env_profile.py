"""tools/env_profile.py on the CPU: every labelled phase is timed and nested inside the step."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))

import env_profile  # noqa: E402

SYNTHETIC = Path(__file__).resolve().parents[2] / "data" / "motions" / "synthetic"


def test_profile_charges_the_step_to_its_phases():
    if not (SYNTHETIC / "squat.csv").is_file():
        from omnixtreme.motion.synthetic import write_synthetic_folder
        write_synthetic_folder(SYNTHETIC)
    res = env_profile.run("cpu", worlds=4, steps=2, motion=str(SYNTHETIC), overrides=[])
    phases = res["phases_inclusive_us"]
    assert {"env.step", "actuator/sim", "rewards", "observations", "resets"} <= set(phases)
    assert res["step_us"] == phases["env.step"] > 0 and res["per_world_us"] == res["step_us"] / 4
    # the physics substeps are one phase of the step, not more than the step
    assert 0 < phases["actuator/sim"] < phases["env.step"]
    assert res["top_kernels"] and all(k["us_per_step"] >= 0 for k in res["top_kernels"])
