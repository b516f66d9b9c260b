"""tools/ppo_update_bench.py on the CPU: the eager update is timed and written to JSON (the graphed variant and
its parameter drift need CUDA), and worlds that do not split over the experts are refused."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))

import ppo_update_bench  # noqa: E402


def test_eager_update_is_timed_into_json(tmp_path):
    out = tmp_path / "ppo_update.json"
    res = ppo_update_bench.main(["--device", "cpu", "--worlds", "16", "--steps", "2", "--experts", "4",
                                 "--warmup", "1", "--updates", "2", "--out", str(out)])
    assert json.loads(out.read_text()) == res
    assert len(res["eager"]["times_s"]) == 2 and res["eager"]["median_s"] > 0 and not res["eager"]["graph_used"]
    assert "graph" not in res and "speedup" not in res and res["config"]["worlds"] == 16


def test_worlds_must_split_over_the_experts(capsys):
    with pytest.raises(SystemExit):
        ppo_update_bench.main(["--device", "cpu", "--worlds", "10", "--experts", "4"])
    assert "--worlds (10) must be divisible by --experts (4)" in capsys.readouterr().err
