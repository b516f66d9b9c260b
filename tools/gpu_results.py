"""docs/results tables from the outputs of tools/gpu_pipeline.sh (unpacked into a folder holding `outputs/`).

    python tools/gpu_results.py experts  <root> --device "<card>" [--out docs/results]
    python tools/gpu_results.py distill  <root> --device "<card>"
    python tools/gpu_results.py residual <root> --device "<card>"
    python tools/gpu_results.py expert_ab <root> --device "<card>"   # reads $OUT/expert_ab_variants.txt too
    python tools/gpu_results.py exbody2  <root> --device "<card>"   # teacher + students phases

Only reads what the runs wrote (history.json, summary.json, eval.json); every number in the tables is one of
those. Each JSON carries the commands that reproduce it (tools/gpu_pipeline.sh phases) and the device.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
from functools import partial
from pathlib import Path

PIPELINE = "OUT=$OUT bash tools/gpu_pipeline.sh {phase}   # after bash .gpuA/stage.sh (README: GPU usage)"
ROW_KEYS = ("mpjpe_mm", "dvel_mm_per_frame", "dacc_mm_per_frame2", "success")
SE_KEYS = ("mpjpe_se_mm", "success_se")  # standard errors over rollouts (omnixtreme.eval.metrics)


def _load(path: Path) -> dict:
    return json.loads(path.read_text())


# _fmt/_pm mirror omnixtreme.eval.runner's cell formatting; kept here so that rendering docs imports no torch
def _fmt(x, digits=1, scale=1.0) -> str:
    return "—" if x is None else f"{scale * x:.{digits}f}"


def _num_envs(run: Path) -> int | None:
    import yaml

    config = run / ".hydra" / "config.yaml"
    return int(yaml.safe_load(config.read_text())["num_envs"]) if config.exists() else None


def _train_command(run: Path) -> str | None:
    """The training command with the overrides the run was launched with (its last call: .hydra/overrides.yaml)."""
    import yaml

    path = run / ".hydra" / "overrides.yaml"
    if not path.exists():
        return None
    return "python -m omnixtreme.train " + " ".join(str(o) for o in yaml.safe_load(path.read_text()))


def _metrics(row: dict) -> dict:
    """The row's metrics, with their standard errors where the eval wrote them (evals since 2026-12-24)."""
    return {k: row.get(k) for k in ROW_KEYS} | {k: row[k] for k in SE_KEYS if row.get(k) is not None}


def _pm(value, se, digits=1, scale=1.0) -> str:
    return _fmt(value, digits, scale) + (f" ± {_fmt(se, digits, scale)}" if se is not None else "")


def _table_row(name: str, m: dict, extra: list[str] = ()) -> str:
    cells = [name, _pm(m["mpjpe_mm"], m.get("mpjpe_se_mm")), _fmt(m["dvel_mm_per_frame"], 2),
             _fmt(m["dacc_mm_per_frame2"], 2), _pm(m["success"], m.get("success_se"), 1, 100.0), *extra]
    return "| " + " | ".join(cells) + " |"


def _settings_line(ev: dict) -> str:
    s = ev["settings"]
    return (f"{s['window_s']:g}-s windows x {s['num_rollouts']} rollouts, DR `{s['dr_preset']}`, obs noise "
            f"{'on' if s['obs_noise'] else 'off'}, actuator `{s['actuator']}` (OmniXtreme App. H)")


