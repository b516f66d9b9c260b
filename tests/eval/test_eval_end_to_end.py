"""End-to-end evaluation on the CPU: zero-action policy in-process, the CLI on a real tiny expert, bad inputs."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from omnixtreme.eval import METRIC_KEYS, EvalSettings, evaluate, write_report

ROOT = Path(__file__).resolve().parents[2]
SQUAT = "data/motions/synthetic/squat.csv"  # 4 s -> two 2-s windows


def _prepare_motion():
    from omnixtreme.config import resolve_motion_path

    return resolve_motion_path(SQUAT)  # generates the synthetic clips on first use


def eval_cli(*args, env=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "omnixtreme.eval", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=600, env=env)


def test_zero_policy_eval_writes_json_and_markdown(zero_policy, tmp_path):
    settings = EvalSettings(num_rollouts=2, window_s=2.0, dr="moderate", seed=3)
    result = evaluate(zero_policy, _prepare_motion(), settings)
    json_path, md_path = write_report(result, tmp_path)
    data = json.loads(json_path.read_text())
    assert data["settings"]["num_worlds"] == 4 and data["settings"]["window_frames"] == 100
    assert data["settings"]["dr_preset"] == "moderate"
    (row,) = data["clips"]
    assert row["clip"] == "squat" and row["windows"] == 2 and row["rollouts"] == 4
    assert [w["start_s"] for w in row["per_window"]] == [0.0, 2.0]
    assert all({"success_se", "mpjpe_se_mm"} <= set(w) for w in row["per_window"])
    for key in METRIC_KEYS:
        assert key in row and key in data["aggregate"], key
    assert 0 < row["mpjpe_mm"] < 1000 and row["dvel_mm_per_frame"] > 0 and row["dacc_mm_per_frame2"] > 0
    assert 0.0 <= row["success"] <= 1.0
    assert data["aggregate"]["median_mpjpe_mm"] == pytest.approx(row["mpjpe_mm"])
    md = md_path.read_text()
    assert "| squat | 2 | 4 |" in md and "**aggregate**" in md and "MPJPE [mm]" in md


def test_without_terminations_every_rollout_runs_its_window(zero_policy):
    settings = EvalSettings(num_rollouts=2, window_s=2.0, dr="none", obs_noise=False, terminations=False,
                            max_worlds=3, actuator="envelope")  # 4 rollouts in two batches (3 + 1 padded)
    result = evaluate(zero_policy, _prepare_motion(), settings)
    assert result["settings"]["actuator"] == "envelope"  # overridden (the policy's own is ideal_pd)
    (row,) = result["clips"]
    assert row["success"] == 1.0 and result["settings"]["num_worlds"] == 3
    # Every step but the window's last (its post-step state is already the next episode's reset) is counted.
    assert row["alive_steps"] == 4 * (100 - 1)
    assert zero_policy.resets >= 4


def test_cli_on_a_tiny_expert_and_by_class_name(expert_run, tmp_path):
    out = tmp_path / "eval"
    r = eval_cli(f"checkpoint={expert_run}", f"motion={SQUAT}", "num_rollouts=1", "window_s=2", f"out={out}")
    assert r.returncode == 0, r.stderr[-3000:]
    data = json.loads((out / "eval.json").read_text())
    assert data["policy"] == "RslRlExpertPolicy" and data["checkpoint"].endswith("model_0.pt")
    assert data["aggregate"]["rollouts"] == 2 and (out / "eval.md").is_file()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")])}
    out2 = tmp_path / "zero"
    r = eval_cli(f"checkpoint={expert_run}", f"motion={SQUAT}", "policy=zero_policy:ZeroPolicy", "num_rollouts=1",
                 "window_s=2", "terminations=false", f"out={out2}", env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    data = json.loads((out2 / "eval.json").read_text())
    assert data["policy"] == "ZeroPolicy" and data["aggregate"]["success"] == 1.0


def test_cli_on_a_folder_of_experts_each_on_its_own_clip(expert_run, tmp_path):
    """A batched run's experts/ folder: every expert on the clip it was trained on, one merged report; and a
    run folder with motion unset falls back to the run's own clip."""
    sys.path.insert(0, str(ROOT / "tests" / "stages"))
    from experts_factory import make_experts

    make_experts(tmp_path / "experts", clips=("squat", "wave"))
    out = tmp_path / "eval"
    r = eval_cli(f"checkpoint={tmp_path / 'experts'}", "num_rollouts=1", "window_s=2", "dr=none", "actuator=envelope",
                 f"out={out}")
    assert r.returncode == 0, r.stderr[-3000:]
    data = json.loads((out / "eval.json").read_text())
    assert data["settings"]["dr_preset"] == "none" and data["settings"]["actuator"] == "envelope"
    assert [row["clip"] for row in data["clips"]] == ["squat", "wave"] and data["aggregate"]["clips"] == 2
    assert data["aggregate"]["rollouts"] == sum(row["rollouts"] for row in data["clips"])
    r = eval_cli(f"checkpoint={tmp_path / 'experts'}", f"motion={SQUAT}", f"out={tmp_path / 'bad'}")
    assert r.returncode == 2 and "is a folder of experts" in r.stderr, r.stderr[-2000:]
    r = eval_cli(f"checkpoint={expert_run}", "num_rollouts=1", "window_s=2", f"out={tmp_path / 'own'}")
    assert r.returncode == 0, r.stderr[-3000:]
    assert [row["clip"] for row in json.loads((tmp_path / "own" / "eval.json").read_text())["clips"]] == ["squat"]


