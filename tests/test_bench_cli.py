"""`python -m omnixtreme.bench` on the CPU: the JSON's fields, and the env it times is the one asked for."""

import json

from hydra import compose, initialize_config_dir

from omnixtreme import CONFIGS_DIR
from omnixtreme.bench import run


def test_bench_writes_env_sim_and_raw_rates_for_the_groups_asked(tmp_path):
    out = tmp_path / "bench.json"
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base=None):
        cfg = compose("bench", overrides=["num_worlds=[2]", "steps=2", "warmup_steps=1", f"out={out}",
                                          "motion=data/motions/synthetic/squat.csv",
                                          "+observations.groups=[policy,critic]"])
    run(cfg)
    result = json.loads(out.read_text())
    (row,) = result["runs"]
    assert row["num_worlds"] == 2 and row["observation_groups"] == ["policy", "critic"]
    for key in ("env_steps_per_s", "sim_step_env_steps_per_s", "raw_physics_steps_per_s"):
        assert row[key] > 0, key
    assert 0 < row["env_vs_raw"] and result["config"]["steps"] == 2 and result["machine"]["device"] == "cpu"
    assert not out.with_suffix(".json.tmp").exists()