def experts(root: Path, device: str, eval_json: Path | None = None, notes: str = "") -> tuple[dict, str]:
    run = root / "outputs" / "expert_gpu"
    summary, history = _load(run / "summary.json"), _load(run / "history.json")
    # a run resumed after a lost call may carry a merged history (rows before the seam from tensorboard)
    wall = history["iterations"][-1]["wall_s"] if history["iterations"] else summary["wall_s"]
    ev = _load(eval_json or root / "outputs" / "eval" / "experts" / "eval.json")
    times = summary["time_to_mpjpe_s"]
    iters = history["iterations"]
    rows = []
    for r in ev["clips"]:
        rows.append({"clip": r["clip"], "category": r["clip"].split("__")[0], "duration_s": r["duration_s"],
                     **_metrics(r), "rollouts": r["rollouts"], "time_to_50mm_s": times[r["clip"]]["50"],
                     "time_to_40mm_s": times[r["clip"]]["40"],
                     "final_train_mpjpe_mm": summary["final_per_clip_mpjpe_mm"][r["clip"]]})
    agg = ev["aggregate"]
    result = {
        "what": "one PPO expert per clip, all trained at once in one process (stage.batched=true: disjoint world "
                "groups, one clip each), then each evaluated on its own clip",
        "device": device,
        "commands": {"pipeline": PIPELINE.format(phase="experts"),
                     "train": _train_command(run) or
                              "python -m omnixtreme.train stage=expert stage.batched=true motion=gpu_clips device=cuda "
                              f"num_envs={_num_envs(run)} stage.max_iterations=100000 "
                              f"stage.max_minutes={summary.get('max_minutes')} "
                              "run_name=expert_gpu",
                     "eval": ev.get("command") or "python -m omnixtreme.eval checkpoint=outputs/expert_gpu/experts "
                                                  "device=cuda"},
        "notes": notes,
        "training": {"num_envs": _num_envs(run), "experts": len(rows),
                     "iterations": summary["iterations"], "wall_s": wall,
                     "history_merged_from": history.get("merged_from"),
                     "stopped_by_time_budget": summary.get("stopped_by_time_budget"),
                     "ppo_env_steps_per_s_median": summary["ppo_env_steps_per_s"],
                     "wall_env_steps_per_s_median": summary.get("wall_env_steps_per_s"),
                     "collect_env_steps_per_s_median": statistics.median(
                         [r["collect_env_steps_per_s"] for r in iters[1:] if "collect_env_steps_per_s" in r]
                         or [r["collect_env_steps_per_s"] for r in iters if "collect_env_steps_per_s" in r]),
                     "time_to_mpjpe_s_all_clips": times["all"]},
        "eval_settings": ev["settings"], "clips": rows,
        "aggregate": {**_metrics(agg), "median_mpjpe_mm": agg["median_mpjpe_mm"], "clips": agg["clips"],
                      "rollouts": agg["rollouts"]},
        "goals": {"median_mpjpe_mm": "<= 40", "success": ">= 0.95", "time_to_40mm_s": "<= 600 per expert",
                  "ppo_env_steps_per_s": ">= 390000 (2.5 x mjlab 1.6's 156k at 8192 envs)"},
    }
    md = [f"# Per-clip PPO experts ({device})", "",
          f"Reproduce: `{result['commands']['pipeline']}` — i.e. `{result['commands']['train']}` then "
          f"`{result['commands']['eval']}`.", "", *([notes, ""] if notes else []),
          f"Training: {len(rows)} experts in one process, {summary['iterations']} PPO iterations in "
          f"{wall:.0f} s wall-clock; PPO throughput (collect + update) median "
          f"{summary['ppo_env_steps_per_s']:,.0f} env steps/s, collection alone "
          f"{result['training']['collect_env_steps_per_s_median']:,.0f}"
          + (f", wall-clock iteration to iteration (logging and checkpoints included) "
             f"{summary['wall_env_steps_per_s']:,.0f}" if summary.get("wall_env_steps_per_s") else "") + ".", "",
          f"Eval: {_settings_line(ev)}; success = episode ends by time-out.", "",
          "| clip | MPJPE [mm] | Δvel [mm/frame] | Δacc [mm/frame²] | success [%] | time to 50 mm [s] | "
          "time to 40 mm [s] |", "|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        md.append(_table_row(r["clip"], r, [_fmt(r["time_to_50mm_s"], 0), _fmt(r["time_to_40mm_s"], 0)]))
    md.append(_table_row(f"**aggregate** (median MPJPE {_fmt(agg['median_mpjpe_mm'])})", agg,
                         [_fmt(times["all"]["50"], 0), _fmt(times["all"]["40"], 0)]))
    md += ["", "Time to X mm: training wall-clock until the training body error (all worlds of that clip, noise "
           "and DR on) stayed at or below X for 3 iterations in a row; — = not reached within the budget.",
           "", "![training curves](experts_curves.png)"]
    result["_plot"] = (history, "expert training (batched)")
    return result, "\n".join(md) + "\n"


def plot_expert_curves(history: dict, out: Path, title: str) -> Path:
    """Per-clip training body error and mean episode length against wall-clock time (one PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    every = history["iterations"]
    rows = [r for r in every if "per_clip_mpjpe_mm" in r]
    t = [r["wall_s"] / 60 for r in rows]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for clip in rows[0]["per_clip_mpjpe_mm"] if rows else ():
        ax1.plot(t, [r["per_clip_mpjpe_mm"][clip] for r in rows], lw=1, label=clip)
    ax1.plot([r["wall_s"] / 60 for r in every], [r["mpjpe_mm"] for r in every], color="k", lw=2, label="all clips")
    for target in (50, 40):
        ax1.axhline(target, color="grey", ls=":", lw=0.8)
    ax1.set(xlabel="wall-clock [min]", ylabel="training body error [mm]", title=title)
    ax1.legend(fontsize=6)
    ax2.plot([r["wall_s"] / 60 for r in every], [r.get("episode_length", float("nan")) for r in every], color="k", lw=1)
    ax2.set(xlabel="wall-clock [min]", ylabel="mean episode length [steps]", title="episode length (all clips)")
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def distill(root: Path, device: str, notes: str = "") -> tuple[dict, str]:
    out = root / "outputs"
    runs = [("from-scratch multi-motion PPO", "ppo_multi_gpu"), ("specialist → unified MLP (DAgger, MSE)",
                                                                 "distill_mlp_gpu"),
            ("flow pretrain (DAgger, flow matching)", "distill_flow_gpu")]
    rows = []
    for label, name in runs:
        ev = _load(out / "eval" / name / "eval.json")
        summary = _load(out / name / "summary.json")
        train = {"iterations": summary.get("iterations"), "wall_s": summary.get("wall_s"),
                 "parameters": summary.get("parameters")}
        if "throughput" in summary:
            train.update(summary["throughput"])
            train["memory"] = summary.get("memory")
        else:
            train["ppo_env_steps_per_s"] = summary.get("ppo_env_steps_per_s")
        rows.append({"method": label, "run": name, **_metrics(ev["aggregate"]),
                     "median_mpjpe_mm": ev["aggregate"]["median_mpjpe_mm"], "training": train,
                     "per_clip": [{"clip": c["clip"], **_metrics(c)} for c in ev["clips"]]})
    experts_ev = out / "eval" / "experts" / "eval.json"
    ev0 = _load(experts_ev) if experts_ev.exists() else None
    result = {"what": "OmniXtreme Tab. II on the expert clips: same env, same eval", "device": device,
              "commands": {"pipeline": PIPELINE.format(phase="distill")},
              "eval_settings": _load(out / "eval" / runs[0][1] / "eval.json")["settings"], "rows": rows,
              "experts_reference": _metrics(ev0["aggregate"]) if ev0 else None,
              "goal": "flow <= MLP <= PPO on MPJPE, the reverse on success (OmniXtreme: 32.65 mm / 97.17 % flow)"}
    result["notes"] = notes
    md = [f"# Distillation: OmniXtreme Tab. II ({device})", "", f"Reproduce: `{result['commands']['pipeline']}` "
          "(trains the three side by side on one GPU, the same wall-clock budget each, then evaluates).", "",
          *([notes, ""] if notes else []),
          f"Eval: {_settings_line(_load(out / 'eval' / runs[0][1] / 'eval.json'))}.", "",
          "| method | MPJPE [mm] | Δvel [mm/frame] | Δacc [mm/frame²] | success [%] | iterations | wall [s] |",
          "|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        md.append(_table_row(r["method"], r, [str(r["training"]["iterations"]), _fmt(r["training"]["wall_s"], 0)]))
    if ev0:
        md.append(_table_row("*(per-clip experts, for reference)*", ev0["aggregate"], ["", ""]))
    md += ["", "Throughput and memory of the DAgger runs (during the side-by-side training):", "",
           "| student | parameters | rollout samples/s | FM/MSE train samples/s | student inference steps/s "
           "(batch) | batch-1 latency [ms] | GPU peak allocated [MB] | replay buffer [GB] |",
           "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        t = r["training"]
        if "train_samples_per_s" not in t:
            continue
        mem = t.get("memory") or {}
        md.append(f"| {r['run']} | {t['parameters']:,} | {t['rollout_samples_per_s']:,.0f} | "
                  f"{t['train_samples_per_s']:,.0f} | {t['student_inference_steps_per_s']:,.0f} "
                  f"({t['student_inference_batch']}) | {t['student_latency_batch1_ms']:.2f} | "
                  f"{_fmt(mem.get('gpu_max_allocated_mb'), 0)} | {_fmt(mem.get('replay_buffer_bytes'), 2, 1e-9)} |")
    return result, "\n".join(md) + "\n"


def residual(root: Path, device: str, notes: str = "", sim2sim: Path | None = None,
             parity: Path | None = None) -> tuple[dict, str]:
    """Tab. IV + Tab. II "+ residual"; with `sim2sim` (a `deploy eval` sim2sim.json of the exported residual) and
    `parity` (an `export parity` JSON) also the deployment rows, run on the CPU from the slim checkpoint."""
    out = root / "outputs"
    ablations = [("flow pretrain (no residual)", "distill_flow_gpu"), ("+ residual (full)", "residual_full"),
                 ("+ residual w/o motor constraints", "residual_no_motor"),
                 ("+ residual w/o aggressive DR", "residual_no_dr"),
                 ("+ residual w/o power penalty", "residual_no_power")]
    # runs that did not happen get no row (e.g. the full residual alone); named variants of the pipeline's
    # RESIDUAL_VARIANTS (outputs/eval_res/residual_<name>) get theirs after the ablations
    known = {name for _, name in ablations} | {"residual_full_train"}
    ablations += [(f"+ residual variant `{p.name.removeprefix('residual_')}`", p.name)
                  for p in sorted((out / "eval_res").glob("residual_*")) if p.name not in known]
    rows = []
    for label, name in ablations:
        ev_path = out / "eval_res" / name / "eval.json"
        if not ev_path.exists():
            continue
        ev = _load(ev_path)
        trained = name != "distill_flow_gpu"  # the base's run folder is the distill stage's
        s, h = out / name / "summary.json", out / name / "history.json"
        train = _load(s) if trained and s.exists() else {}
        last = (_load(h)["iterations"] or [{}])[-1] if trained and h.exists() else {}
        rows.append({"variant": label, "run": name, **_metrics(ev["aggregate"]),
                     "training": {k: train.get(k) for k in ("iterations", "wall_s", "ppo_env_steps_per_s",
                                                            "actuator", "dr", "power_penalty")}
                     | {k: last[k] for k in ("action_std", "learning_rate") if k in last}})
    tab2_path = out / "eval_res" / "residual_full_train" / "eval.json"
    tab2 = _load(tab2_path) if tab2_path.exists() else None
    flow_train = out / "eval" / "distill_flow_gpu" / "eval.json"
    ev_ab = _load(out / "eval_res" / ablations[0][1] / "eval.json")
    result = {"what": "OmniXtreme Tab. IV ablations under the actuation-aware plant, and the Tab. II '+ residual' row",
              "device": device, "commands": {"pipeline": PIPELINE.format(phase="residual")},
              "ablation_eval_settings": ev_ab["settings"], "ablations": rows,
              "tab2": {"flow pretrain": _metrics(_load(flow_train)["aggregate"]) if flow_train.exists() else None,
                       "+ residual": _metrics(tab2["aggregate"]) if tab2 else None,
                       "eval_settings": tab2["settings"] if tab2 else None},
              "goal": "residual improves MPJPE and success over pretrain "
                      "(OmniXtreme: 30.93 mm / 98.54 % vs 32.65 / 97.17)"}
    md = [f"# Residual: OmniXtreme Tab. IV ablations ({device})", "", f"Reproduce: `{result['commands']['pipeline']}`.",
          "", f"Ablation eval (every row): {_settings_line(ev_ab)}.", "",
          "| variant | MPJPE [mm] | Δvel [mm/frame] | Δacc [mm/frame²] | success [%] | iterations |",
          "|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        md.append(_table_row(r["variant"], r, [str(r["training"]["iterations"] or "—")]))
    if tab2:
        md += ["", f"Tab. II rows (each policy's training conditions; {_settings_line(tab2)}):", "",
               "| method | MPJPE [mm] | Δvel [mm/frame] | Δacc [mm/frame²] | success [%] |",
               "|---|---:|---:|---:|---:|"]
        if result["tab2"]["flow pretrain"]:
            md.append(_table_row("flow pretrain", result["tab2"]["flow pretrain"]))
        md.append(_table_row("+ residual", result["tab2"]["+ residual"]))
    result["notes"] = notes
    if notes:
        md[4:4] = [notes, ""]
    if sim2sim is not None:
        s2s = result["sim2sim"] = _load(sim2sim)
        md += ["", f"## Sim2sim of the exported graph (`{s2s['command']}`)", "",
               f"ONNX graph of the full residual on the CPU plant (classic MuJoCo, actuator `{s2s['actuator']}`, "
               f"{1 / s2s['physics_dt']:.0f} Hz physics, no DR, no observation noise), {s2s['seeds']} seeds per clip, "
               "whole clip; beside it the same checkpoint in the training env (MuJoCo-Warp) under the same "
               "conditions" + (f": `{s2s['training_sim']['eval_json']}`" if s2s.get("training_sim") else "") + ".", "",
               "| clip | sim2sim MPJPE [mm] | sim2sim success [%] | training sim MPJPE [mm] "
               "| training sim success [%] |",
               "|---|---:|---:|---:|---:|"]
        for c in s2s["clips"] + [{"clip": "**aggregate**", **s2s["aggregate"],
                                  "training_sim": (s2s.get("training_sim") or {}).get("aggregate")}]:
            t = c.get("training_sim") or {}
            md.append(f"| {Path(c['clip']).stem if c['clip'][0] != '*' else c['clip']} | {_fmt(c['mpjpe_mm'])} | "
                      f"{_fmt(c['success'], 1, 100.0)} | {_fmt(t.get('mpjpe_mm'))} | "
                      f"{_fmt(t.get('success'), 1, 100.0)} |")
    if parity is not None:
        par = result["parity"] = _load(parity)
        md += ["", f"ONNX parity on these weights (`python -m omnixtreme.export parity`): max |onnxruntime − torch| "
               f"{par['max_abs_diff']:.1e} over all outputs ({par['random']['batch']} random inputs, "
               f"{par['recorded']['steps']} recorded deploy-loop steps on `{Path(par['recorded']['motion']).name}`); "
               f"tolerance {par['tolerance']:g}: {'passed' if par['passed'] else 'FAILED'}."]
    return result, "\n".join(md) + "\n"


EXB_KEYS = ("e_vel_m_per_s", "mpkpe_m", "mpkpe_upper_m", "mpkpe_lower_m", "e_dof_rad", "e_dof_upper_rad",
            "e_dof_lower_rad")


def exbody2(root: Path, device: str, notes: str = "") -> tuple[dict, str]:
    """ExBody2 evidence: teacher vs students (DAgger or not, history H), curation scores, CVAE quality."""
    out = root / "outputs"
    runs = [("teacher (privileged PPO)", "teacher_gpu"), ("student H=10, DAgger", "student_h10"),
            ("student H=10, no DAgger (BC)", "student_h10_bc"), ("student H=0, DAgger", "student_h0"),
            ("student H=25, DAgger", "student_h25")]
    rows = []
    for label, name in runs:
        ev_path = out / "eval_exb" / name / "eval.json"
        if not ev_path.exists():
            continue
        ev = _load(ev_path)
        summary = _load(out / name / "summary.json") if (out / name / "summary.json").exists() else {}
        exb = ev.get("exbody2") or {}
        rows.append({"policy": label, "run": name, **_metrics(ev["aggregate"]),
                     **{k: exb.get(k) for k in EXB_KEYS},
                     "training": {k: summary.get(k) for k in ("iterations", "wall_s", "ppo_env_steps_per_s",
                                                              "history_length", "dagger", "loss_last")}})
    result = {"what": "ExBody2 on the same stack: teacher vs students, curation of shared_motions, CVAE synthesis",
              "device": device, "notes": notes,
              "commands": {"teacher": PIPELINE.format(phase="teacher"), "students": PIPELINE.format(phase="students")},
              "policies": rows}
    md = [f"# ExBody2 ({device})", "", f"Reproduce: `{result['commands']['teacher']}`, then "
          f"`{result['commands']['students']}`.", "", *([notes, ""] if notes else [])]
    if rows:
        ev0 = _load(out / "eval_exb" / rows[0]["run"] / "eval.json")
        md += [f"Eval: {_settings_line(ev0)}; ExBody2 metrics: E_vel root velocity error, MPKPE keypoints in the "
               "root frame, E_dof joint angles (upper / lower body).", "",
               "| policy | MPJPE [mm] | success [%] | E_vel [m/s] | MPKPE [m] (upper / lower) | E_dof [rad] "
               "(upper / lower) | iterations |", "|---|---:|---:|---:|---:|---:|---:|"]
        for r in rows:
            md.append(f"| {r['policy']} | {_fmt(r['mpjpe_mm'])} | {_fmt(r['success'], 1, 100.0)} | "
                      f"{_fmt(r['e_vel_m_per_s'], 3)} | {_fmt(r['mpkpe_m'], 3)} ({_fmt(r['mpkpe_upper_m'], 3)} / "
                      f"{_fmt(r['mpkpe_lower_m'], 3)}) | {_fmt(r['e_dof_rad'], 3)} ({_fmt(r['e_dof_upper_rad'], 3)} / "
                      f"{_fmt(r['e_dof_lower_rad'], 3)}) | {r['training']['iterations'] or '—'} |")
    curate = out / "curate_gpu" / "report.json"
    if curate.exists():
        result["curation"] = _load(curate)
        cfg = result["curation"]["config"]
        how = "heldout=none" if cfg["heldout"] == "none" else (
            f"heldout=train train_iterations={cfg['train_iterations']} train_num_envs={cfg['train_num_envs']}")
        md += ["", "## Curation (`python -m omnixtreme.curate motions=shared_motions policy=outputs/teacher_gpu "
               f"{how}`)", ""]
        if (out / "curate_gpu" / "feasibility_vs_complexity.png").exists():
            result["_copy"] = {out / "curate_gpu" / "feasibility_vs_complexity.png": "exbody2_curation.png"}
            md += ["![feasibility vs complexity](exbody2_curation.png)", ""]
        md += [(out / "curate_gpu" / "report.md").read_text().strip()]
    synth = out / "synth_gpu" / "report.json"
    if synth.exists():
        result["synthesis"] = _load(synth)
        md += ["", "## CVAE motion synthesis (`python -m omnixtreme.synth motions=shared_motions`)", "",
               (out / "synth_gpu" / "report.md").read_text().strip() if (out / "synth_gpu" / "report.md").exists()
               else "```\n" + json.dumps(result["synthesis"], indent=1)[:3000] + "\n```"]
    return result, "\n".join(md) + "\n"


def plot_ab_curves(root: Path, runs: dict, out: Path) -> Path:
    """Training body error and mean episode length against each run's own wall-clock (one curve per run)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for name, overrides in runs.items():
        it = _load(root / "outputs" / name / "history.json")["iterations"]
        t = [r["wall_s"] / 60 for r in it]
        ax1.plot(t, [r["mpjpe_mm"] for r in it], lw=1, label=f"{name}: {overrides}")
        ax2.plot(t, [r["episode_length"] for r in it], lw=1)
    for target in (50, 40):
        ax1.axhline(target, color="grey", ls=":", lw=0.8)
    ax1.set(xlabel="wall-clock [min]", ylabel="training body error [mm]", title="expert A/B")
    ax1.legend(fontsize=6)
    ax2.set(xlabel="wall-clock [min]", ylabel="mean episode length [steps]")
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def expert_ab(root: Path, device: str, notes: str = "") -> tuple[dict, str]:
    """Experts trained side by side on one GPU, one run per override set (gpu_pipeline.sh expert_ab): a single clip
    or several (batched) per run; with EVAL=1 each run's App. H eval."""
    variants = {}
    for line in (root / "expert_ab_variants.txt").read_text().splitlines():
        name, _, overrides = line.partition(": ")
        variants[name.strip()] = overrides.strip()
    rows = []
    for name, overrides in variants.items():
        run = root / "outputs" / name
        summary, history = _load(run / "summary.json"), _load(run / "history.json")
        it = history["iterations"]
        at = lambda minutes: next((r["mpjpe_mm"] for r in it if r["wall_s"] >= 60 * minutes), None)  # noqa: E731
        row = {"run": name, "overrides": overrides, "clips": list(summary["final_per_clip_mpjpe_mm"]),
               "iterations": summary["iterations"],
               "wall_s": summary["wall_s"], "ppo_env_steps_per_s": summary["ppo_env_steps_per_s"],
               "train_mpjpe_mm_at_1min": at(1), "train_mpjpe_mm_at_2min": at(2),
               "final_train_mpjpe_mm": summary["final_mpjpe_mm"],
               "final_train_mpjpe_mm_per_clip": summary["final_per_clip_mpjpe_mm"],
               "min_episode_length": min(r["episode_length"] for r in it),
               "final_episode_length": it[-1]["episode_length"],
               "time_to_50mm_s": summary["time_to_mpjpe_s"]["all"]["50"],
               "time_to_40mm_s": summary["time_to_mpjpe_s"]["all"]["40"]}
        if (run / "eval" / "eval.json").exists():
            ev = _load(run / "eval" / "eval.json")
            row["eval"] = {"aggregate": {**_metrics(ev["aggregate"]),
                                         "median_mpjpe_mm": ev["aggregate"]["median_mpjpe_mm"]},
                           "clips": {c["clip"]: _metrics(c) for c in ev["clips"]}, "settings": ev["settings"]}
        rows.append(row)
    has_eval = any("eval" in r for r in rows)
    result = {"what": "PPO experts trained concurrently on one GPU (equal wall-clock), one run per override set; "
                      "training body error = all worlds of the run's clips, noise and DR on",
              "device": device, "commands": {"pipeline": PIPELINE.format(phase="expert_ab")}, "notes": notes,
              "runs": rows}
    md = [f"# Expert A/B ({device})", "", f"Reproduce: `{result['commands']['pipeline']}`. {result['what']}.", "",
          *([notes, ""] if notes else []),
          "| run | overrides | iterations | PPO env steps/s | train err @1 min [mm] | @2 min | final [mm] | "
          "min / final episode length | time to 50 / 40 mm [s] |"
          + (" eval MPJPE [mm] | eval success [%] |" if has_eval else ""),
          "|---|---|---:|---:|---:|---:|---:|---:|---:|" + ("---:|---:|" if has_eval else "")]
    for r in rows:
        ev = r.get("eval", {}).get("aggregate")
        md.append(f"| {r['run']} | `{r['overrides']}` | {r['iterations']} | {r['ppo_env_steps_per_s']:,.0f} | "
                  f"{_fmt(r['train_mpjpe_mm_at_1min'])} | {_fmt(r['train_mpjpe_mm_at_2min'])} | "
                  f"{_fmt(r['final_train_mpjpe_mm'])} | "
                  f"{r['min_episode_length']:.1f} / {r['final_episode_length']:.1f} | "
                  f"{_fmt(r['time_to_50mm_s'], 0)} / {_fmt(r['time_to_40mm_s'], 0)} |"
                  + (f" {_fmt(ev and ev['mpjpe_mm'])} | {_fmt(ev and ev['success'], 1, 100.0)} |" if has_eval else ""))
    clips = rows[0]["clips"] if rows else []
    if len(clips) > 1:
        md += ["", "Per clip, final training body error [mm]" + (" / eval MPJPE [mm]" if has_eval else "") + ":", "",
               "| run | " + " | ".join(clips) + " |", "|---|" + "---:|" * len(clips)]
        for r in rows:
            cells = []
            for c in clips:
                e = r.get("eval", {}).get("clips", {}).get(c)
                cells.append(_fmt(r["final_train_mpjpe_mm_per_clip"].get(c))
                             + (f" / {_fmt(e['mpjpe_mm'])}" if e else ""))
            md.append(f"| {r['run']} | " + " | ".join(cells) + " |")
    result["_ab_plot"] = (root, variants)
    md += ["", "![A/B curves](expert_ab_curves.png)"]
    return result, "\n".join(md) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("phase", choices=("experts", "distill", "residual", "expert_ab", "exbody2"))
    parser.add_argument("root", type=Path, help="folder holding the unpacked outputs/")
    parser.add_argument("--device", required=True, help="the card the runs used, e.g. 'NVIDIA H200'")
    parser.add_argument("--out", type=Path, default=Path("docs/results"))
    parser.add_argument("--eval-json", type=Path, help="experts: an eval.json to use instead of the run's own")
    parser.add_argument("--eval-command", help="experts: the command that wrote --eval-json")
    parser.add_argument("--notes", default="", help="a paragraph for the markdown and the JSON")
    parser.add_argument("--sim2sim", type=Path, help="residual: a `deploy eval` sim2sim.json of the exported policy")
    parser.add_argument("--parity", type=Path, help="residual: an `export parity` JSON of the exported policy")
    args = parser.parse_args()
    if args.phase == "experts":
        if args.eval_json and args.eval_command:
            data = _load(args.eval_json)
            data["command"] = args.eval_command
            args.eval_json.write_text(json.dumps(data, indent=2) + "\n")
        result, md = experts(args.root, args.device, args.eval_json, args.notes)
    else:
        result, md = ({"distill": partial(distill, notes=args.notes),
                       "residual": partial(residual, notes=args.notes, sim2sim=args.sim2sim, parity=args.parity),
                       "expert_ab": partial(expert_ab, notes=args.notes),
                       "exbody2": partial(exbody2, notes=args.notes)}[args.phase]
                      (args.root, args.device))
    args.out.mkdir(parents=True, exist_ok=True)
    for src, name in result.pop("_copy", {}).items():  # figures the run wrote itself
        shutil.copyfile(src, args.out / name)
    if "_ab_plot" in result:
        plot_ab_curves(*result.pop("_ab_plot"), args.out / "expert_ab_curves.png")
    if "_plot" in result:
        history, title = result.pop("_plot")
        plot_expert_curves(history, args.out / f"{args.phase}_curves.png", title)
    (args.out / f"{args.phase}.json").write_text(json.dumps(result, indent=2) + "\n")
    (args.out / f"{args.phase}.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