def test_bad_inputs_get_one_clear_error(expert_run, tmp_path):
    missing = tmp_path / "no_run" / "model_9.pt"
    r = eval_cli(f"checkpoint={missing}", f"motion={SQUAT}", f"out={tmp_path / 'a'}")
    assert r.returncode == 2 and f"checkpoint: '{missing}' does not exist" in r.stderr, r.stderr[-2000:]
    r = eval_cli(f"checkpoint={expert_run}", "motion=nowhere/clip.csv", f"out={tmp_path / 'b'}")
    assert r.returncode == 2 and "motion: 'nowhere/clip.csv' does not exist" in r.stderr, r.stderr[-2000:]
    r = eval_cli(f"checkpoint={expert_run}", f"motion={SQUAT}", "num_rollouts=0", f"out={tmp_path / 'c'}")
    assert r.returncode == 2 and "num_rollouts: must be a positive integer" in r.stderr, r.stderr[-2000:]
    r = eval_cli(f"checkpoint={expert_run}", f"motion={SQUAT}", "ground_motion=2", f"out={tmp_path / 'd'}")
    assert r.returncode == 2 and "ground_motion: must be true or false, got 2" in r.stderr, r.stderr[-2000:]
    for name in ("a", "b", "c", "d"):
        assert not (tmp_path / name / "eval.json").exists()


def test_a_folder_of_experts_is_rolled_out_in_one_env_as_one_by_one():
    """Experts sharing a train config run together (one env, worlds routed to their clip's expert); without
    noise and DR the rollouts are those of evaluating each expert alone on its clip."""
    sys.path.insert(0, str(ROOT / "tests" / "stages"))
    import tempfile

    from experts_factory import make_experts

    from omnixtreme.eval.runner import EvalSettings, ExpertFolderPolicy, evaluate_experts

    folder = Path(tempfile.mkdtemp()) / "experts"
    make_experts(folder, clips=("squat", "wave", "step"))
    settings = EvalSettings(num_rollouts=2, window_s=1.5, dr="none", obs_noise=False)
    assert ExpertFolderPolicy.from_folder(folder) is not None
    together = evaluate_experts(folder, settings)
    alone = evaluate_experts(folder, settings, together=False)
    assert together["settings"]["num_worlds"] == 3 * alone["settings"]["num_worlds"]  # every clip's windows at once
    assert [r["clip"] for r in together["clips"]] == [r["clip"] for r in alone["clips"]] == ["squat", "step", "wave"]
    for a, b in zip(together["clips"], alone["clips"]):
        assert a["rollouts"] == b["rollouts"] and a["success"] == b["success"]
        assert a["mpjpe_mm"] == pytest.approx(b["mpjpe_mm"], rel=1e-3, abs=0.05)
