"""Write the deploy graph as ONNX with its metadata, load it back with onnxruntime, quantise it.

Metadata (`metadata_props`, every value a JSON string): format, joint_names, kp, kd, action_scale,
default_joint_pos, control_dt, physics_dt, history_length, action_clip, euler_steps, inputs / outputs (names
and shapes), observation_layout (student p | c | h slices), residual_layout (when a residual is inside),
torso_fk (bodies and joints of the chain), imu_site, anchor_body, source checkpoint, parameter counts,
reference_lookahead and ground_motion (the reference frame and clip grounding the policy was trained with).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from omnixtreme.envs.observations import group_layouts
from omnixtreme.export.graph import INPUT_NAMES, OUTPUT_NAMES, DeployGraph
from omnixtreme.robot import RobotConfig

FORMAT = "omnixtreme.deploy_graph.v1"


def graph_metadata(graph: DeployGraph, robot: RobotConfig, control_dt: float = 0.02, physics_dt: float = 0.005,
                   source: str = "", reference_lookahead: int = 0, ground_motion: bool = False) -> dict[str, object]:
    """Everything a runtime needs besides the weights (values are JSON-serialisable)."""
    from omnixtreme.policies.residual import residual_layout

    K, j = graph.history_length, robot.num_joints
    student = group_layouts(j, len(robot.tracked_bodies), K)["student"]
    shapes = {"joint_pos": [j], "joint_vel": [j], "imu_quat": [4], "imu_gyro": [3], "last_action": [j],
              "ref_joint_pos": [j], "ref_joint_vel": [j], "ref_torso_quat": [4], "history": [K, graph.p_dim],
              "noise": [j]}
    out_shapes = {"action": [j], "q_target": [j], "p": [graph.p_dim], "obs": [student.dim], "torso_quat": [4],
                  "flow_action": [j]}
    meta = {
        "format": FORMAT, "joint_names": list(robot.joint_names), "kp": robot.kp.tolist(), "kd": robot.kd.tolist(),
        "action_scale": robot.action_scale.tolist(), "default_joint_pos": robot.q0.tolist(),
        "control_dt": control_dt, "physics_dt": physics_dt, "history_length": K, "action_clip": graph.action_clip,
        # the ref_* inputs are the clip's frame (current tick + this), as in training (observations.reference_lookahead)
        "reference_lookahead": int(reference_lookahead),
        # the clips' vertical grounding the policy was trained with (MotionConfig.ground): the runtime loads them so
        "ground_motion": bool(ground_motion),
        "euler_steps": graph.steps, "quaternion_order": "wxyz",
        "inputs": {n: shapes[n] for n in INPUT_NAMES}, "outputs": {n: out_shapes[n] for n in OUTPUT_NAMES},
        "observation_layout": {"dim": student.dim, "slices": student.as_dict()},
        "torso_fk": {"bodies": graph.fk.body_names, "joints": graph.fk.joint_names},
        "imu_site": robot.imu_site, "anchor_body": robot.anchor_body, "source": source,
        "flow_params": sum(p.numel() for p in graph.flow.parameters()),
        "has_residual": graph.residual is not None,
    }
    if graph.residual is not None:
        meta["residual_layout"] = residual_layout()
        meta["residual_params"] = sum(p.numel() for p in graph.residual.parameters())
    return meta


@torch.no_grad()
def export_onnx(graph: DeployGraph, out: str | Path, metadata: dict[str, object], opset: int = 17) -> Path:
    """Trace `graph` (batch axis dynamic) into one self-contained .onnx file with `metadata` attached."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    graph = graph.eval()
    example = graph.example_inputs(2, torch.Generator().manual_seed(0))
    axes = {n: {0: "batch"} for n in (*INPUT_NAMES, *OUTPUT_NAMES)}
    # The TorchScript exporter: one pass, no onnxscript rewrite, and it keeps the batch axis symbolic. The
    # fused transformer fast path (aten::_transformer_encoder_layer_fwd) has no ONNX symbol: trace the math.
    fastpath = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)
    try:
        torch.onnx.export(graph, example, str(out), input_names=list(INPUT_NAMES),
                          output_names=list(OUTPUT_NAMES), dynamic_axes=axes, opset_version=opset, dynamo=False,
                          do_constant_folding=True)
    finally:
        torch.backends.mha.set_fastpath_enabled(fastpath)
    save_with_metadata(out, metadata)
    return out


def save_with_metadata(path: str | Path, metadata: dict[str, object]) -> None:
    """Rewrite the graph at `path` with exactly `metadata` (every value stored as a JSON string)."""
    import onnx

    model = onnx.load(str(path))
    del model.metadata_props[:]
    for key, value in metadata.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, json.dumps(value)
    onnx.save(model, str(path))


def metadata_of(model) -> dict[str, object]:
    """The decoded metadata of a loaded ModelProto."""
    return {p.key: json.loads(p.value) for p in model.metadata_props}


def read_metadata(path: str | Path) -> dict[str, object]:
    import onnx

    return metadata_of(onnx.load(str(path), load_external_data=False))


