"""Residual stage on the CPU: a tiny end-to-end run (frozen tiny flow base, critic warm-up with a frozen
actor, then PPO), its self-contained checkpoint loads as a policy and exports to ONNX with onnxruntime
parity, the knee power penalty by hand, the ablation switches."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from omnixtreme.policies.flow import FlowConfig, FlowPolicy
from omnixtreme.policies.residual import RESIDUAL_OBS_DIM, ResidualActor, ResidualConfig, residual_layout
from omnixtreme.policies.student import save_student

ROOT = Path(__file__).resolve().parents[2]
TINY = ["stage=residual", "num_envs=4", "stage.size=tiny", "stage.num_steps_per_env=8", "stage.max_iterations=2",
        "stage.critic_warmup_iterations=1", "motion=data/motions/synthetic/squat.csv"]


def tiny_base(folder: Path) -> Path:
    torch.manual_seed(0)
    flow = FlowPolicy(FlowConfig.tiny())
    flow.normalizer.update(torch.randn(128, flow.cfg.obs_dim))
    folder.mkdir(parents=True, exist_ok=True)
    save_student(folder / "student_0.pt", flow, iteration=0, train_config={})
    return folder


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("residual")
    base = tiny_base(tmp / "base")
    res = subprocess.run([sys.executable, "-m", "omnixtreme.train", *TINY, f"base={base}", f"output_root={tmp}",
                          "run_name=res"], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    return tmp / "res"


def test_end_to_end_run_warmup_then_ppo(run):
    s = json.loads((run / "summary.json").read_text())
    print("residual summary:", json.dumps({k: s[k] for k in ("actuator", "dr", "termination_scale", "power_penalty",
                                                              "actor_change_warmup", "actor_change_ppo")}))
    assert s["iterations"] == 2 and s["critic_warmup_iterations"] == 1
    assert s["actuator"] == "envelope" and s["dr"] == "aggressive" and s["termination_scale"] == 1.5
    assert s["power_penalty"] is True and s["actor_hidden_dims"] == [32, 32]
    assert s["actor_change_warmup"] == 0.0  # the critic warm-up never touched the actor
    assert s["actor_change_ppo"] > 0.0  # PPO did
    assert (run / "residual_1.pt").is_file() and (run / "model_1.pt").is_file()


def test_resume_goes_on_with_the_checkpoint_and_its_curve(run, tmp_path):
    import shutil

    resumed = tmp_path / "res"
    shutil.copytree(run, resumed)
    # the start sampler's failure weights come back on resume: poison them, and no bin can end at a fresh start's 0
    state = torch.load(resumed / "sampler_state.pt")
    assert state["iteration"] == 1 and state["fail_ema"].numel() > 1
    state["fail_ema"].fill_(0.777)
    torch.save(state, resumed / "sampler_state.pt")
    base = run.parent / "base"
    args = [a for a in TINY if not a.startswith("stage.max_iterations=")]
    res = subprocess.run([sys.executable, "-m", "omnixtreme.train", *args, "stage.max_iterations=4", "resume=true",
                          f"base={base}", f"output_root={tmp_path}", "run_name=res"],
                         cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "resumed from" in res.stdout
    s = json.loads((resumed / "summary.json").read_text())
    assert s["iterations"] == 4 and (resumed / "residual_3.pt").is_file()
    assert s["actor_change_warmup"] == 0.0 and s["actor_change_ppo"] > 0.0  # warm-up is not repeated
    rows = json.loads((resumed / "history.json").read_text())["iterations"]
    first = json.loads((run / "history.json").read_text())["iterations"]
    assert rows[:len(first)] == first and [r["iteration"] for r in rows[len(first):]] == [2, 3]
    assert rows[-1]["wall_s"] > first[-1]["wall_s"]  # one clock across the two calls
    state = torch.load(resumed / "sampler_state.pt")
    assert state["iteration"] == 3 and bool((state["fail_ema"] > 0.5).all())  # decayed from 0.777, not restarted


def test_checkpoint_loads_and_exports_with_parity(run, tmp_path):
    from omnixtreme.export import OnnxPolicy, build_deploy_graph, export_checkpoint
    from omnixtreme.policies import ResidualPolicy, load_policy

    policy = load_policy(run)
    assert isinstance(policy, ResidualPolicy)
    onnx_path = export_checkpoint(run, tmp_path / "res.onnx")
    ort = OnnxPolicy(onnx_path)
    assert ort.metadata["has_residual"] and ort.metadata["residual_layout"] == residual_layout()
    graph, info = build_deploy_graph(run)
    assert info["kind"] == "flow+residual"
    inputs = graph.example_inputs(6, torch.Generator().manual_seed(2))
    out = ort.run(**{n: v.numpy() for n, v in zip(ort.input_names, inputs)})
    with torch.no_grad():
        want = policy.act_with_noise(torch.as_tensor(out["obs"]), noise=inputs[-1])
        flow_only = policy.base.sample(torch.as_tensor(out["obs"]), noise=inputs[-1])
    diff = float(np.abs(out["action"] - want.numpy()).max())
    print(f"residual ONNX vs torch ResidualPolicy: max abs diff {diff:.2e}")
    assert diff <= 1e-5
    # the residual is in the graph and starts small next to the base's action
    res = np.abs(out["action"] - flow_only.numpy())
    assert res.max() > 0 and res.mean() < 0.1 * np.abs(flow_only.numpy()).mean()


def test_residual_actor_shape_and_zero_output_init():
    actor = ResidualActor(ResidualConfig())
    dims = [m.out_features for m in actor.net if isinstance(m, torch.nn.Linear)]
    assert RESIDUAL_OBS_DIM == 183 and actor.net[0].in_features == 183 and dims == [1024, 512, 256, 128, 64, 29]
    assert actor(torch.randn(16, 183)).abs().max() < 0.05
    layout = residual_layout()
    assert layout["ref_joint_pos"] == [0, 29] and layout["anchor_ori_error"] == [58, 64]
    assert layout["base_ang_vel"] == [64, 67] and layout["flow_action"] == [154, 183]


def test_knee_power_penalty_by_hand():
    from types import SimpleNamespace

    from omnixtreme.stages.residual_env import KneePowerPenalty

    term = KneePowerPenalty(num_envs=2, dt=0.02, device="cpu")
    with pytest.raises(RuntimeError):
        term(SimpleNamespace(joint_vel=torch.zeros(2, 29)))
    tau, qd = torch.zeros(2, 29), torch.zeros(2, 29)
    knees = torch.tensor([3, 9])
    tau[0, 3], qd[0, 3] = 50.0, -10.0   # -tau*qd = 500 W back into the motor: (500 - 150) / 500 = 0.7
    tau[0, 9], qd[0, 9] = 10.0, -10.0   # 100 W: below the threshold
    tau[1, 3], qd[1, 3] = 50.0, 10.0    # motoring: never penalised
    tau[1, 0], qd[1, 0] = 100.0, -10.0  # not a knee
    term.bind(tau, knees)
    got = term(SimpleNamespace(joint_vel=qd))
    assert torch.allclose(got, torch.tensor([0.49, 0.0]))


def test_ablation_switches():
    from omegaconf import OmegaConf

    from omnixtreme import CONFIGS_DIR
    from omnixtreme.stages.residual import residual_env_config

    # the composed train config, built without Hydra's global state (other tests register config schemas)
    common = {"robot": "unitree_g1", "motion": "data/motions/synthetic/squat.csv", "device": "cpu", "num_envs": 4,
              "seed": 0, "actuator": {"name": "ideal_pd", "params": {}}, "dr": {"preset": "moderate"}}
    stage = OmegaConf.load(CONFIGS_DIR / "stage" / "residual.yaml")
    on = OmegaConf.merge(common, stage, {"base": "x"})
    off = OmegaConf.merge(on, {"stage": {"motor_constraints": False, "aggressive_dr": False, "power_penalty": False}})
    a, b = residual_env_config(on), residual_env_config(off)
    assert a["actuator"]["name"] == "envelope" and a["dr"] == "aggressive"
    assert a["rewards"]["extra"]["knee_power"]["weight"] == -10.0 and a["terminations"]["scale"] == 1.5
    assert b["actuator"]["name"] == "ideal_pd" and b["dr"]["preset"] == "moderate"
    assert "knee_power" not in b["rewards"]["extra"] and b["terminations"]["scale"] == 1.5
