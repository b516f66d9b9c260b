"""Deploy loop / sim2sim on the CPU: a reference-PD controller tracks a clip in the MuJoCo plant (checks the
plant, the IMU and the metrics), the ONNX policy runs with the env's history semantics, the run is saved
in the mismatch tool's recording format, the CLI prints its numbers."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from omnixtreme.deploy import DeployConfig, DeployLoop, MuJoCoBackend, run_sim2sim
from omnixtreme.export import DeployGraph, OnnxPolicy, export_onnx, graph_metadata
from omnixtreme.mismatch.recording import load_recording
from omnixtreme.motion import MotionLibrary
from omnixtreme.policies.flow import FlowConfig, FlowPolicy
from omnixtreme.robot import load_robot

ROOT = Path(__file__).resolve().parents[2]
SQUAT = ROOT / "data" / "motions" / "synthetic" / "squat.csv"


@pytest.fixture(scope="module")
def robot():
    return load_robot()


@pytest.fixture(scope="module")
def motion(robot):
    if not SQUAT.is_file():
        from omnixtreme.motion.synthetic import write_synthetic_folder
        write_synthetic_folder(SQUAT.parent)
    return MotionLibrary.load(SQUAT, robot, "cpu", control_dt=0.02)


@pytest.fixture(scope="module")
def onnx_policy(robot, tmp_path_factory):
    torch.manual_seed(0)
    graph = DeployGraph(FlowPolicy(FlowConfig.tiny()), robot)
    return export_onnx(graph, tmp_path_factory.mktemp("p") / "tiny.onnx", graph_metadata(graph, robot))


class ReferencePD:
    """A 'policy' with the ONNX policy's interface that commands the reference joint angles (q* = q_ref)."""

    def __init__(self, real: OnnxPolicy):
        self.metadata, self.path = real.metadata, real.path
        self.q0, self.scale = np.array(real.metadata["default_joint_pos"]), np.array(real.metadata["action_scale"])
        self.calls = []

    def run(self, **x):
        self.calls.append({k: v.copy() for k, v in x.items()})
        action = ((x["ref_joint_pos"] - self.q0) / self.scale).astype(np.float32)
        p = np.concatenate([x["joint_pos"] - self.q0, x["joint_vel"], x["imu_gyro"], x["last_action"]], -1)
        return {"action": action, "q_target": x["ref_joint_pos"], "p": p.astype(np.float32)}


def test_reference_pd_tracks_the_clip_in_the_mujoco_plant(robot, motion, onnx_policy):
    backend = MuJoCoBackend(robot, "envelope", physics_dt=0.005, control_dt=0.02)
    policy = ReferencePD(OnnxPolicy(onnx_policy))
    loop = DeployLoop(policy, backend, robot, motion, cfg=DeployConfig(max_steps=60))
    loop.reset_plant()
    st = backend.read_state()
    # the IMU quaternion is the pelvis orientation (identity-rotated site) and the gyro its body-frame rate
    assert np.allclose(st.imu_quat, backend.data.qpos[3:7], atol=1e-6)
    assert np.allclose(st.imu_gyro, backend.data.qvel[3:6], atol=1e-6)
    result = loop.run()
    print("reference PD in the MuJoCo plant:", result["mpjpe_mm"], "mm, success", result["success"])
    assert result["success"] and result["steps"] == 60
    assert result["mpjpe_mm"] < 60.0
    # history: zeros at the first tick, then the previous ticks' p frames, oldest first
    calls = policy.calls
    assert not calls[0]["history"].any()
    p0 = np.concatenate([calls[0]["joint_pos"] - policy.q0, calls[0]["joint_vel"], calls[0]["imu_gyro"],
                         calls[0]["last_action"]], -1)
    assert np.allclose(calls[1]["history"][0, -1], p0[0], atol=1e-6) and not calls[1]["history"][0, :-1].any()
    assert np.allclose(calls[2]["history"][0, -2], p0[0], atol=1e-6)
    assert np.allclose(calls[1]["last_action"], ((calls[0]["ref_joint_pos"] - policy.q0) / policy.scale), atol=1e-5)


