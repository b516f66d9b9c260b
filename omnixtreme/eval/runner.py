"""Evaluation of any policy on a set of clips (OmniXtreme App. H), and the JSON / markdown report.

Every clip is cut into windows of `window_s`; every window gets `num_rollouts` rollouts. All rollouts run as
parallel worlds of one tracking env (up to `max_worlds` at a time), each pinned to its (clip, window start)
with `TrackingEnv.reset_to`; the env's episode length is the window, so a rollout that reaches the window end
(or the clip end) times out = success, one that trips a termination fails. Training noise and DR are on by
default (the run's DR preset). Metric definitions: `omnixtreme.eval.metrics`.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from omnixtreme.eval.metrics import (
    MetricAccumulator, aggregate, finite_difference, heading_alignment, mean_body_error, rotate_bodies, summarize,
    window_starts,
)


@dataclass
class EvalSettings:
    num_rollouts: int = 10
    """Rollouts per window (parallel worlds; they differ by DR draws and observation noise)."""
    window_s: float = 10.0
    """Window length [s]."""
    min_window_s: float = 1.0
    """A clip's trailing window shorter than this is dropped (unless it is the clip's only window)."""
    dr: str = "train"
    """DR preset: "train" = the one the policy was trained with, or a preset name (none, moderate, ...)."""
    actuator: str | dict = "train"
    """Actuator model: "train" = the policy's own, a registered name (ideal_pd, envelope, ...; default
    parameters) or {name, params}: e.g. every row of an ablation table under the envelope (OmniXtreme Tab. IV)."""
    obs_noise: bool = True
    """Training observation noise on."""
    terminations: bool = True
    """Early terminations on (needed for success; off = every rollout runs the full window)."""
    seed: int = 0
    """Env seed (DR draws, noise)."""
    device: str = "cpu"
    max_worlds: int = 4096
    """At most this many worlds at once; more rollouts run in consecutive batches."""
    exbody2_metrics: bool = False
    """Also report ExBody2's E_vel, MPKPE and per-joint errors, upper / lower body (eval/exbody2_metrics.py)."""
    ground_motion: bool | None = None
    """Ground the eval clips (MotionConfig.ground); None = as in the policy's train config."""


def eval_env_config(policy, motion_path: str | Path, settings: EvalSettings, num_envs: int):
    """TrackingEnvConfig for evaluation: the policy's train config with eval motion, worlds, window, DR, noise."""
    from omnixtreme.envs import coerce_config

    base = dict(policy.train_config or {})
    base.pop("stage", None)
    cfg = coerce_config(base)
    cfg.motion.paths = [str(m) for m in motion_path] if isinstance(motion_path, (list, tuple)) else [str(motion_path)]
    cfg.num_envs = int(num_envs)
    cfg.device = settings.device
    cfg.seed = int(settings.seed)
    if settings.dr != "train":
        cfg.dr = settings.dr
    if settings.actuator != "train":
        from omnixtreme.envs.config import ActuatorConfig

        spec = settings.actuator
        cfg.actuator = ActuatorConfig(**spec) if isinstance(spec, dict) else ActuatorConfig(name=str(spec))
    cfg.terminations.enabled = bool(settings.terminations)
    cfg.observations.noise_enabled = bool(settings.obs_noise)
    groups = [g for g in ("policy", "critic", "student", "teacher") if g in set(policy.obs_groups)]
    cfg.observations.groups = groups or list(cfg.observations.groups)
    if settings.ground_motion is not None:
        cfg.motion.ground = bool(settings.ground_motion)
    cfg.clip_assignment = "free"  # worlds are pinned by reset_to
    return cfg


def _rollout(env, policy, clip_ids, frame_ids, steps: int, extra=None) -> MetricAccumulator:
    """Run one batch of pinned rollouts until every world's first episode has ended; `extra`: a further
    accumulator with update(state, done) (ExBody2 metrics)."""
    n, dt = env.num_envs, env.dt
    acc = MetricAccumulator(n, env.device)
    obs, _ = env.reset_to(clip_ids, frame_ids)
    if hasattr(policy, "assign"):  # one expert per clip (ExpertFolderPolicy): every world to its clip's expert
        policy.assign(clip_ids)
    policy.reset(torch.ones(n, dtype=torch.bool, device=env.device))
    prev_ref = prev_robot = None
    with torch.no_grad():
        for t in range(steps + 1):  # the env times out at `steps`; +1 guards against an off-by-one
            obs, _, done, extras = env.step(policy(obs))
            s = env.state  # rows of done worlds are already reset; MetricAccumulator does not count them
            dq = heading_alignment(s.ref_anchor_quat_w, s.anchor_quat_w)
            pos_err = mean_body_error(s.ref_body_pos_rel_w, s.body_pos_w)
            v_ref, v_robot = s.ref_body_lin_vel_w.clone(), s.body_lin_vel_w.clone()
            vel_err = mean_body_error(rotate_bodies(dq, v_ref), v_robot)
            acc_err = None
            if t > 0:  # no acceleration on the first step after reset
                acc_err = mean_body_error(rotate_bodies(dq, finite_difference(v_ref, prev_ref, dt)),
                                          finite_difference(v_robot, prev_robot, dt))
            acc.update(pos_err, vel_err, acc_err, done, extras["time_outs"])
            if extra is not None:
                extra.update(s, done)
            policy.reset(done)
            prev_ref, prev_robot = v_ref, v_robot
            if t % 25 == 24 and acc.all_ended:  # a host sync: check only now and then
                break
    return acc


