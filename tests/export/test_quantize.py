"""int8 copies of a deploy graph: the Gemm -> MatMul rewrite is exact, and blockwise scales track a layer whose
rows differ in scale better than one scale per tensor does."""

import json

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper, numpy_helper

from omnixtreme.export.onnx_io import gemm_as_matmul, quantize_int8, read_metadata


def _two_gemm_model(w: np.ndarray, b: np.ndarray) -> onnx.ModelProto:
    """y = relu(x W^T + b) W^T + b with ONE shared weight (as the unrolled Euler steps share theirs)."""
    nodes = [helper.make_node("Gemm", ["x", "W", "b"], ["h"], name="g0", transB=1),
             helper.make_node("Relu", ["h"], ["r"]),
             helper.make_node("Gemm", ["r", "W", "b"], ["y"], name="g1", transB=1)]
    n = w.shape[0]
    graph = helper.make_graph(nodes, "two_gemm", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, n])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, n])],
                              [numpy_helper.from_array(w, "W"), numpy_helper.from_array(b, "b")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.metadata_props.add(key="format", value=json.dumps("test"))
    return model


def _run(path_or_model, x: np.ndarray) -> np.ndarray:
    data = path_or_model.SerializeToString() if isinstance(path_or_model, onnx.ModelProto) else str(path_or_model)
    return ort.InferenceSession(data, providers=["CPUExecutionProvider"]).run(None, {"x": x})[0]


@pytest.fixture
def layer():
    rng = np.random.default_rng(0)
    # input rows (columns of W) at scales 0.01 .. 1: one scale for the whole tensor wastes the small rows' bits
    w = (rng.standard_normal((256, 256)) * np.geomspace(0.01, 1.0, 256)[None, :]).astype(np.float32)
    b = rng.standard_normal(256).astype(np.float32) * 0.1
    x = rng.standard_normal((1, 256)).astype(np.float32)
    return w, b, x


def test_gemm_as_matmul_is_exact_and_keeps_one_weight(layer):
    w, b, x = layer
    model = _two_gemm_model(w, b)
    ref = _run(model, x)
    rewritten = gemm_as_matmul(_two_gemm_model(w, b))
    ops = [n.op_type for n in rewritten.graph.node]
    assert "Gemm" not in ops and ops.count("MatMul") == 2 and ops.count("Add") == 2
    assert [i.name for i in rewritten.graph.initializer].count("W__kn") == 1  # transposed once, shared
    np.testing.assert_allclose(_run(rewritten, x), ref, rtol=1e-5, atol=1e-5)


def test_blockwise_int8_beats_one_scale_per_tensor(tmp_path, layer):
    w, b, x = layer
    src = tmp_path / "fp32.onnx"
    onnx.save(_two_gemm_model(w, b), str(src))
    ref = _run(src, x)
    dynamic = quantize_int8(src, tmp_path / "dynamic.onnx")
    blockwise = quantize_int8(src, tmp_path / "blockwise.onnx", method="blockwise")
    assert "MatMulNBits" in {n.op_type for n in onnx.load(str(blockwise)).graph.node}
    err_dynamic = np.abs(_run(dynamic, x) - ref).max()
    err_blockwise = np.abs(_run(blockwise, x) - ref).max()
    assert 0 < err_blockwise < 0.5 * err_dynamic, (err_blockwise, err_dynamic)
    meta = read_metadata(blockwise)  # the graph's metadata survives the quantizer
    assert meta["format"] == "test" and "MatMulNBits" in meta["quantization"]
    with pytest.raises(ValueError, match="quantization method"):
        quantize_int8(src, tmp_path / "x.onnx", method="fp4")
