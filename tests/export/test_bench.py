"""Latency benchmark on a tiny graph: fp32 and int8 on 1 and 2 threads, tracking of each, JSON + markdown."""

import json

import onnx
import torch

from omnixtreme.export import DeployGraph, export_onnx, graph_metadata
from omnixtreme.export.bench import run_bench
from omnixtreme.policies.flow import FlowConfig, FlowPolicy
from omnixtreme.robot import load_robot


def test_bench_writes_latency_and_tracking(tmp_path):
    robot = load_robot()
    torch.manual_seed(0)
    graph = DeployGraph(FlowPolicy(FlowConfig.tiny()), robot)
    src = export_onnx(graph, tmp_path / "tiny.onnx", graph_metadata(graph, robot))
    out = tmp_path / "latency.json"
    result = run_bench(policy=str(src), steps=20, rollout_s=0.4, out=str(out), weights="tiny untrained",
                       workdir=str(tmp_path / "work"))
    saved = json.loads(out.read_text())
    assert set(saved["variants"]) == {"fp32", "int8", "int8_blockwise"} and saved["weights"] == "tiny untrained"
    for v in saved["variants"].values():
        assert [lat["threads"] for lat in v["latency"]] == [1, 2]
        assert all(0 < lat["p50_ms"] <= lat["p99_ms"] for lat in v["latency"])
        assert v["tracking"]["steps"] >= 1 and v["tracking"]["mpjpe_mm"] > 0
    # the int8 graph really is quantised
    ops = {n.op_type for n in onnx.load(saved["variants"]["int8"]["file"]).graph.node}
    assert ops & {"DynamicQuantizeLinear", "MatMulInteger", "DynamicQuantizeMatMul"}, ops
    blockwise = onnx.load(saved["variants"]["int8_blockwise"]["file"]).graph.node
    assert "MatMulNBits" in {n.op_type for n in blockwise} and "Gemm" not in {n.op_type for n in blockwise}
    for name in ("int8", "int8_blockwise"):
        assert 0 < saved["variants"][name]["action_vs_fp32_max_abs"] < 1.0
    assert "| fp32 |" in out.with_suffix(".md").read_text() and "| int8 |" in result["table"]
