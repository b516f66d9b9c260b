"""tools/distill_bench.py: every precision row of both students is measured and finite on a tiny size."""

import json
import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))

import distill_bench  # noqa: E402


def test_tiny_bench_writes_every_precision(tmp_path):
    out = tmp_path / "bench.json"
    distill_bench.main(["--device", "cpu", "--size", "tiny", "--batch-size", "64", "--steps", "2",
                        "--rollout-batch", "32", "--repeats", "1", "--out", str(out)])
    result = json.loads(out.read_text())
    assert result["command"].endswith(f"--out {out}")
    for kind in ("flow", "mlp"):
        assert result[kind]["parameters"] > 0
        for label in ("fp32", "tf32", "bf16"):
            row = result[kind][label]
            assert row["train_samples_per_s"] > 0 and row["inference_steps_per_s"] > 0
            assert math.isfinite(row["loss_after"])
        assert result[kind]["bf16_train_speedup_vs_fp32"] > 0


def test_non_positive_counts_are_refused_before_anything_is_written(tmp_path):
    out = tmp_path / "bench.json"
    with pytest.raises(SystemExit):
        distill_bench.main(["--device", "cpu", "--size", "tiny", "--repeats", "0", "--out", str(out)])
    assert not out.exists()