def _merge(parts: list[MetricAccumulator]) -> MetricAccumulator:
    out = MetricAccumulator(0)
    for name in vars(out):
        setattr(out, name, torch.cat([getattr(p, name).cpu() for p in parts]))
    return out


def _merge_exbody2(parts):
    """One ExBody2Accumulator (on the CPU) from the batches, padding rows dropped."""
    first = parts[0][0]
    out = type(first)(0, first.joint_names, first.body_names)
    for name in ("vel_sum", "key_sum", "dof_sum", "steps", "alive"):
        setattr(out, name, torch.cat([getattr(p, name)[:k].cpu() for p, k in parts]))
    return out


def evaluate(policy, motion_path: str | Path, settings: EvalSettings | None = None, progress: bool = False) -> dict:
    """Evaluate a policy (Policy protocol, with train_config) on a clip or folder; returns the report dict."""
    from omnixtreme.envs import make_env
    from omnixtreme.envs.registry import load_motion
    from omnixtreme.robot import load_robot

    settings = settings or EvalSettings()
    if settings.num_rollouts < 1 or settings.window_s <= 0 or settings.max_worlds < 1:
        raise ValueError(f"eval: need num_rollouts >= 1, window_s > 0, max_worlds >= 1, got {settings}")
    start_time = time.perf_counter()
    cfg = eval_env_config(policy, motion_path, settings, 1)
    robot = load_robot(cfg.robot)
    motion = load_motion(cfg, robot)
    dt = cfg.physics_dt * cfg.decimation
    window = max(1, int(round(settings.window_s / dt)))
    min_frames = max(1, int(round(settings.min_window_s / dt)))
    windows = [(c, s) for c in range(motion.num_clips)
               for s in window_starts(int(motion.clip_num_frames[c]), window, min_frames)]
    entries = [(c, s, r) for c, s in windows for r in range(settings.num_rollouts)]
    num_envs = min(len(entries), settings.max_worlds)
    cfg.num_envs = num_envs
    cfg.episode_length_s = window * dt
    env = make_env("g1_tracking", cfg, motion=motion, robot=robot)
    env.max_episode_length = window  # exactly the window (no float round-off in ceil(window_s / dt))

    parts, exb_parts, steps_run = [], [], 0
    for first in range(0, len(entries), num_envs):
        batch = entries[first:first + num_envs]
        padded = batch + [batch[-1]] * (num_envs - len(batch))
        clips = torch.tensor([e[0] for e in padded], dtype=torch.long, device=env.device)
        frames = torch.tensor([e[1] for e in padded], dtype=torch.long, device=env.device)
        exb = None
        if settings.exbody2_metrics:
            from omnixtreme.eval.exbody2_metrics import ExBody2Accumulator

            exb = ExBody2Accumulator(num_envs, env.robot.joint_names, env.body_names, env.device)
        acc = _rollout(env, policy, clips, frames, window, exb)
        if exb is not None:
            exb_parts.append((exb, len(batch)))
        steps_run += int(acc.steps.sum())
        for name in vars(acc):
            setattr(acc, name, getattr(acc, name)[:len(batch)])
        parts.append(acc)
        if progress:
            print(f"eval: {min(first + num_envs, len(entries))}/{len(entries)} rollouts", flush=True)
    env.close()
    acc = _merge(parts)

    exb_all = _merge_exbody2(exb_parts) if exb_parts else None
    clip_of = torch.tensor([e[0] for e in entries])
    start_of = torch.tensor([e[1] for e in entries])
    rows = []
    for c in range(motion.num_clips):
        mask = clip_of == c
        m = summarize(acc, mask, dt)
        starts = sorted({s for cc, s in windows if cc == c})
        per_window = []
        for s in starts:
            wm = summarize(acc, mask & (start_of == s), dt)
            per_window.append({"start_s": round(s * dt, 6), "success": wm.success, "mpjpe_mm": wm.mpjpe_mm,
                               "success_se": wm.success_se, "mpjpe_se_mm": wm.mpjpe_se_mm})
        rows.append({"clip": motion.clip_names[c], "duration_s": float(motion.clip_durations[c]),
                     "windows": len(starts), **asdict(m), "per_window": per_window})
        if exb_all is not None:
            rows[-1]["exbody2"] = exb_all.summary(mask)
    wall = time.perf_counter() - start_time
    return {
        "policy": type(policy).__name__, "checkpoint": str(getattr(policy, "checkpoint", None)),
        "motion": str(motion_path),
        "settings": {**asdict(settings), "dr_preset": cfg.dr, "control_dt": dt, "window_frames": window,
                     "num_worlds": num_envs, "actuator": cfg.actuator.name},
        "clips": rows, "aggregate": aggregate(rows),
        **({"exbody2": exb_all.summary()} if exb_all is not None else {}),
        "wall_s": wall, "env_steps": steps_run,
    }


