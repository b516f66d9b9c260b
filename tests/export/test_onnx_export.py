"""ONNX deploy graph: torso FK against MuJoCo, onnxruntime vs torch parity (random and recorded env
observations, tiny and default sizes), the graph's observation = the env's student observation, metadata, CLI."""

import json

import mujoco
import numpy as np
import pytest
import torch

from omnixtreme.export import INPUT_NAMES, DeployGraph, OnnxPolicy, TorsoFK, export_onnx, graph_metadata
from omnixtreme.export.__main__ import main as export_main
from omnixtreme.policies.flow import FlowConfig, FlowPolicy
from omnixtreme.policies.student import save_student
from omnixtreme.robot import load_robot


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def random_flow(cfg: FlowConfig, seed: int = 0) -> FlowPolicy:
    """A flow policy with non-trivial normaliser statistics (so the normaliser is exercised)."""
    torch.manual_seed(seed)
    flow = FlowPolicy(cfg).eval()
    flow.normalizer.update(torch.randn(256, cfg.obs_dim) * 2.0 + 0.5)
    return flow


def feed(inputs) -> dict:
    return {n: v.numpy() for n, v in zip(INPUT_NAMES, inputs)}


def test_torso_fk_matches_mujoco(robot):
    model = robot.compile_model()
    data = mujoco.MjData(model)
    fk = TorsoFK(robot, model)
    assert fk.body_names == ["waist_yaw_link", "waist_roll_link", "torso_link"]
    assert fk.joint_names == ["waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint"]
    rng = np.random.default_rng(0)
    torso, site = model.body(robot.anchor_body).id, model.site(robot.imu_site).id
    imu, qs, want = [], [], []
    for _ in range(32):
        quat = rng.normal(size=4)
        data.qpos[3:7] = quat / np.linalg.norm(quat)
        data.qpos[7:] = rng.uniform(-0.5, 0.5, size=29)  # waist roll/pitch range is +-0.52
        mujoco.mj_kinematics(model, data)
        q_site = np.zeros(4)
        mujoco.mju_mat2Quat(q_site, data.site_xmat[site])  # what the IMU reports
        imu.append(q_site)
        qs.append(data.qpos[7:].copy())
        want.append(data.xquat[torso].copy())
    got = fk(torch.tensor(np.array(imu), dtype=torch.float32), torch.tensor(np.array(qs), dtype=torch.float32))
    want = torch.tensor(np.array(want), dtype=torch.float32)
    sign = torch.sign((got * want).sum(-1, keepdim=True))  # q and -q are one rotation
    err = (got * sign - want).abs().max().item()
    print(f"torso FK vs MuJoCo xquat: max abs diff {err:.2e}")
    assert err < 1e-5
    # the waist joints matter: the torso is not the pelvis
    assert (got * sign - torch.tensor(np.array(imu), dtype=torch.float32)).abs().max() > 0.1


@pytest.mark.parametrize("size", ["tiny", "default"])
def test_onnxruntime_matches_torch_on_random_inputs(robot, tmp_path, size):
    flow = random_flow(FlowConfig.tiny() if size == "tiny" else FlowConfig())
    graph = DeployGraph(flow, robot).eval()
    path = export_onnx(graph, tmp_path / "p.onnx", graph_metadata(graph, robot))
    ort = OnnxPolicy(path, threads=2)
    inputs = graph.example_inputs(8, torch.Generator().manual_seed(1))
    out = ort.run(**feed(inputs))
    with torch.no_grad():
        ref = dict(zip(ort.output_names, graph(*inputs)))
        sampled = flow.sample(ref["obs"], noise=inputs[-1])  # the graph IS the policy's sampler
    diffs = {k: float(np.abs(out[k] - ref[k].numpy()).max()) for k in ref}
    print(size, "onnxruntime vs torch max abs diff:", diffs)
    assert max(diffs.values()) <= 1e-5
    assert torch.allclose(ref["flow_action"], sampled, atol=1e-6)
    assert float(np.abs(out["action"]).max()) > 1e-3  # not a degenerate all-zero policy
    # the noise is an input: another draw gives another action
    other = list(inputs)
    other[-1] = torch.randn(8, 29, generator=torch.Generator().manual_seed(7))
    assert np.abs(ort.run(**feed(other))["action"] - out["action"]).max() > 1e-4