QUANTIZATION = ("dynamic", "blockwise")
"""int8 methods: `dynamic` = onnxruntime's dynamic quantisation (one scale per weight tensor, activations quantised
per call); `blockwise` = weight-only 8-bit with one scale per block of input rows (MatMulNBits)."""


def gemm_as_matmul(model):
    """The model with every Gemm of a constant weight (alpha 1, A not transposed) as MatMul + Add, its weight
    stored K x N once per initializer (unrolled Euler steps share it): MatMulNBits quantises MatMul only."""
    import numpy as np
    from onnx import helper, numpy_helper

    init = {i.name: i for i in model.graph.initializer}
    nodes, made = [], {}
    for n in model.graph.node:
        attrs = {a.name: helper.get_attribute_value(a) for a in n.attribute}
        if (n.op_type != "Gemm" or n.input[1] not in init or attrs.get("alpha", 1.0) != 1.0
                or attrs.get("beta", 1.0) != 1.0 or attrs.get("transA", 0)):
            nodes.append(n)
            continue
        key = (n.input[1], bool(attrs.get("transB", 0)))
        if key not in made:
            made[key] = f"{n.input[1]}__kn" if key[1] else n.input[1]
            if key[1]:
                w = numpy_helper.to_array(init[n.input[1]]).T
                model.graph.initializer.append(numpy_helper.from_array(np.ascontiguousarray(w), made[key]))
        has_bias = len(n.input) > 2 and n.input[2]
        product = f"{n.output[0]}__matmul" if has_bias else n.output[0]
        nodes.append(helper.make_node("MatMul", [n.input[0], made[key]], [product], name=f"{n.name}__matmul"))
        if has_bias:
            nodes.append(helper.make_node("Add", [product, n.input[2]], [n.output[0]], name=f"{n.name}__bias"))
    del model.graph.node[:]
    model.graph.node.extend(nodes)
    # drop the weights only the rewritten Gemms read (their transposed copies replace them)
    used = {i for n in model.graph.node for i in n.input} | {o.name for o in model.graph.output}
    kept = [i for i in model.graph.initializer if i.name in used]
    del model.graph.initializer[:]
    model.graph.initializer.extend(kept)
    return model


def quantize_int8(src: str | Path, dst: str | Path, method: str = "dynamic", block_size: int = 32) -> Path:
    """An int8 copy of a deploy graph by `method` (QUANTIZATION); the metadata is carried over (the quantizers
    drop it) with a `quantization` entry saying which."""
    import onnx

    dst = Path(dst)
    if method == "dynamic":
        from onnxruntime.quantization import QuantType, quantize_dynamic

        quantize_dynamic(str(src), str(dst), weight_type=QuantType.QInt8, op_types_to_quantize=["MatMul", "Gemm"])
        meta = read_metadata(src)
        what = "dynamic int8 (MatMul, Gemm)"
    elif method == "blockwise":
        from onnxruntime.quantization.matmul_nbits_quantizer import MatMulNBitsQuantizer

        src_model = onnx.load(str(src))  # read once: the quantizer's input and the metadata
        meta = metadata_of(src_model)
        # accuracy_level 4: int8 activations in the kernel (the fast path on x86); symmetric blocks
        quantizer = MatMulNBitsQuantizer(gemm_as_matmul(src_model), bits=8, block_size=block_size,
                                         is_symmetric=True, accuracy_level=4)
        quantizer.process()
        quantizer.model.save_model_to_file(str(dst), False)
        what = f"weight-only int8, blocks of {block_size} (MatMulNBits)"
    else:
        raise ValueError(f"quantization method {method!r}: expected one of {QUANTIZATION}")
    save_with_metadata(dst, {**meta, "quantization": what})
    return dst


class OnnxPolicy:
    """onnxruntime session of a deploy graph: `run(**inputs) -> dict of outputs` (numpy float32)."""

    def __init__(self, path: str | Path, threads: int | None = None):
        import onnxruntime as ort

        self.path = Path(path)
        opts = ort.SessionOptions()
        if threads is not None:
            opts.intra_op_num_threads = int(threads)
            opts.inter_op_num_threads = 1
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        self.session = ort.InferenceSession(str(self.path), opts, providers=["CPUExecutionProvider"])
        self.metadata = read_metadata(self.path)
        if self.metadata.get("format") != FORMAT:
            raise ValueError(f"policy: '{self.path}' is not an omnixtreme deploy graph (metadata 'format')")
        self.input_names = [i.name for i in self.session.get_inputs()]
        self.output_names = [o.name for o in self.session.get_outputs()]

    def run(self, **inputs: np.ndarray) -> dict[str, np.ndarray]:
        feed = {n: np.ascontiguousarray(inputs[n], dtype=np.float32) for n in self.input_names}
        return dict(zip(self.output_names, self.session.run(None, feed)))


__all__ = ["FORMAT", "QUANTIZATION", "OnnxPolicy", "export_onnx", "gemm_as_matmul", "graph_metadata", "quantize_int8",
           "read_metadata"]
