"""tools/gpu_results.py renders the GPU runs' own numbers into the docs tables (fake run outputs here)."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SETTINGS = {"window_s": 10.0, "num_rollouts": 10, "dr_preset": "moderate", "obs_noise": True, "actuator": "ideal_pd"}


def _eval(path: Path, mpjpe: float, success: float, exbody2: dict | None = None, se: tuple | None = None) -> None:
    row = {"mpjpe_mm": mpjpe, "dvel_mm_per_frame": 10.0, "dacc_mm_per_frame2": 3.0, "success": success}
    if se:  # evals since the standard errors were added
        row |= {"mpjpe_se_mm": se[0], "success_se": se[1]}
    data = {"settings": SETTINGS, "clips": [{"clip": "walk__a", "duration_s": 12.0, "rollouts": 10, **row}],
            "aggregate": {**row, "median_mpjpe_mm": mpjpe, "clips": 1, "rollouts": 10}}
    if exbody2:
        data["exbody2"] = exbody2
    path.mkdir(parents=True, exist_ok=True)
    (path / "eval.json").write_text(json.dumps(data))


def _run(*args) -> str:
    result = subprocess.run([sys.executable, "tools/gpu_results.py", *map(str, args)], cwd=ROOT, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout


def test_experts_table_uses_the_runs_numbers_and_a_merged_history(tmp_path):
    run = tmp_path / "outputs" / "expert_gpu"
    run.mkdir(parents=True)
    (run / "summary.json").write_text(json.dumps({
        "iterations": 3, "wall_s": 2.0, "max_minutes": 1, "ppo_env_steps_per_s": 123456.0,
        "time_to_mpjpe_s": {"all": {"50": None, "40": None}, "walk__a": {"50": 77.0, "40": None}},
        "final_per_clip_mpjpe_mm": {"walk__a": 48.0}}))
    rows = [{"iteration": 0, "wall_s": 1.0, "mpjpe_mm": 90.0, "episode_length": 20.0, "env_steps_per_s": 1.0},
            {"iteration": 1, "wall_s": 9.0, "mpjpe_mm": 60.0, "episode_length": 30.0, "env_steps_per_s": 1.0,
             "collect_env_steps_per_s": 345678.0, "per_clip_mpjpe_mm": {"walk__a": 60.0}},
            {"iteration": 2, "wall_s": 12.5, "mpjpe_mm": 48.0, "episode_length": 40.0, "env_steps_per_s": 1.0,
             "collect_env_steps_per_s": 345678.0, "per_clip_mpjpe_mm": {"walk__a": 48.0}}]
    (run / "history.json").write_text(json.dumps({"summary": {}, "iterations": rows, "merged_from": "test"}))
    _eval(tmp_path / "outputs" / "eval" / "experts", 47.5, 0.9, se=(1.25, 0.0949))
    md = _run("experts", tmp_path, "--device", "TestGPU", "--out", tmp_path / "docs")
    assert "| walk__a | 47.5 ± 1.2 |" in md and "90.0 ± 9.5 |" in md and "| 77 |" in md
    assert "in 12 s wall-clock" in md  # the merged history's clock, not the resumed call's 2 s
    data = json.loads((tmp_path / "docs" / "experts.json").read_text())
    assert data["training"]["collect_env_steps_per_s_median"] == 345678.0
    assert (tmp_path / "docs" / "experts_curves.png").stat().st_size > 1000


def test_exbody2_table_rows_per_policy(tmp_path):
    out = tmp_path / "outputs"
    exb = {"e_vel_m_per_s": 0.321, "mpkpe_m": 0.055, "mpkpe_upper_m": 0.06, "mpkpe_lower_m": 0.05,
           "e_dof_rad": 0.123, "e_dof_upper_rad": 0.1, "e_dof_lower_rad": 0.15}
    for i, run in enumerate(("teacher_gpu", "student_h10", "student_h0")):
        _eval(out / "eval_exb" / run, 50.0 + i, 0.5, exb)
        (out / run).mkdir(parents=True)
        (out / run / "summary.json").write_text(json.dumps({"iterations": 10 + i}))
    md = _run("exbody2", tmp_path, "--device", "TestGPU", "--out", tmp_path / "docs")
    assert "| teacher (privileged PPO) | 50.0 | 50.0 | 0.321 |" in md
    assert "| student H=0, DAgger | 52.0 |" in md and "| 12 |" in md
    assert "no DAgger" not in md  # runs that did not happen get no row
    assert "## Curation" not in md
    cur = out / "curate_gpu"
    cur.mkdir()
    (cur / "report.json").write_text(json.dumps({"config": {"heldout": "train", "train_iterations": 100,
                                                            "train_num_envs": 4096}}))
    (cur / "report.md").write_text("| none (uncurated) | 26 / 26 | 0.1951 |")
    (cur / "feasibility_vs_complexity.png").write_bytes(b"png")
    md = _run("exbody2", tmp_path, "--device", "TestGPU", "--out", tmp_path / "docs")
    assert "heldout=train train_iterations=100 train_num_envs=4096`)" in md and "| none (uncurated) |" in md
    assert "](exbody2_curation.png)" in md and (tmp_path / "docs" / "exbody2_curation.png").read_bytes() == b"png"


def test_residual_tables_with_sim2sim_and_parity(tmp_path):
    out = tmp_path / "outputs"
    runs = ("distill_flow_gpu", "residual_full", "residual_no_motor", "residual_no_dr", "residual_no_power")
    for i, run in enumerate(runs):
        _eval(out / "eval_res" / run, 90.0 - i, 0.1)
        (out / run).mkdir(parents=True)
        (out / run / "summary.json").write_text(json.dumps({"iterations": 100 + i}))
    _eval(out / "eval_res" / "residual_full_train", 70.0, 0.4)
    _eval(out / "eval" / "distill_flow_gpu", 72.0, 0.45)
    s2s = tmp_path / "sim2sim.json"
    s2s.write_text(json.dumps({
        "command": "python -m omnixtreme.deploy eval x", "actuator": "envelope", "physics_dt": 0.005, "seeds": 3,
        "clips": [{"clip": "walk__a", "mpjpe_mm": 51.5, "success": 1.0,
                   "training_sim": {"mpjpe_mm": 50.9, "success": 2 / 3}}],
        "aggregate": {"mpjpe_mm": 51.5, "success": 1.0},
        "training_sim": {"eval_json": "e.json", "aggregate": {"mpjpe_mm": 50.9, "success": 2 / 3}}}))
    par = tmp_path / "parity.json"
    par.write_text(json.dumps({"max_abs_diff": 5.4e-7, "tolerance": 1e-5, "passed": True, "random": {"batch": 64},
                               "recorded": {"steps": 176, "motion": "clips/jump.csv"}}))
    md = _run("residual", tmp_path, "--device", "TestGPU", "--out", tmp_path / "docs", "--notes", "A note.",
              "--sim2sim", s2s, "--parity", par)
    assert "| + residual (full) | 89.0 |" in md and "| 101 |" in md and "| + residual | 70.0 |" in md
    assert "A note." in md and "| walk__a | 51.5 | 100.0 | 50.9 | 66.7 |" in md
    assert "| **aggregate** | 51.5 | 100.0 | 50.9 | 66.7 |" in md and "5.4e-07" in md and "passed" in md
    data = json.loads((tmp_path / "docs" / "residual.json").read_text())
    assert data["sim2sim"]["seeds"] == 3 and data["parity"]["passed"] and data["notes"] == "A note."


def test_residual_table_of_the_runs_that_happened_and_named_variants(tmp_path):
    out = tmp_path / "outputs"
    for i, run in enumerate(("distill_flow_gpu", "residual_full", "residual_std02")):
        _eval(out / "eval_res" / run, 60.0 - i, 0.3 + 0.1 * i, se=(1.5, 0.05))
        (out / run).mkdir(parents=True)
        (out / run / "summary.json").write_text(json.dumps({"iterations": 200 + i}))
        (out / run / "history.json").write_text(json.dumps({"iterations": [
            {"iteration": 0, "action_std": 0.2, "learning_rate": 1e-5}]}))
    md = _run("residual", tmp_path, "--device", "TestGPU", "--out", tmp_path / "docs")
    assert "| + residual (full) | 59.0 ± 1.5 |" in md and "| + residual variant `std02` | 58.0 ± 1.5 |" in md
    assert "w/o motor" not in md and "Tab. II rows" not in md  # no such runs / no Tab. II eval in this call
    data = json.loads((tmp_path / "docs" / "residual.json").read_text())
    assert data["ablations"][2]["training"] == {"iterations": 202, "wall_s": None, "ppo_env_steps_per_s": None,
                                                "actuator": None, "dr": None, "power_penalty": None,
                                                "action_std": 0.2, "learning_rate": 1e-5}
    assert data["tab2"]["+ residual"] is None


def test_experts_train_command_carries_the_runs_overrides(tmp_path):
    from tools.gpu_results import _train_command

    run = tmp_path / "run"
    (run / ".hydra").mkdir(parents=True)
    assert _train_command(run) is None
    (run / ".hydra" / "overrides.yaml").write_text("- stage=expert\n- rewards.adaptive_std=true\n")
    assert _train_command(run) == "python -m omnixtreme.train stage=expert rewards.adaptive_std=true"


def test_expert_ab_table_with_several_clips_and_evals(tmp_path):
    (tmp_path / "expert_ab_variants.txt").write_text("expert_ab_0: baseline=true\n"
                                                     "expert_ab_1: rewards.adaptive_std=true\n")
    for i, (final, ev) in enumerate([(104.2, 93.9), (99.7, 88.6)]):
        run = tmp_path / "outputs" / f"expert_ab_{i}"
        run.mkdir(parents=True)
        (run / "summary.json").write_text(json.dumps({
            "iterations": 2, "wall_s": 130.0, "ppo_env_steps_per_s": 9e4, "final_mpjpe_mm": final,
            "final_per_clip_mpjpe_mm": {"walk__a": final, "kick__b": final + 1},
            "time_to_mpjpe_s": {"all": {"50": None, "40": None}}}))
        rows = [{"wall_s": w, "mpjpe_mm": m, "episode_length": 20.0} for w, m in ((61.0, 120.0), (125.0, final))]
        (run / "history.json").write_text(json.dumps({"iterations": rows}))
        _eval(run / "eval", ev, 0.5)
    md = _run("expert_ab", tmp_path, "--device", "TestGPU", "--out", tmp_path / "docs", "--notes", "why")
    assert "| expert_ab_1 | `rewards.adaptive_std=true` | 2 |" in md and "| 88.6 | 50.0 |" in md
    assert "| expert_ab_0 | 104.2 / 93.9 | 105.2 |" in md  # per clip: train / eval where the eval has the clip
    data = json.loads((tmp_path / "docs" / "expert_ab.json").read_text())
    assert data["notes"] == "why" and data["runs"][1]["eval"]["aggregate"]["mpjpe_mm"] == 88.6
    assert (tmp_path / "docs" / "expert_ab_curves.png").stat().st_size > 1000