@pytest.mark.slow
def test_parity_on_recorded_env_observations(robot, tmp_path):
    from omnixtreme.envs import TrackingEnvConfig, make_env
    from omnixtreme.motion import MotionLibrary
    from omnixtreme.motion.synthetic import make_clip

    motion = MotionLibrary.from_clips([make_clip("squat", robot, duration=2.0)], robot, "cpu", control_dt=0.02)
    cfg = TrackingEnvConfig(num_envs=2, dr="none", seed=3)
    cfg.observations.noise_enabled = False  # the graph sees clean signals; noise would make them differ
    env = make_env("g1_tracking", cfg, motion=motion, robot=robot)
    flow = random_flow(FlowConfig.tiny(), seed=2)
    graph = DeployGraph(flow, robot).eval()
    ort = OnnxPolicy(export_onnx(graph, tmp_path / "p.onnx", graph_metadata(graph, robot)), threads=1)
    obs = env.get_observations()["student"]
    sl = env.obs_layouts["student"].slices
    g = torch.Generator().manual_seed(5)
    worst_obs = worst_act = 0.0
    for _ in range(6):
        s, sim = env.state, env.sim
        noise = torch.randn(2, 29, generator=g)
        inputs = (sim.joint_pos.clone(), sim.joint_vel.clone(), sim.root_quat.clone(), sim.root_ang_vel_b.clone(),
                  s.action.clone(), s.ref_joint_pos.clone(), s.ref_joint_vel.clone(), s.ref_anchor_quat_w.clone(),
                  obs[:, sl["h"]].reshape(2, 15, 90), noise)
        out = ort.run(**feed(inputs))
        worst_obs = max(worst_obs, float(np.abs(out["obs"] - obs.numpy()).max()))
        with torch.no_grad():
            want = flow.sample(obs, noise=noise)
        worst_act = max(worst_act, float(np.abs(out["action"] - want.numpy()).max()))
        obs = env.step(torch.as_tensor(out["action"]))[0]["student"]
    print(f"recorded env obs: graph obs vs env student obs {worst_obs:.2e}, ORT action vs torch {worst_act:.2e}")
    assert worst_obs <= 1e-5 and worst_act <= 1e-5


def test_metadata_and_cli(robot, tmp_path, capsys):
    flow = random_flow(FlowConfig.tiny())
    ckpt = tmp_path / "student_3.pt"
    save_student(ckpt, flow, iteration=3, train_config={"action_clip": None, "ground_motion": True})
    out = tmp_path / "policy.onnx"
    assert export_main([f"checkpoint={tmp_path}", f"out={out}"]) == 0
    assert "wrote" in capsys.readouterr().out
    ort = OnnxPolicy(out)
    m = ort.metadata
    assert m["joint_names"] == list(robot.joint_names) and np.allclose(m["kp"], robot.kp)
    assert np.allclose(m["kd"], robot.kd) and np.allclose(m["action_scale"], robot.action_scale)
    assert np.allclose(m["default_joint_pos"], robot.q0) and m["control_dt"] == 0.02
    assert m["observation_layout"]["dim"] == 1504 and m["observation_layout"]["slices"]["h"] == [154, 1504]
    assert m["source"].endswith("student_3.pt") and m["has_residual"] is False and m["euler_steps"] == 5
    assert m["ground_motion"] is True and m["reference_lookahead"] == 0  # deploy loads the clips as in training
    assert ort.input_names == list(INPUT_NAMES)
    # the exported q_target follows the metadata's action law
    inputs = DeployGraph(flow, robot).example_inputs(1, torch.Generator().manual_seed(0))
    o = ort.run(**feed(inputs))
    law = np.array(m["default_joint_pos"]) + np.array(m["action_scale"]) * o["action"]
    assert np.abs(o["q_target"] - law).max() < 1e-5
    assert export_main([f"checkpoint={tmp_path / 'nothing'}", f"out={out}"]) == 2
    json.dumps(m)
    # int8=: the quantised copy beside it, its metadata the fp32 graph's plus how it was quantised
    assert export_main([f"checkpoint={tmp_path}", f"out={out}", "int8=blockwise"]) == 0
    q = OnnxPolicy(tmp_path / "policy_int8.onnx")
    assert q.metadata["joint_names"] == m["joint_names"] and "MatMulNBits" in q.metadata["quantization"]
    assert np.abs(q.run(**feed(inputs))["action"] - o["action"]).max() < 0.1
    capsys.readouterr()
    assert export_main([f"checkpoint={tmp_path}", f"out={out}", "int8=fp4"]) == 2
    assert "int8='fp4'" in capsys.readouterr().err


def test_euler_steps_read_no_full_width_head_layer(robot, tmp_path):
    """The exported Euler steps use the folded first layer: no op computes on constants alone at run time
    (the fold's products were folded at export), and the only matrix with the head's 3 x embed input width is
    none (the embedding's block is read once per control step, the action's block is a 29-column constant)."""
    import onnx

    cfg = FlowConfig.tiny()
    path = export_onnx(DeployGraph(random_flow(cfg), robot), tmp_path / "tiny.onnx",
                       graph_metadata(DeployGraph(random_flow(cfg), robot), robot))
    model = onnx.load(str(path))
    constant = {i.name for i in model.graph.initializer}
    constant |= {o for n in model.graph.node if n.op_type == "Constant" for o in n.output}
    on_constants = [n.op_type for n in model.graph.node if n.op_type in ("MatMul", "Gemm", "Add", "Mul", "Sin", "Cos")
                    and all(i in constant for i in n.input if i)]
    assert not on_constants
    widths = {tuple(i.dims) for i in model.graph.initializer if len(i.dims) == 2}
    assert not any(3 * cfg.embed_dim in dims for dims in widths)
    assert (cfg.head_dims[0], cfg.action_dim) in widths or (cfg.action_dim, cfg.head_dims[0]) in widths
