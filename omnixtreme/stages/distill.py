"""Stage 2: DAgger distillation of per-motion experts into one student (flow matching, or the MLP baseline).

    python -m omnixtreme.train stage=distill experts=<dir> [stage.student=flow|mlp] [num_envs=4096 device=cuda]

One iteration, top to bottom in `run()`:
  1. rollout: `num_steps_per_env` control steps of all worlds. Every world tracks one clip for good (clips
     spread evenly over the worlds); at every visited state the world's expert labels the state from the
     `policy` group (one batched call for all experts, `BatchedTeachers`) and the pair (student obs, expert
     action) goes into the replay buffer. The env executes the expert's action with probability beta, else the
     student's (per world and step, a beta-mixture policy: DAgger's pi_i = beta_i pi* + (1 - beta_i) pi_hat).
  2. learning: `gradient_steps` optimizer steps on batches drawn uniformly from the aggregated buffer
     (flow-matching loss for the flow student, MSE for the MLP).
  3. logs (tensorboard, progress bar, history), checkpoint `student_<it>.pt` every `save_interval` and at the end.

beta schedule: linear from `beta_start` (1.0) at iteration 0 to `beta_end` (0.0) at `beta_decay_iterations`.
Early on the student is random; rolling it out would fill the buffer with states of falls the experts never
saw (whose labels are off-distribution for the teachers too) and end episodes in a few steps. Starting with
the experts' own trajectories (behaviour cloning) and handing control over gradually gives the student its
own state distribution only once it is close enough to the experts for their labels to be meaningful.

Noise and DR: the student sees the env's training observation noise (`obs_noise_scale` null = the DR
preset's, i.e. the same sensor noise the experts were trained with: fidelity-preserving, enough for
robustness, not so much that the label stops being a function of what the student sees), and the run's DR
preset (`dr=moderate` by default). The teacher reads its own noisy `policy` group, as in its training.

Resume (`resume=true`): the latest `student_<it>.pt` restores the student, its normaliser, the optimizer and
the start sampler's failure weights, and the beta schedule continues from the iteration; the replay buffer is
not saved (it can be GBs), it refills from the resumed student's rollouts.

Data-parallel (torchrun, omnixtreme/distributed.py): every rank runs its own `num_envs` worlds (all clips spread
over them, so num_envs >= the number of experts per rank), its own teachers and its own replay buffer; the
student starts from rank 0's weights, its normaliser is updated with the batch of all ranks and its gradients are
averaged over the ranks before clipping, so the ranks stay identical (effective batch: batch_size x ranks). Logged
loss, MPJPE and termination rate are means over the ranks, samples/s count all worlds; buffer_size is per rank.
Rank 0 writes the checkpoints, tensorboard and JSON.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from omnixtreme import distributed
from omnixtreme.config import ConfigError
from omnixtreme.envs.config import ground_motion_of, reference_lookahead_of
from omnixtreme.stages.distill_utils import (Timer, bf16_autocast, check_lookahead, gpu_memory, gradient_steps,
                                             inference_benchmark, inherit_grounding, resume_student,
                                             sampler_state)


@dataclass
class DistillConfig:
    """The `stage:` block of configs/stage/distill.yaml."""

    name: str = "distill"
    """Stage name."""
    student: str = "flow"
    """"flow" (transformer flow matching) or "mlp" (MLP [1024, 1024, 512], MSE baseline)."""
    size: str = "default"
    """Student size preset: "default" or "tiny" (CPU tests)."""
    model: dict = field(default_factory=dict)
    """Overrides of the FlowConfig / MLPStudentConfig fields."""
    max_iterations: int = 5
    """DAgger iterations (rollout + learning)."""
    max_minutes: float | None = None
    """Wall-clock training budget [min]: stop (and checkpoint) once it is used up; None = no budget."""
    num_steps_per_env: int = 24
    """Control steps per world per iteration."""
    gradient_steps: int = 16
    """Optimizer steps per iteration."""
    batch_size: int = 1024
    """Pairs per optimizer step."""
    learning_rate: float = 3e-4
    """AdamW learning rate."""
    weight_decay: float = 0.0
    """AdamW weight decay."""
    max_grad_norm: float = 1.0
    """Gradient-norm clip."""
    buffer_size: int = 200_000
    """Replay ring-buffer capacity (pairs)."""
    buffer_dtype: str = "float32"
    """Storage dtype of the buffered observations: float32, float16 or bfloat16."""
    beta_start: float = 1.0
    """P(execute the expert's action) at iteration 0."""
    beta_end: float = 0.0
    """... after `beta_decay_iterations`."""
    beta_decay_iterations: int = 3
    """Iterations of the linear beta decay."""
    obs_noise_scale: float | None = None
    """Observation-noise scale; None = the DR preset's."""
    save_interval: int = 50
    """Checkpoint every this many iterations (and at the end)."""
    seed_offset: int = 0
    """Added to the run seed for the student's init and sampling."""
    mixed_precision: bool = False
    """bf16 autocast of the student's forward in rollouts and gradient steps (tensor cores; fp32 weights)."""

    @classmethod
    def from_stage(cls, stage: DictConfig) -> "DistillConfig":
        raw = OmegaConf.to_container(stage, resolve=True)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(raw) - known)
        if unknown:
            raise ConfigError(f"stage: unknown distill keys {unknown} (known: {sorted(known)})")
        cfg = cls(**raw)
        if cfg.student not in ("flow", "mlp"):
            raise ConfigError(f"stage.student: '{cfg.student}' is not 'flow' or 'mlp'")
        if cfg.size not in ("default", "tiny"):
            raise ConfigError(f"stage.size: '{cfg.size}' is not 'default' or 'tiny'")
        if not isinstance(cfg.mixed_precision, bool):
            raise ConfigError(f"stage.mixed_precision: must be true or false, got {cfg.mixed_precision!r}")
        if cfg.buffer_dtype not in ("float32", "float16", "bfloat16"):
            raise ConfigError(f"stage.buffer_dtype: '{cfg.buffer_dtype}' is not float32, float16 or bfloat16")
        if cfg.max_minutes is not None and not float(cfg.max_minutes) > 0:
            raise ConfigError(f"stage.max_minutes: must be > 0 or null, got {cfg.max_minutes!r}")
        for key in ("max_iterations", "num_steps_per_env", "gradient_steps", "batch_size", "buffer_size",
                    "save_interval"):
            if int(getattr(cfg, key)) < 1:
                raise ConfigError(f"stage.{key}: must be >= 1, got {getattr(cfg, key)!r}")
        return cfg

    def beta(self, iteration: int) -> float:
        """Linear decay beta_start -> beta_end over beta_decay_iterations (see the module docstring)."""
        if self.beta_decay_iterations <= 0:
            return self.beta_end
        frac = min(iteration / self.beta_decay_iterations, 1.0)
        return self.beta_start + frac * (self.beta_end - self.beta_start)

    def out_of_time(self, start: float) -> bool:
        """True once `max_minutes` have passed since `start` (time.perf_counter())."""
        return self.max_minutes is not None and time.perf_counter() - start >= 60.0 * float(self.max_minutes)