def own_motion(policy) -> str | list[str]:
    """The clip(s) a policy was trained on, from its train config (experts: one clip; students: a list)."""
    return trained_motion(policy.train_config, getattr(policy, "checkpoint", policy))


def trained_motion(train_config: dict | None, name) -> str | list[str]:
    """The `motion` of a train config, checked to exist here (`name`: the checkpoint, for the error)."""
    motion = (train_config or {}).get("motion")
    if not motion:
        raise ValueError(f"{name}: its train config names no motion; give motion=")
    missing = [m for m in ([motion] if isinstance(motion, str) else motion)
               if not Path(m).exists() and not str(m).startswith("data/motions/synthetic")]
    if missing:  # e.g. committed experts trained on the GPU host's copy of the clips
        from omnixtreme.config import ConfigError

        raise ConfigError(f"{name}: it was trained on {missing[0]!r}, which is not "
                         f"here; give motion=<that clip's file or its folder> (e.g. ../shared/motions/"
                         f"{Path(missing[0]).name})")
    return motion


ENV_KEYS_OF_A_CLIP = ("motion", "seed", "run_name", "resume")
"""Train-config keys that may differ between experts evaluated in one env (everything else builds the env)."""


class ExpertFolderPolicy:
    """A folder of exported experts as ONE policy over an env of all their clips (clip e = expert e): every
    world runs the expert of the clip `assign` pinned it to, all experts in one batched call (BatchedTeachers),
    so the folder is evaluated in one env instead of one env (and one pass over the steps) per expert."""

    def __init__(self, teachers, train_config: dict, checkpoint: str):
        self.teachers, self.train_config, self.checkpoint = teachers, train_config, checkpoint
        self.obs_groups = tuple(teachers.obs_groups)
        self._plan = None

    @classmethod
    def from_folder(cls, folder: str | Path, device: str = "cpu") -> "ExpertFolderPolicy | None":
        """None when the experts cannot share one env (their train configs differ beyond the clip)."""
        from omnixtreme.policies.teachers import BatchedTeachers

        teachers = BatchedTeachers.from_folder(folder, device)
        configs = [{k: v for k, v in (m.get("train_config") or {}).items() if k not in ENV_KEYS_OF_A_CLIP}
                   for m in teachers.metas]
        if any(c != configs[0] for c in configs[1:]) or not configs[0]:
            return None
        first = dict(teachers.metas[0]["train_config"])
        own = [trained_motion(m.get("train_config"), f) for m, f in zip(teachers.metas, teachers.files)]
        return cls(teachers, {**first, "motion": own}, str(folder))

    @property
    def motion_paths(self) -> list[str]:
        return list(self.train_config["motion"])

    def assign(self, clip_ids: torch.Tensor) -> None:
        self._plan = self.teachers.plan(clip_ids)

    def __call__(self, obs) -> torch.Tensor:
        if self._plan is None:
            raise RuntimeError("ExpertFolderPolicy: assign(clip_ids) before the first step")
        return self.teachers(torch.cat([obs[g] for g in self.obs_groups], dim=-1), plan=self._plan)

    def reset(self, dones: torch.Tensor) -> None:
        pass  # stateless MLP experts


