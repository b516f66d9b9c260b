"""DAgger distillation on the CPU: a tiny end-to-end run drives the flow-matching loss down, resumes, the MLP
baseline runs through the same runner, bad configs get one clear error; beta schedule and replay buffer."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from experts_factory import make_experts
from omnixtreme.stages.distill import DistillConfig
from omnixtreme.stages.replay import ReplayBuffer

ROOT = Path(__file__).resolve().parents[2]
TINY = ["stage=distill", "num_envs=4", "stage.size=tiny", "stage.num_steps_per_env=8", "stage.gradient_steps=16",
        "stage.batch_size=64", "stage.learning_rate=3e-3", "stage.beta_decay_iterations=2", "dr=moderate"]


def distill(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "omnixtreme.train", *TINY, *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)


@pytest.fixture(scope="module")
def experts(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("experts")
    make_experts(folder, clips=("squat", "wave"))
    return folder


def test_dagger_drives_the_flow_loss_down_and_resumes(experts, tmp_path):
    first = distill(f"experts={experts}", "stage.max_iterations=4", f"output_root={tmp_path}", "run_name=flow")
    assert first.returncode == 0, first.stderr[-3000:]
    run = tmp_path / "flow"
    summary = json.loads((run / "summary.json").read_text())
    history = json.loads((run / "history.json").read_text())
    losses = [r["loss"] for r in history]
    print("flow-matching loss per DAgger iteration:", [round(x, 3) for x in losses])
    assert summary["student"] == "flow" and summary["num_teachers"] == 2 and summary["iterations"] == 4
    assert summary["loss_last"] < 0.85 * summary["loss_first"], losses
    assert [r["beta"] for r in history] == [1.0, 0.5, 0.0, 0.0]
    assert history[-1]["buffer_size"] == 4 * 8 * 4  # every visited state was labelled and kept
    for key in ("rollout_samples_per_s", "train_samples_per_s", "student_inference_steps_per_s",
                "student_latency_batch1_ms"):
        assert summary["throughput"][key] > 0, key
    print("CPU throughput:", json.dumps(summary["throughput"]))
    assert (run / "student_3.pt").is_file() and list(run.glob("events.out.tfevents.*"))
    # the start sampler's failure weights travel in the checkpoint: poison them; the resumed run must go on from them
    saved = torch.load(run / "student_3.pt", weights_only=False)
    saved["sampler_fail_ema"].fill_(0.777)
    torch.save(saved, run / "student_3.pt")

    second = distill(f"experts={experts}", "stage.max_iterations=5", "resume=true", f"output_root={tmp_path}",
                     "run_name=flow")
    assert second.returncode == 0, second.stderr[-3000:]
    assert "resumed from" in second.stdout and "student_3.pt" in second.stdout
    summary = json.loads((run / "summary.json").read_text())
    history = json.loads((run / "history.json").read_text())
    assert summary["iterations"] == 5 and [r["iteration"] for r in history] == [0, 1, 2, 3, 4]
    assert summary["checkpoint"].endswith("student_4.pt")
    assert bool((torch.load(run / "student_4.pt", weights_only=False)["sampler_fail_ema"] > 0.5).all())
    # the resumed student went on from the trained one, not from scratch
    assert history[4]["loss"] < 0.9 * history[0]["loss"], [r["loss"] for r in history]

    from omnixtreme.policies import StudentPolicy, load_policy

    policy = load_policy(run)  # what `python -m omnixtreme.eval checkpoint=<run>` does
    assert isinstance(policy, StudentPolicy) and policy.iteration == 4
    assert [Path(p).name for p in policy.train_config["motion"]] == ["squat.csv", "wave.csv"]


def test_mlp_baseline_through_the_same_runner(experts, tmp_path):
    # the wall-clock budget (stage.max_minutes) ends the run after its first iteration, with a checkpoint
    result = distill(f"experts={experts}", "stage.student=mlp", "stage.max_iterations=50", "stage.max_minutes=1e-4",
                     f"output_root={tmp_path}", "run_name=mlp")
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((tmp_path / "mlp" / "summary.json").read_text())
    assert summary["student"] == "mlp" and summary["model_cfg"]["hidden_dims"] == [64, 64]
    assert summary["stopped_by_time_budget"] and summary["iterations"] == 1
    saved = torch.load(tmp_path / "mlp" / "student_0.pt", weights_only=False)
    assert saved["kind"] == "mlp" and saved["teachers"] == ["squat", "wave"]


def test_bad_distill_configs_get_one_clear_error(experts, tmp_path):
    (tmp_path / "empty").mkdir()
    for args, message in [
        ([], "experts: give the folder of exported experts"),
        ([f"experts={tmp_path / 'empty'}"], "holds no exported experts"),
        ([f"experts={experts}", "num_envs=1"], "2 experts need at least as many worlds"),
        ([f"experts={experts}", "stage.student=gpt"], "stage.student: 'gpt'"),
        ([f"experts={experts}", "stage.mixed_precision=bf16"], "stage.mixed_precision: must be true or false"),
    ]:
        result = distill(*args, f"output_root={tmp_path}/runs")
        assert result.returncode == 2, (args, result.stderr[-2000:])
        assert message in result.stderr, (args, result.stderr[-2000:])
    assert not any(tmp_path.rglob("*.pt"))


def test_beta_schedule_is_linear_then_flat():
    s = DistillConfig(beta_start=1.0, beta_end=0.2, beta_decay_iterations=4)
    assert [s.beta(i) for i in range(6)] == pytest.approx([1.0, 0.8, 0.6, 0.4, 0.2, 0.2])


def test_replay_buffer_is_a_ring():
    buf = ReplayBuffer(5, 2, 1, "cpu", obs_dtype=torch.float16)
    for k in range(3):  # 3 batches of 2 rows into 5 slots: the oldest row is overwritten
        buf.add(torch.full((2, 2), float(k)) + torch.tensor([[0.0], [0.5]]), torch.full((2, 1), float(k)))
    assert buf.size == 5 and buf.total_added == 6 and buf.ptr == 1
    assert buf.obs[:, 0].tolist() == [2.5, 0.5, 1.0, 1.5, 2.0]
    obs, act = buf.sample(100)
    assert obs.dtype == torch.float32 and set(act[:, 0].tolist()) <= {0.0, 1.0, 2.0}
    assert buf.memory_bytes() == 5 * 2 * 2 + 5 * 1 * 4


def test_policies_must_see_the_reference_frame_they_were_trained_on():
    from types import SimpleNamespace

    from omnixtreme.config import ConfigError
    from omnixtreme.envs.config import reference_lookahead_of
    from omnixtreme.stages.distill_utils import check_lookahead

    assert reference_lookahead_of(None) == 0 and reference_lookahead_of({"observations": {"groups": ["policy"]}}) == 0
    assert reference_lookahead_of({"observations": {"reference_lookahead": 1}}) == 1
    env = SimpleNamespace(cfg=SimpleNamespace(observations=SimpleNamespace(reference_lookahead=0)))
    check_lookahead(env, {"walk": 0, "jump": 0}, "experts")
    with pytest.raises(ConfigError, match=r"experts: trained with observations.reference_lookahead \[1\] \(jump\)"):
        check_lookahead(env, {"walk": 0, "jump": 1}, "experts")


def test_students_inherit_the_clip_grounding_their_teachers_saw():
    from omegaconf import OmegaConf

    from omnixtreme.config import ConfigError
    from omnixtreme.envs.config import ground_motion_of
    from omnixtreme.stages.distill_utils import inherit_grounding

    assert ground_motion_of(None) is False and ground_motion_of({"motion": "a.csv"}) is False  # predates the key
    assert ground_motion_of({"ground_motion": True}) is True
    assert ground_motion_of({"env": {"motion": {"ground": True}}}) is True
    cfg = OmegaConf.create({"ground_motion": True, "seed": 0})
    OmegaConf.set_struct(cfg, True)
    assert inherit_grounding(cfg, {"walk": False, "jump": False}, "experts") is False
    assert cfg.ground_motion is False  # saved with the run: export and deploy read it back
    with pytest.raises(ConfigError, match="experts: mixed clip grounding .*true for jump"):
        inherit_grounding(cfg, {"walk": False, "jump": True}, "experts")


def test_bf16_gradient_steps_run_the_student_in_bf16_and_learn():
    from omnixtreme.policies.flow import FlowConfig
    from omnixtreme.policies.student import build_student
    from omnixtreme.stages.distill_utils import gradient_steps

    torch.manual_seed(0)
    cfg = FlowConfig.tiny(p_dim=6, c_dim=4, history=2, action_dim=3)
    student = build_student("flow", {k: getattr(cfg, k) for k in cfg.__dataclass_fields__})
    buf = ReplayBuffer(512, cfg.obs_dim, 3, "cpu")
    obs = torch.randn(512, cfg.obs_dim)
    buf.add(obs, torch.tanh(obs[:, :3]))  # a learnable teacher
    dtypes = []
    hook = [m for m in student.modules() if isinstance(m, torch.nn.Linear)][-1].register_forward_hook(
        lambda m, i, out: dtypes.append(out.dtype))
    optimizer = torch.optim.AdamW(student.parameters(), lr=3e-3)
    first = gradient_steps(student, optimizer, buf, 10, 128, 1.0, mixed_precision=True) / 10
    for _ in range(8):
        last = gradient_steps(student, optimizer, buf, 10, 128, 1.0, mixed_precision=True) / 10
    hook.remove()
    assert set(dtypes) == {torch.bfloat16}  # the layers ran under autocast
    assert all(p.dtype == torch.float32 for p in student.parameters())
    assert first.dtype == torch.float32 and torch.isfinite(last) and last < 0.7 * first