def make_student(s: DistillConfig, env) -> torch.nn.Module:
    """A fresh student sized from the env's student layout (p, c, K) and `s.size` / `s.model`."""
    from omnixtreme.policies.flow import FlowConfig
    from omnixtreme.policies.student import MLPStudentConfig, build_student

    sl = env.obs_layouts["student"].slices
    if s.student == "flow":
        dims = dict(p_dim=sl["p"].stop, c_dim=sl["c"].stop - sl["c"].start, history=env.observations.K,
                    action_dim=env.num_actions)
        base = FlowConfig.tiny(**dims) if s.size == "tiny" else FlowConfig(**dims)
    else:
        dims = dict(obs_dim=env.obs_layouts["student"].dim, action_dim=env.num_actions)
        base = MLPStudentConfig.tiny(**dims) if s.size == "tiny" else MLPStudentConfig(**dims)
    model_cfg = {**dataclasses.asdict(base), **s.model}
    try:
        return build_student(s.student, model_cfg)
    except TypeError as exc:
        raise ConfigError(f"stage.model: {exc}") from None


def make_env_and_teachers(cfg: DictConfig, s: DistillConfig):
    """The teachers of `experts`, and a tracking env over their clips (clip e = expert e), every world
    pinned to one clip, clips spread evenly; env computes the `policy` and `student` groups only."""
    from omnixtreme.envs import make_env
    from omnixtreme.policies.teachers import BatchedTeachers
    from omnixtreme.stages.expert import env_config

    if not cfg.get("experts"):
        raise ConfigError("experts: give the folder of exported experts: stage=distill experts=<dir>")
    teachers = BatchedTeachers.from_folder(str(cfg.experts), str(cfg.device))
    inherit_grounding(cfg, {name: ground_motion_of(m.get("train_config"))
                            for name, m in zip(teachers.names, teachers.metas)}, "experts")
    raw = env_config(cfg)
    raw["motion"] = teachers.motion_paths
    raw["observations"] = {**(raw.get("observations") or {}), "groups": ["policy", "student"]}
    if s.obs_noise_scale is not None:
        raw["dr_overrides"] = {**(raw.get("dr_overrides") or {}), "obs_noise_scale": float(s.obs_noise_scale)}
    n, c = int(cfg.num_envs), teachers.num_experts
    if n < c:
        raise ConfigError(f"num_envs: {c} experts need at least as many worlds (num_envs={n})")
    assignment = torch.arange(n) * c // n  # clip c gets worlds [c N / C, (c + 1) N / C)
    env = make_env("g1_tracking", raw, clip_assignment=assignment)
    if env.motion.num_clips != c:
        raise ConfigError(f"experts: {c} experts but their clips hold {env.motion.num_clips} motions "
                          "(every expert must name one clip file)")
    if env.observations.layouts["policy"].dim != teachers.metas[0]["obs_dim"]:
        raise ConfigError(f"experts: obs dim {teachers.metas[0]['obs_dim']} != the env's policy group "
                          f"{env.observations.layouts['policy'].dim}")
    check_lookahead(env, {name: reference_lookahead_of(m.get("train_config"))
                          for name, m in zip(teachers.names, teachers.metas)}, "experts")
    return env, teachers, raw