def evaluate_experts(folder: str | Path, settings: EvalSettings | None = None, progress: bool = False,
                     together: bool = True) -> dict:
    """Every exported expert (`*.safetensors`) of `folder` on its own clip, merged into one report (rows per
    clip, aggregate over all): the evaluation of a batched expert run's `experts/` folder. Experts that share
    their train config (a batched run's) are rolled out together in one env (ExpertFolderPolicy); otherwise
    one after the other (also with `together=False`)."""
    from omnixtreme.policies import ExportedExpertPolicy

    settings = settings or EvalSettings()
    paths = sorted(Path(folder).glob("*.safetensors"))
    if not paths:
        raise ValueError(f"{folder}: holds no exported experts (*.safetensors)")
    batched = ExpertFolderPolicy.from_folder(folder, settings.device) if together else None
    if batched is not None:
        if progress:
            print(f"eval: {len(paths)} experts together, each on its own clip", flush=True)
        result = evaluate(batched, batched.motion_paths, settings, progress=progress)
        return {**result, "policy": "ExportedExpertPolicy (one per clip, batched)", "checkpoint": str(folder),
                "motion": "each expert's own clip", "experts": [str(p) for p in paths]}
    results = []
    for path in paths:
        policy = ExportedExpertPolicy.from_checkpoint(path, settings.device)
        if progress:
            print(f"eval: expert {path.stem} on its own clip", flush=True)
        results.append(evaluate(policy, own_motion(policy), settings, progress=progress))
    rows = [row for r in results for row in r["clips"]]
    return {
        "policy": "ExportedExpertPolicy (one per clip)", "checkpoint": str(folder),
        "motion": "each expert's own clip", "experts": [str(p) for p in paths],
        "settings": {**results[0]["settings"], "num_worlds": max(r["settings"]["num_worlds"] for r in results)},
        "clips": rows, "aggregate": aggregate(rows),
        "wall_s": sum(r["wall_s"] for r in results), "env_steps": sum(r["env_steps"] for r in results),
    }


# -------------------------------------------------------------------------------------------------- report
def _clean(x):
    """NaN -> None, recursively (JSON has no NaN)."""
    if isinstance(x, float) and math.isnan(x):
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


def _fmt(x, digits=1, scale=1.0) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{scale * x:.{digits}f}"


def _pm(row: dict, metric: str, scale: float = 1.0) -> str:
    """'41.2 ± 0.6': a row's metric (`mpjpe` -> mpjpe_mm, `success`) with its standard error where known."""
    key, se_key = ("mpjpe_mm", "mpjpe_se_mm") if metric == "mpjpe" else (metric, f"{metric}_se")
    se = row.get(se_key)
    return _fmt(row[key], 1, scale) + (f" ± {_fmt(se, 1, scale)}" if se is not None and not math.isnan(se) else "")


def markdown_report(result: dict) -> str:
    s = result["settings"]
    lines = [
        f"# Evaluation: {result['policy']}",
        "",
        f"- checkpoint: `{result['checkpoint']}`",
        f"- motion: `{result['motion']}`",
        f"- {s['window_s']:g} s windows x {s['num_rollouts']} rollouts, DR `{s['dr_preset']}`, obs noise "
        f"{'on' if s['obs_noise'] else 'off'}, terminations {'on' if s['terminations'] else 'off'}, seed {s['seed']}, "
        f"actuator `{s['actuator']}`, {s['num_worlds']} worlds, {result['wall_s']:.1f} s",
        "- MPJPE: torso-aligned body positions; Δvel, Δacc per control frame (dt = "
        f"{s['control_dt']:g} s); success = episode ends by time-out (OmniXtreme App. H); ± = standard error over "
        "rollouts (aggregate: of the mean over clips)",
        "",
        "| clip | windows | rollouts | MPJPE [mm] | Δvel [mm/frame] | Δacc [mm/frame²] | success [%] |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in result["clips"]:
        lines.append(f"| {r['clip']} | {r['windows']} | {r['rollouts']} | {_pm(r, 'mpjpe')} | "
                     f"{_fmt(r['dvel_mm_per_frame'], 2)} | {_fmt(r['dacc_mm_per_frame2'], 2)} | "
                     f"{_pm(r, 'success', 100.0)} |")
    a = result["aggregate"]
    lines.append(f"| **aggregate** ({a['clips']} clips, median MPJPE {_fmt(a['median_mpjpe_mm'])}) | {a['windows']} | "
                 f"{a['rollouts']} | {_pm(a, 'mpjpe')} | {_fmt(a['dvel_mm_per_frame'], 2)} | "
                 f"{_fmt(a['dacc_mm_per_frame2'], 2)} | {_pm(a, 'success', 100.0)} |")
    return "\n".join(lines) + "\n"


def write_report(result: dict, out_dir: str | Path) -> tuple[Path, Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    clean = _clean(result)
    (out / "eval.json").write_text(json.dumps(clean, indent=2) + "\n")
    (out / "eval.md").write_text(markdown_report(clean))
    return out / "eval.json", out / "eval.md"
