"""onnxruntime vs torch on a checkpoint's own weights: random inputs, and the inputs a sim2sim deploy run fed it.

    check_parity("outputs/residual_full", "policy.onnx", motion="clip.csv")  # -> {"random": {...}, "recorded": {...}}

The unit tests check parity on random weights; this checks the graph a user ships. "Recorded" inputs are every
control step's input dict of one deploy loop run (classic MuJoCo plant, the ONNX graph in the loop), replayed
through the torch DeployGraph in one batch. Each entry is the max |ORT - torch| per graph output.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from omnixtreme.export.graph import INPUT_NAMES, OUTPUT_NAMES, DeployGraph
from omnixtreme.export.onnx_io import OnnxPolicy

TOLERANCE = 1e-5
"""Max abs difference the issue asks for between onnxruntime and torch."""


class RecordingPolicy:
    """An OnnxPolicy that keeps a copy of every input dict it is run on (for replay through torch)."""

    def __init__(self, policy: OnnxPolicy):
        self.policy, self.metadata, self.path = policy, policy.metadata, policy.path
        self.inputs: list[dict[str, np.ndarray]] = []

    def run(self, **inputs: np.ndarray) -> dict[str, np.ndarray]:
        self.inputs.append({k: np.array(v, dtype=np.float32, copy=True) for k, v in inputs.items()})
        return self.policy.run(**inputs)

    def stacked(self) -> dict[str, np.ndarray]:
        """All recorded steps as one batch (each step was batch 1)."""
        return {k: np.concatenate([x[k] for x in self.inputs], axis=0) for k in self.inputs[0]}


def max_abs_diff(graph: DeployGraph, policy: OnnxPolicy, inputs: dict[str, np.ndarray]) -> dict[str, float]:
    with torch.no_grad():
        ref = graph(*(torch.from_numpy(np.ascontiguousarray(inputs[n], dtype=np.float32)) for n in INPUT_NAMES))
    out = policy.run(**inputs)
    return {name: float(np.abs(out[name] - r.numpy()).max()) for name, r in zip(OUTPUT_NAMES, ref)}


def random_batch(graph: DeployGraph, n: int, seed: int) -> dict[str, np.ndarray]:
    inputs = graph.example_inputs(n, torch.Generator().manual_seed(seed))
    return {name: x.numpy() for name, x in zip(INPUT_NAMES, inputs)}


def check_parity(checkpoint: str | Path, onnx_path: str | Path, motion: str | Path, max_steps: int = 200,
                 batch: int = 64, seed: int = 0, threads: int = 2) -> dict:
    """Parity of `onnx_path` (exported from `checkpoint`) on `batch` random inputs and on one deploy run."""
    from omnixtreme.deploy.loop import DeployConfig, run_sim2sim
    from omnixtreme.export import build_deploy_graph

    graph, info = build_deploy_graph(checkpoint)
    policy = OnnxPolicy(onnx_path, threads=threads)
    recorder = RecordingPolicy(policy)
    run = run_sim2sim(recorder, motion, threads=threads, cfg=DeployConfig(max_steps=max_steps, seed=seed))
    random = max_abs_diff(graph, policy, random_batch(graph, batch, seed))
    recorded = max_abs_diff(graph, policy, recorder.stacked())
    worst = max(max(random.values()), max(recorded.values()))
    return {"checkpoint": info["source"], "onnx": str(onnx_path), "tolerance": TOLERANCE,
            "random": {"batch": batch, "max_abs_diff": random},
            "recorded": {"steps": len(recorder.inputs), "motion": str(motion), "deploy_success": run["success"],
                         "max_abs_diff": recorded},
            "max_abs_diff": worst, "passed": worst <= TOLERANCE}


__all__ = ["RecordingPolicy", "TOLERANCE", "check_parity", "max_abs_diff"]