def test_reference_lookahead_of_the_metadata_picks_the_ref_inputs(robot, motion, onnx_policy):
    """A policy trained with observations.reference_lookahead = 1 gets clip frame i + 1 at tick i."""
    frames = {}
    for lookahead in (0, 1):
        backend = MuJoCoBackend(robot, "envelope", physics_dt=0.005, control_dt=0.02)
        policy = ReferencePD(OnnxPolicy(onnx_policy))
        policy.metadata = {**policy.metadata, "reference_lookahead": lookahead}
        loop = DeployLoop(policy, backend, robot, motion, cfg=DeployConfig(max_steps=5))
        loop.reset_plant()
        loop.run()
        frames[lookahead] = [c["ref_joint_pos"] for c in policy.calls]
    ref = motion.get(torch.zeros(6, dtype=torch.long), torch.arange(6)).joint_pos.numpy()
    for i in range(5):
        assert np.allclose(frames[0][i][0], ref[i]) and np.allclose(frames[1][i][0], ref[i + 1])
    assert not np.allclose(ref[0], ref[1])  # the squat moves between frames: the test can tell them apart


def test_onnx_sim2sim_run_and_recording(robot, motion, onnx_policy, tmp_path):
    rec_path = tmp_path / "run.npz"
    out = run_sim2sim(onnx_policy, SQUAT, robot, cfg=DeployConfig(max_steps=40, stop_on_termination=False),
                      recording=rec_path)
    assert out["steps"] == 40 and out["mpjpe_mm"] > 0 and out["latency_ms"]["p50"] > 0
    rec = load_recording(rec_path, robot.joint_names)
    assert rec.num_ticks == 40 and abs(rec.control_dt - 0.02) < 1e-9 and not rec.fixed_base
    assert rec.get("imu_quat").shape == (40, 4) and rec.get("tau_measured").shape == (40, 29)
    assert np.allclose(rec.kp[0], robot.kp)
    # the untrained policy moves the robot away from the reference (the loop is not a no-op)
    assert np.abs(rec.q_target - rec.q).max() > 1e-3


def test_deploy_cli(motion, onnx_policy, tmp_path):
    res = subprocess.run([sys.executable, "-m", "omnixtreme.deploy", f"policy={onnx_policy}", f"motion={SQUAT}",
                          "max_steps=20", f"out={tmp_path / 's.json'}"], cwd=ROOT, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "sim2sim squat" in res.stdout and "MPJPE" in res.stdout and (tmp_path / "s.json").is_file()
    bad = subprocess.run([sys.executable, "-m", "omnixtreme.deploy", "policy=nothing.onnx", f"motion={SQUAT}"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "policy" in bad.stderr


def test_sim2sim_eval_per_clip_and_seed_beside_training_sim(onnx_policy, tmp_path):
    import json

    from omnixtreme.deploy.evaluate import attach_training_sim, evaluate_sim2sim, write

    result = evaluate_sim2sim(onnx_policy, SQUAT, seeds=2, progress=False)
    (clip,) = result["clips"]
    assert [r["seed"] for r in clip["runs"]] == [0, 1] and all(r["steps"] > 0 for r in clip["runs"])
    assert clip["mpjpe_mm"] == pytest.approx(np.mean([r["mpjpe_mm"] for r in clip["runs"]]))
    assert result["aggregate"]["success"] == clip["success"]
    ev = tmp_path / "eval.json"  # a training-sim eval of the same clip, as omnixtreme.eval writes it
    ev.write_text(json.dumps({"settings": {"dr": "none"}, "clips": [{"clip": "squat", "mpjpe_mm": 12.5,
                                                                       "success": 0.75}],
                              "aggregate": {"mpjpe_mm": 12.5, "median_mpjpe_mm": 12.5, "success": 0.75}}))
    attach_training_sim(result, ev)
    assert clip["training_sim"] == {"mpjpe_mm": 12.5, "success": 0.75}
    out = write(result, tmp_path / "s2s", "cmd")
    md = (out / "sim2sim.md").read_text()
    assert "| squat | " in md and "12.5 | 75.0 |" in md
    assert json.loads((out / "sim2sim.json").read_text())["command"] == "cmd"
    bad = subprocess.run([sys.executable, "-m", "omnixtreme.deploy", "eval", f"policy={onnx_policy}",
                          f"motion={SQUAT}"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "out=" in bad.stderr