def run(cfg: DictConfig, run_dir: Path) -> dict:
    from torch.utils.tensorboard import SummaryWriter

    from omnixtreme.policies.student import save_student, student_checkpoints
    from omnixtreme.stages.replay import ReplayBuffer

    s = DistillConfig.from_stage(cfg.stage)
    torch.manual_seed(int(cfg.seed) + s.seed_offset)
    env, teachers, env_raw = make_env_and_teachers(cfg, s)
    device = env.device
    student = make_student(s, env).to(device)
    optimizer = torch.optim.AdamW(student.parameters(), lr=s.learning_rate, weight_decay=s.weight_decay)
    buffer = ReplayBuffer(s.buffer_size, env.obs_layouts["student"].dim, env.num_actions, device,
                          getattr(torch, s.buffer_dtype))
    plan = teachers.plan(env.clip_assignment)  # worlds keep their clip: the teacher slots are fixed
    mix_gen = torch.Generator(device=device)
    mix_gen.manual_seed(int(cfg.seed) + s.seed_offset + 1)
    # what eval rebuilds the env from: the experts' clips and the stage's noise override
    train_config = {**OmegaConf.to_container(cfg, resolve=True), "motion": teachers.motion_paths,
                    "dr_overrides": env_raw.get("dr_overrides") or {}}

    run_dir.mkdir(parents=True, exist_ok=True)
    start_it, history = resume_student(run_dir, student, optimizer, device, env) if cfg.resume else (0, [])
    distributed.broadcast_module(student)  # every rank starts from rank 0's student
    main, ranks = distributed.is_main(), distributed.world_size()
    writer = SummaryWriter(log_dir=str(run_dir)) if main else None
    timer = Timer(device)

    def checkpoint(it: int) -> Path:
        path = run_dir / f"student_{it}.pt"
        save_student(path, student, optimizer=optimizer.state_dict(), iteration=it, history=history,
                     **sampler_state(env),
                     train_config=train_config, teachers=teachers.names, stage=dataclasses.asdict(s))
        return path

    n, steps = env.num_envs, s.num_steps_per_env
    obs, _ = env.reset()
    bar = tqdm(total=max(s.max_iterations - start_it, 0), desc=f"distill ({s.student})", unit="it",
               dynamic_ncols=True, disable=not main)
    last_ckpt = None
    start_time, stopped_by_budget = time.perf_counter(), False
    for it in range(start_it, s.max_iterations):
        beta = s.beta(it)
        timer.reset()
        err_sum = torch.zeros((), device=device)
        ended = terminated = torch.zeros((), device=device)

        # ---- 1. rollout: beta-mixture policy, every state labelled by its world's expert -------------------
        student.eval()
        timer.start("collect")
        with torch.no_grad():
            for _ in range(steps):
                o_student, o_teacher = obs["student"], obs["policy"]
                timer.start("teacher")
                a_teacher = teachers(o_teacher, plan=plan)
                timer.stop("teacher")
                buffer.add(o_student, a_teacher)
                distributed.update_normalizer(student.normalizer, o_student)
                action = a_teacher
                if beta < 1.0:
                    timer.start("student")
                    with bf16_autocast(device, s.mixed_precision):
                        a_student = student.act(o_student).float()
                    timer.stop("student")
                    use_expert = torch.rand(n, 1, device=device, generator=mix_gen) < beta
                    action = torch.where(use_expert, a_teacher, a_student)
                obs, _, done, extras = env.step(action)
                err_sum += extras["body_pos_error"].mean()
                ended = ended + done.float().sum()
                terminated = terminated + (done & ~extras["time_outs"]).float().sum()
        timer.stop("collect")

        # ---- 2. learning: gradient steps on the aggregated buffer ------------------------------------------
        student.train()
        timer.start("learn")
        loss_sum = gradient_steps(student, optimizer, buffer, s.gradient_steps, s.batch_size, s.max_grad_norm,
                                  s.mixed_precision)
        timer.stop("learn")

        # ---- 3. logs and checkpoints (one host sync per iteration) -----------------------------------------
        t = timer.read()
        distributed.sum_over_ranks(loss_sum, err_sum, ended, terminated)
        row = {"iteration": it, "beta": beta, "loss": float(loss_sum) / (s.gradient_steps * ranks),
               "mpjpe_mm": 1000.0 * float(err_sum) / (steps * ranks),
               "termination_rate": float(terminated) / max(float(ended), 1.0), "episodes_ended": float(ended),
               "buffer_size": buffer.size, "collect_s": t["collect"], "learn_s": t["learn"],
               "rollout_samples_per_s": ranks * n * steps / t["collect"],
               "train_samples_per_s": ranks * s.gradient_steps * s.batch_size / t["learn"],
               "teacher_samples_per_s": ranks * n * steps / max(t["teacher"], 1e-9)}
        if t.get("student"):
            row["student_inference_steps_per_s"] = ranks * n * steps / t["student"]
        history.append(row)
        for key, value in row.items():
            if key != "iteration" and writer is not None:
                writer.add_scalar(f"distill/{key}", value, it)
        bar.set_postfix({"loss": f"{row['loss']:.4f}", "beta": f"{beta:.2f}", "mpjpe": f"{row['mpjpe_mm']:.1f}",
                         "samples/s": f"{row['rollout_samples_per_s']:.0f}"})
        bar.update(1)
        stopped_by_budget = distributed.from_main(s.out_of_time(start_time)) and it < s.max_iterations - 1
        if main and ((it + 1) % s.save_interval == 0 or it == s.max_iterations - 1 or stopped_by_budget):
            last_ckpt = checkpoint(it)
        if stopped_by_budget:
            break
    bar.close()
    data_parallel = distributed.summary(n, student)
    if not main:
        env.close()
        return data_parallel
    writer.close()

    # ---- summary: losses, throughput, memory ---------------------------------------------------------------
    example = obs["student"]
    bench = inference_benchmark(student, example)
    later = history[1:] or history  # the first iteration includes warm-up

    def median(key: str) -> float | None:
        values = sorted(r[key] for r in later if key in r)
        return values[len(values) // 2] if values else None

    summary = {
        "run_dir": str(run_dir), "student": s.student, "parameters": student.param_count(),
        "model_cfg": student.config_dict(), "teachers": teachers.names, "num_teachers": teachers.num_experts,
        "num_envs": n, "device": str(device), "iterations": len(history),
        "wall_s": time.perf_counter() - start_time, "stopped_by_time_budget": stopped_by_budget,
        "checkpoint": str(last_ckpt or (student_checkpoints(run_dir) or [None])[-1]),
        "loss_first": history[0]["loss"] if history else None, "loss_last": history[-1]["loss"] if history else None,
        "throughput": {
            "rollout_samples_per_s": median("rollout_samples_per_s"),
            "train_samples_per_s": median("train_samples_per_s"),
            "teacher_samples_per_s": median("teacher_samples_per_s"),
            "student_inference_steps_per_s_rollout": median("student_inference_steps_per_s"),
            **bench,
        },
        "memory": {"replay_buffer_bytes": buffer.memory_bytes(), **gpu_memory(device)},
        "env": {"dr": env_raw.get("dr"), "obs_noise_scale": env.dr_cfg.obs_noise_scale},
        **data_parallel,
    }
    (run_dir / "history.json").write_text(json.dumps(history, indent=1))
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    env.close()
    print(json.dumps({k: summary[k] for k in ("run_dir", "student", "parameters", "iterations", "checkpoint",
                                                "loss_first", "loss_last", "throughput")}))
    return summary
