"""ONNX export of the unified policy (flow student, optionally + residual) as one deployable graph.

    graph, info = build_deploy_graph("outputs/distill_x")          # student run / student_<it>.pt / residual_<it>.pt
    export_checkpoint("outputs/distill_x", "policy.onnx")          # -> Path; metadata in the ONNX metadata_props
    OnnxPolicy("policy.onnx", threads=2).run(joint_pos=..., ...)    # onnxruntime, inputs/outputs as in graph.py

CLI: `python -m omnixtreme.export checkpoint=<...> out=policy.onnx` and `python -m omnixtreme.export bench ...`.
"""

from __future__ import annotations

from pathlib import Path

from omnixtreme.export.graph import INPUT_NAMES, OUTPUT_NAMES, DeployGraph
from omnixtreme.export.onnx_io import (QUANTIZATION, OnnxPolicy, export_onnx, gemm_as_matmul, graph_metadata,
                                       quantize_int8, read_metadata)
from omnixtreme.export.torso_fk import TorsoFK


def build_deploy_graph(checkpoint: str | Path, robot=None) -> tuple[DeployGraph, dict]:
    """DeployGraph of a flow-student checkpoint (file or run folder) or a residual checkpoint; info has
    `source` (the resolved file), `kind` ("flow" | "flow+residual") and `train_config`."""
    from omnixtreme.policies.base import PolicyLoadError
    from omnixtreme.policies.student import read_student
    from omnixtreme.robot import load_robot

    robot = robot or load_robot()
    path = Path(checkpoint)
    residual = None
    if _is_residual(path):
        from omnixtreme.policies.residual_checkpoint import read_residual

        flow, residual, saved = read_residual(path)
    else:
        flow, saved = read_student(path)
        if getattr(flow, "kind", None) != "flow":
            raise PolicyLoadError(f"checkpoint: '{saved['path']}' is a '{flow.kind}' student; the deploy graph "
                                  "needs a flow student (or a residual on one)")
    train_config = saved.get("train_config") or {}
    clip = train_config.get("action_clip") if isinstance(train_config, dict) else None
    graph = DeployGraph(flow.cpu(), robot, residual.cpu() if residual is not None else None, action_clip=clip)
    info = {"source": str(saved["path"]), "kind": "flow+residual" if residual is not None else "flow",
            "train_config": train_config}
    return graph.eval(), info


def _is_residual(path: Path) -> bool:
    if path.is_dir():
        return any(path.glob("residual_*.pt"))
    return path.name.startswith("residual_")


def export_checkpoint(checkpoint: str | Path, out: str | Path) -> Path:
    """Build the deploy graph of `checkpoint` and write it as ONNX with its metadata."""
    graph, info = build_deploy_graph(checkpoint)
    from omnixtreme.robot import load_robot

    from omnixtreme.envs.config import ground_motion_of, reference_lookahead_of

    return export_onnx(graph, out, graph_metadata(graph, load_robot(), source=info["source"],
                                                  reference_lookahead=reference_lookahead_of(info["train_config"]),
                                                  ground_motion=ground_motion_of(info["train_config"])))


__all__ = ["DeployGraph", "INPUT_NAMES", "OUTPUT_NAMES", "OnnxPolicy", "TorsoFK", "build_deploy_graph",
           "export_checkpoint", "export_onnx", "gemm_as_matmul", "graph_metadata", "quantize_int8", "read_metadata",
           "QUANTIZATION"]
