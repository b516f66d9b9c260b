"""Parity of an exported graph against the torch checkpoint it came from: random and deploy-recorded inputs
(the check users run on their own weights; the tests in test_onnx_export.py cover random weights)."""

from pathlib import Path

import pytest
import torch

from omnixtreme.export import DeployGraph, export_onnx, graph_metadata
from omnixtreme.export.__main__ import main as export_main
from omnixtreme.export.parity import check_parity
from omnixtreme.policies.flow import FlowConfig, FlowPolicy
from omnixtreme.policies.student import save_student
from omnixtreme.robot import load_robot

ROOT = Path(__file__).resolve().parents[2]
SQUAT = ROOT / "data" / "motions" / "synthetic" / "squat.csv"


@pytest.fixture(scope="module")
def squat():
    if not SQUAT.is_file():
        from omnixtreme.motion.synthetic import write_synthetic_folder
        write_synthetic_folder(SQUAT.parent)
    return SQUAT


def saved_flow(tmp_path, seed: int):
    torch.manual_seed(seed)
    flow = FlowPolicy(FlowConfig.tiny()).eval()
    flow.normalizer.update(torch.randn(128, flow.cfg.obs_dim) + 0.3)
    ckpt = tmp_path / f"s{seed}" / "student_1.pt"
    ckpt.parent.mkdir()
    save_student(ckpt, flow, iteration=1, train_config={"action_clip": None})
    return flow, ckpt


def test_parity_of_an_export_against_its_checkpoint(tmp_path, squat):
    rb = load_robot()
    flow, ckpt = saved_flow(tmp_path, 0)
    onnx = tmp_path / "p.onnx"
    assert export_main([f"checkpoint={ckpt}", f"out={onnx}"]) == 0
    r = check_parity(ckpt, onnx, SQUAT, max_steps=6, batch=4)
    assert r["passed"] and r["max_abs_diff"] <= 1e-5
    assert r["recorded"]["steps"] >= 1 and set(r["recorded"]["max_abs_diff"]) >= {"action", "q_target", "obs"}
    # a graph exported from other weights must fail against this checkpoint
    other, _ = saved_flow(tmp_path, 1)
    graph = DeployGraph(other, rb).eval()
    wrong = export_onnx(graph, tmp_path / "other.onnx", graph_metadata(graph, rb))
    bad = check_parity(ckpt, wrong, SQUAT, max_steps=6, batch=4)
    assert not bad["passed"] and bad["random"]["max_abs_diff"]["action"] > 1e-3
    assert export_main(["parity", f"checkpoint={ckpt}", f"policy={wrong}", f"motion={SQUAT}", "steps=4"]) == 1
    with pytest.raises(SystemExit):
        export_main(["parity", f"checkpoint={ckpt}"])
    assert export_main(["parity", f"checkpoint={tmp_path / 'none'}", f"policy={wrong}", f"motion={SQUAT}"]) == 2
    assert export_main(["parity", f"checkpoint={ckpt}", f"policy={tmp_path / 'none.onnx'}", f"motion={SQUAT}"]) == 2
