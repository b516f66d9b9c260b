"""ExBody2 student: DAgger from the privileged teacher into a deployable MLP, `stage=student`.

    python -m omnixtreme.train stage=student stage.teacher=<teacher run | model_N.pt> [stage.history_length=10]
        [stage.dagger=false] [motion=...]

Student: MLP [1024, 1024, 512] (omnixtreme/policies/student.py:MLPStudent) on the env's `student` group with
`history_length` = H: p (proprioception: q - q0, qd, base angular velocity, last action) | c (tracking goal:
q_ref, qd_ref, torso orientation error) | H past p frames (H = 0: no history; ablation H in {0, 10, 25}).
Teacher: the rsl-rl actor of a `stage=teacher` run, reading the privileged `teacher` group of the same env.

One iteration: `num_steps_per_env` steps of all worlds; at every visited state the teacher labels the state
and (student obs, teacher action) goes into the replay buffer (omnixtreme/stages/replay.py); then
`gradient_steps` steps of ||a_student - a_teacher||^2 (MSE) on batches from the buffer.
- dagger=true: the env executes the student's action with probability 1 - beta (beta = the distill stage's
  linear schedule, `beta_start` -> `beta_end` over `beta_decay_iterations`), so the labels come from the
  states the student visits (DAgger).
- dagger=false: the teacher always acts (beta = 1): behaviour cloning on teacher-visited states only, the
  no-DAgger baseline.
Checkpoints `student_<it>.pt` load with the `flow_student` loader (eval, `load_policy`); their train config
carries H, so `python -m omnixtreme.eval checkpoint=<run>` rebuilds the same observation.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from omnixtreme.config import ConfigError
from omnixtreme.stages.distill import DistillConfig
from omnixtreme.stages.distill_utils import (
    Timer,
    gradient_steps,
    inference_benchmark,
    resume_student,
    sampler_state,
)


@dataclass
class StudentConfig(DistillConfig):
    """The `stage:` block of configs/stage/student.yaml (the distill fields plus the ones below)."""

    name: str = "student"
    """Stage name."""
    student: str = "mlp"
    """Only "mlp" (ExBody2's MLP student)."""
    teacher: str | None = None
    """Teacher run folder (latest model_<it>.pt) or checkpoint of `stage=teacher`."""
    history_length: int = 10
    """H: past proprioceptive frames in the student observation."""
    dagger: bool = True
    """True: DAgger (student-visited states); False: behaviour cloning on teacher-visited states."""

    @classmethod
    def from_stage(cls, stage: DictConfig) -> "StudentConfig":
        cfg = super().from_stage(stage)
        if cfg.student != "mlp":
            raise ConfigError(f"stage.student: the ExBody2 student is an MLP, got '{cfg.student}'")
        if not cfg.teacher:
            raise ConfigError("stage.teacher: give the teacher run folder or model_<it>.pt (stage=teacher)")
        if int(cfg.history_length) < 0:
            raise ConfigError(f"stage.history_length: must be >= 0, got {cfg.history_length!r}")
        return cfg

    def beta(self, iteration: int) -> float:
        return super().beta(iteration) if self.dagger else 1.0


def load_teacher(path: str, device: str):
    """The teacher's deterministic actor (rsl_rl_expert loader); it must read the `teacher` group."""
    from omnixtreme.policies.rsl_rl_expert import RslRlExpertPolicy

    p = Path(path)
    if not p.exists():
        raise ConfigError(f"stage.teacher: '{path}' does not exist")
    teacher = RslRlExpertPolicy.from_checkpoint(p, device)
    if tuple(teacher.obs_groups) != ("teacher",):
        raise ConfigError(f"stage.teacher: '{path}' reads {list(teacher.obs_groups)}, not the privileged "
                          "'teacher' group (train it with stage=teacher)")
    return teacher


def make_env(cfg: DictConfig, s: StudentConfig):
    """Tracking env with the teacher and student groups, the student history H; returns (env, raw config)."""
    from omnixtreme.envs import make_env as _make_env
    from omnixtreme.stages.expert import env_config

    raw = env_config(cfg)
    raw["observations"] = {**(raw.get("observations") or {}), "groups": ["teacher", "student"],
                           "history_length": int(s.history_length)}
    if s.obs_noise_scale is not None:
        raw["dr_overrides"] = {**(raw.get("dr_overrides") or {}), "obs_noise_scale": float(s.obs_noise_scale)}
    return _make_env("g1_tracking", raw), raw


def run(cfg: DictConfig, run_dir: Path) -> dict:
    from torch.utils.tensorboard import SummaryWriter

    from omnixtreme.policies.student import MLPStudentConfig, build_student, save_student, student_checkpoints
    from omnixtreme.stages.replay import ReplayBuffer

    s = StudentConfig.from_stage(cfg.stage)
    torch.manual_seed(int(cfg.seed) + s.seed_offset)
    teacher = load_teacher(str(s.teacher), str(cfg.device))
    from omnixtreme.envs.config import ground_motion_of
    from omnixtreme.stages.distill_utils import inherit_grounding

    inherit_grounding(cfg, {str(s.teacher): ground_motion_of(teacher.train_config)}, "stage.teacher")
    env, env_raw = make_env(cfg, s)
    device, n = env.device, env.num_envs
    t_dim = env.obs_layouts["teacher"].dim
    if getattr(teacher.actor, "obs_dim", t_dim) != t_dim:
        raise ConfigError(f"stage.teacher: obs dim {teacher.actor.obs_dim} != the env's teacher group {t_dim}")
    from omnixtreme.envs.config import reference_lookahead_of
    from omnixtreme.stages.distill_utils import check_lookahead

    check_lookahead(env, {str(s.teacher): reference_lookahead_of(teacher.train_config)}, "stage.teacher")
    dims = dict(obs_dim=env.obs_layouts["student"].dim, action_dim=env.num_actions)
    base = MLPStudentConfig.tiny(**dims) if s.size == "tiny" else MLPStudentConfig(**dims)
    try:
        student = build_student("mlp", {**dataclasses.asdict(base), **s.model}).to(device)
    except TypeError as exc:
        raise ConfigError(f"stage.model: {exc}") from None
    optimizer = torch.optim.AdamW(student.parameters(), lr=s.learning_rate, weight_decay=s.weight_decay)
    buffer = ReplayBuffer(s.buffer_size, dims["obs_dim"], env.num_actions, device, getattr(torch, s.buffer_dtype))
    mix_gen = torch.Generator(device=device)
    mix_gen.manual_seed(int(cfg.seed) + s.seed_offset + 1)
    train_config = {**OmegaConf.to_container(cfg, resolve=True), "motion": env_raw["motion"],
                    "observations": {"history_length": int(s.history_length)},
                    "dr_overrides": env_raw.get("dr_overrides") or {}}

    run_dir.mkdir(parents=True, exist_ok=True)
    start_it, history = resume_student(run_dir, student, optimizer, device, env) if cfg.resume else (0, [])
    writer = SummaryWriter(log_dir=str(run_dir))
    timer = Timer(device)
    last_ckpt = None
    start_time, stopped_by_budget = time.perf_counter(), False
    obs, _ = env.reset()
    bar = tqdm(total=max(s.max_iterations - start_it, 0), desc=f"student (H={s.history_length}, "
               f"{'dagger' if s.dagger else 'bc'})", unit="it", dynamic_ncols=True)
    for it in range(start_it, s.max_iterations):
        beta = s.beta(it)
        timer.reset()
        err_sum = torch.zeros((), device=device)
        ended = terminated = torch.zeros((), device=device)
        student.eval()
        timer.start("collect")
        with torch.no_grad():
            for _ in range(s.num_steps_per_env):
                o_student = obs["student"]
                a_teacher = teacher(obs)
                buffer.add(o_student, a_teacher)
                student.normalizer.update(o_student)
                action = a_teacher
                if beta < 1.0:
                    use_teacher = torch.rand(n, 1, device=device, generator=mix_gen) < beta
                    action = torch.where(use_teacher, a_teacher, student.act(o_student))
                obs, _, done, extras = env.step(action)
                err_sum += extras["body_pos_error"].mean()
                ended = ended + done.float().sum()
                terminated = terminated + (done & ~extras["time_outs"]).float().sum()
        timer.stop("collect")
        student.train()
        timer.start("learn")
        # ||a_student - a_teacher||^2 (mean over joints and batch)
        loss_sum = gradient_steps(student, optimizer, buffer, s.gradient_steps, s.batch_size, s.max_grad_norm)
        timer.stop("learn")
        t = timer.read()
        row = {"iteration": it, "beta": beta, "loss": float(loss_sum) / s.gradient_steps,
               "mpjpe_mm": 1000.0 * float(err_sum) / s.num_steps_per_env,
               "termination_rate": float(terminated) / max(float(ended), 1.0), "buffer_size": buffer.size,
               "rollout_samples_per_s": n * s.num_steps_per_env / t["collect"]}
        history.append(row)
        for key, value in row.items():
            if key != "iteration":
                writer.add_scalar(f"student/{key}", value, it)
        bar.set_postfix({"loss": f"{row['loss']:.4f}", "beta": f"{beta:.2f}", "mpjpe": f"{row['mpjpe_mm']:.1f}"})
        bar.update(1)
        stopped_by_budget = s.out_of_time(start_time) and it < s.max_iterations - 1
        if (it + 1) % s.save_interval == 0 or it == s.max_iterations - 1 or stopped_by_budget:
            last_ckpt = run_dir / f"student_{it}.pt"
            save_student(last_ckpt, student, optimizer=optimizer.state_dict(), iteration=it, history=history,
                         **sampler_state(env),
                         train_config=train_config, teacher=str(teacher.checkpoint), stage=dataclasses.asdict(s))
        if stopped_by_budget:
            break
    bar.close()
    writer.close()
    summary = {"run_dir": str(run_dir), "teacher": str(teacher.checkpoint), "history_length": s.history_length,
               "dagger": s.dagger, "parameters": student.param_count(), "obs_dim": dims["obs_dim"],
               "iterations": len(history), "stopped_by_time_budget": stopped_by_budget,
               "checkpoint": str(last_ckpt or (student_checkpoints(run_dir) or [None])[-1]),
               "loss_first": history[0]["loss"] if history else None,
               "loss_last": history[-1]["loss"] if history else None,
               "throughput": inference_benchmark(student, obs["student"])}
    (run_dir / "history.json").write_text(json.dumps(history, indent=1))
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    env.close()
    print(json.dumps({k: summary[k] for k in ("run_dir", "history_length", "dagger", "iterations", "loss_first",
                                                "loss_last")}))
    return summary
