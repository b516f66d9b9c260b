"""Latency and tracking of the exported graph: fp32 vs dynamic int8, onnxruntime on 1 and 2 threads.

Latency = wall time of one `session.run` at batch 1 (= one control step: FK, observation assembly, encoder
once, 5 Euler steps, residual), after warm-up, on inputs drawn like real ones (unit quaternions). Tracking =
the sim2sim deploy loop (classic MuJoCo, envelope actuator, 200 Hz) on one clip with the same noise seed for
both graphs. Results go to <out> (JSON) and <out>.md; the machine is read from /proc/cpuinfo.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from omnixtreme.export.onnx_io import OnnxPolicy, quantize_int8, read_metadata


def random_inputs(meta: dict, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = {}
    for name, shape in meta["inputs"].items():
        x = rng.standard_normal((1, *shape)).astype(np.float32)
        if name.endswith("quat"):
            x /= np.linalg.norm(x, axis=-1, keepdims=True)
        out[name] = x
    return out


def time_session(path: Path, threads: int, steps: int, warmup: int = 30) -> dict:
    pol = OnnxPolicy(path, threads=threads)
    x = random_inputs(pol.metadata)
    for _ in range(warmup):
        pol.run(**x)
    ts = np.empty(steps)
    for i in range(steps):
        t0 = time.perf_counter()
        pol.run(**x)
        ts[i] = time.perf_counter() - t0
    ms = ts * 1e3
    return {"threads": threads, "steps": steps, "p50_ms": float(np.percentile(ms, 50)),
            "p99_ms": float(np.percentile(ms, 99)), "mean_ms": float(ms.mean()), "max_ms": float(ms.max())}


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def run_bench(policy: str | None = None, checkpoint: str | None = None, motion: str | None = None,
              steps: str | int = 300, rollout_s: str | float = 8.0, out: str = "docs/results/latency.json",
              weights: str | None = None, workdir: str | None = None, note: str | None = None) -> dict:
    from omnixtreme.config import resolve_motion_path
    from omnixtreme.deploy.loop import DeployConfig, run_sim2sim

    work = Path(workdir) if workdir else Path("outputs/latency_bench")
    work.mkdir(parents=True, exist_ok=True)
    if checkpoint is not None:
        from omnixtreme.export import export_checkpoint

        fp32 = export_checkpoint(checkpoint, work / "policy_fp32.onnx")
    else:
        fp32 = Path(policy)
    # the graph variants timed and tracked: fp32 and one int8 copy per quantisation method
    graphs = {"fp32": fp32, "int8": quantize_int8(fp32, work / "policy_int8.onnx"),
              "int8_blockwise": quantize_int8(fp32, work / "policy_int8_blockwise.onnx", method="blockwise")}
    meta = read_metadata(fp32)
    motion = str(resolve_motion_path(motion or "data/motions/synthetic/squat.csv"))
    steps = int(steps)
    max_steps = int(round(float(rollout_s) / float(meta["control_dt"])))

    parity = None
    if checkpoint is not None:  # the shipped weights themselves, before timing anything
        from omnixtreme.export.parity import check_parity

        parity = check_parity(checkpoint, fp32, motion, max_steps=max_steps)
    load_before = os.getloadavg()
    variants = {}
    for name, path in graphs.items():
        lat = [time_session(path, t, steps) for t in (1, 2)]
        track = run_sim2sim(path, motion, threads=2, cfg=DeployConfig(max_steps=max_steps, seed=0))
        variants[name] = {"file": str(path), "size_mib": path.stat().st_size / 2**20, "latency": lat,
                          "tracking": {k: track[k] for k in ("steps", "success", "mpjpe_mm", "frames")},
                          "deploy_loop_latency_ms": track["latency_ms"], "_per_step": track["mpjpe_per_step_mm"]}
    # MPJPE over the ticks both runs lived through (a run that falls earlier is not averaged over less)
    common = min(len(v["_per_step"]) for v in variants.values())
    for v in variants.values():
        per_step = v.pop("_per_step")
        v["tracking"]["mpjpe_common_window_mm"] = float(np.mean(per_step[:common])) if common else None
        v["tracking"]["common_window_steps"] = common
    # the same inputs through every graph: how far each int8 copy moves the action, and its tracking cost
    x = random_inputs(meta, seed=1)
    a32 = OnnxPolicy(fp32, 2).run(**x)["action"]
    m32 = variants["fp32"]["tracking"]["mpjpe_common_window_mm"]
    for name in [n for n in graphs if n != "fp32"]:
        v, m8 = variants[name], variants[name]["tracking"]["mpjpe_common_window_mm"]
        v["action_vs_fp32_max_abs"] = float(np.abs(a32 - OnnxPolicy(graphs[name], 2).run(**x)["action"]).max())
        v["mpjpe_minus_fp32_mm"] = (m8 - m32) if (m8 is not None and m32 is not None) else None
    result = {
        "command": "python -m omnixtreme.export bench " + " ".join(
            f"{k}={v}" for k, v in (("policy", policy), ("checkpoint", checkpoint), ("motion", motion),
                                    ("steps", steps), ("rollout_s", rollout_s), ("out", out)) if v is not None),
        "device": f"{cpu_name()}, {os.cpu_count()} logical cores (shared with other work)",
        "onnxruntime": __import__("onnxruntime").__version__, "source": meta["source"],
        "weights": weights or meta["source"], "flow_params": meta["flow_params"],
        "residual_params": meta.get("residual_params", 0), "motion": motion, "rollout_steps": max_steps,
        "variants": variants, "parity_fp32": parity,
        "int8_vs_fp32_action_max_abs": variants["int8"]["action_vs_fp32_max_abs"],
        "int8_minus_fp32_mpjpe_mm": variants["int8"]["mpjpe_minus_fp32_mm"],
        "goal": {"p99_2threads_ms": 5.0, "int8_mpjpe_within_mm": 1.0},
        "load_average_1m_before_after": [load_before[0], os.getloadavg()[0]], "note": note,
    }
    result["table"] = markdown(result)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text(json.dumps({k: v for k, v in result.items() if k != "table"}, indent=2))
    Path(out).with_suffix(".md").write_text(result["table"])
    return result


def markdown(r: dict) -> str:
    lines = ["# ONNX policy latency and tracking (CPU, onnxruntime)", "",
             f"Command: `{r['command']}`", "",
             f"Device: {r['device']}; onnxruntime {r['onnxruntime']}; 1-min load average before / after the run "
             f"{r['load_average_1m_before_after'][0]:.2f} / {r['load_average_1m_before_after'][1]:.2f} (other "
             "jobs shared the 2 cores: a load near 2 leaves the 2-thread run one free core).", "",
             f"Weights: {r['weights']} (graph: {r['flow_params'] / 1e6:.2f} M flow parameters"
             + (f" + {r['residual_params'] / 1e6:.2f} M residual" if r["residual_params"] else "") + ").", "",
             "Latency: one `session.run` at batch 1 = one control step (torso FK, observation, encoder once, "
             "5 Euler steps). Tracking: sim2sim deploy loop (classic MuJoCo, envelope actuator, 200 Hz) on "
             f"`{Path(r['motion']).name}`, {r['rollout_steps']} steps max, same noise seed.", "",
             "| graph | size [MiB] | 1 thread p50 / p99 [ms] | 2 threads p50 / p99 [ms] | MPJPE [mm] | "
             "MPJPE, common window [mm] | success |",
             "|---|---|---|---|---|---|---|"]
    for name, v in r["variants"].items():
        l1, l2 = v["latency"]
        t = v["tracking"]
        mp = f"{t['mpjpe_mm']:.2f}" if t["mpjpe_mm"] is not None else "n/a"
        mc = f"{t['mpjpe_common_window_mm']:.2f}" if t["mpjpe_common_window_mm"] is not None else "n/a"
        lines.append(f"| {name} | {v['size_mib']:.1f} | {l1['p50_ms']:.2f} / {l1['p99_ms']:.2f} | "
                     f"{l2['p50_ms']:.2f} / {l2['p99_ms']:.2f} | {mp} | {mc} ({t['common_window_steps']} steps) | "
                     f"{t['success']} ({t['steps']} steps) |")
    lines.append("")
    for name, v in r["variants"].items():
        d = v.get("mpjpe_minus_fp32_mm")
        if d is not None:
            lines.append(f"{name} − fp32 MPJPE (common window): {d:+.2f} mm; max |action difference| on one random "
                         f"input: {v['action_vs_fp32_max_abs']:.4f}.")
    lines += ["", "int8: onnxruntime's dynamic quantisation (one scale per weight tensor); int8_blockwise: weight-only "
              "8-bit with one scale per 32 input rows (MatMulNBits, Gemm rewritten as MatMul + Add).",
              f"Goal: p99 ≤ {r['goal']['p99_2threads_ms']} ms on 2 threads; int8 within "
              f"{r['goal']['int8_mpjpe_within_mm']} mm MPJPE of fp32.", ""]
    p = r.get("parity_fp32")
    if p:
        lines += [f"onnxruntime vs torch on these weights (fp32 graph): max |diff| {p['max_abs_diff']:.1e} over all "
                  f"outputs ({p['random']['batch']} random inputs; {p['recorded']['steps']} recorded deploy-loop "
                  f"steps); tolerance {p['tolerance']:g}: {'passed' if p['passed'] else 'FAILED'}.", ""]
    if r.get("note"):
        lines += [f"Note: {r['note']}", ""]
    return "\n".join(lines)


__all__ = ["run_bench", "time_session"]
