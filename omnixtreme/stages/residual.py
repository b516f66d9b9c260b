"""Stage 3: actuation-aware residual PPO on a frozen flow student (OmniXtreme).

    python -m omnixtreme.train stage=residual base=<flow student run | student_<it>.pt> motion=<clips>
        [stage.motor_constraints=false] [stage.aggressive_dr=false] [stage.power_penalty=false]   # ablations

a = a_flow + a_res. The frozen base runs inside the env step (`stages/residual_env.py`, why: PPO stays
rsl-rl's, and the base is sampled once per env step, not per PPO minibatch); rsl-rl's `MLPModel` is the
actor on the 183-D residual observation ([1024, 512, 256, 128, 64], ELU, input normaliser), its output
layer re-initialised near zero after construction so the first rollouts are the base's behaviour. Critic:
rsl-rl MLP on the env's privileged, noise-free `critic` group + a_flow.

Training order: `critic_warmup_iterations` PPO iterations with the actor frozen (requires_grad off, fixed
learning rate: with a frozen actor the KL is 0 and the adaptive schedule would only ramp the rate up), so
the value function fits the base's returns before the first policy gradient; then normal PPO.

Actuation-aware defaults with their ablation switches: actuator=envelope (`motor_constraints`), dr=aggressive
(`aggressive_dr`), knee power penalty (`power_penalty`, registered reward `knee_power`), termination
thresholds x `termination_scale` (1.5). The run writes rsl-rl's `model_<it>.pt` with `history.json` and the start
sampler's state beside each (resume goes on with all three), and at the end a self-contained `residual_<it>.pt`
(base included) that eval (`residual` loader) and export read, plus `summary.json`. Under torchrun: rsl-rl's
multi-GPU PPO as in the expert stage, every rank with its own worlds and its own copy of the frozen base; rank 0 writes.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from omnixtreme import distributed
from omnixtreme.algorithms.ppo import algorithm_config
from omnixtreme.config import PROJECT_ROOT, ConfigError
from omnixtreme.envs.config import ground_motion_of, reference_lookahead_of
from omnixtreme.stages.distill_utils import check_lookahead, inherit_grounding
from omnixtreme.stages.expert import (
    _attach_progress_bar,
    env_config,
    latest_checkpoint,
    learn_within_budget,
    load_sampler_state,
    save_training_state,
)
from omnixtreme.stages.history import TrainingHistory

TINY_ACTOR = [32, 32]
DEFAULT_ACTOR = [1024, 512, 256, 128, 64]


def resolve_base(base) -> Path:
    if not base:
        raise ConfigError("base: give the flow student checkpoint: stage=residual base=<run dir | student_<it>.pt>")
    path = Path(str(base))
    if not path.is_absolute() and not path.exists():
        path = PROJECT_ROOT / path
    if not path.exists():
        raise ConfigError(f"base: '{base}' does not exist")
    return path


def residual_env_config(cfg: DictConfig) -> dict:
    """The env config with the stage's actuation-aware settings and ablation switches applied."""
    st = cfg.stage
    raw = env_config(cfg)
    # motor constraints on: the envelope model (with the run's envelope params if actuator=envelope was given)
    given = OmegaConf.to_container(cfg.actuator, resolve=True) if cfg.get("actuator") else {}
    if st.motor_constraints:
        raw["actuator"] = given if given.get("name") == "envelope" else {"name": "envelope", "params": {}}
    else:
        raw["actuator"] = {"name": "ideal_pd", "params": {}}
    if st.aggressive_dr:
        raw["dr"] = "aggressive"
    rewards = dict(raw.get("rewards") or {})
    extra = dict(rewards.get("extra") or {})
    if st.power_penalty:
        extra["knee_power"] = {"weight": float(st.power_penalty_weight), "func": "knee_power"}
    rewards["extra"] = extra
    raw["rewards"] = rewards
    raw["terminations"] = {**(raw.get("terminations") or {}), "scale": float(st.termination_scale)}
    raw["observations"] = {**(raw.get("observations") or {}), "groups": ["critic", "student"]}
    return raw


def runner_config(st: DictConfig) -> dict:
    actor_dims = TINY_ACTOR if st.size == "tiny" else DEFAULT_ACTOR
    return {
        "num_steps_per_env": int(st.num_steps_per_env), "save_interval": int(st.save_interval),
        "obs_groups": {"actor": ["residual"], "critic": ["critic"]},
        "algorithm": algorithm_config(st, OmegaConf.to_container(st.ppo, resolve=True)),
        "actor": {"class_name": "MLPModel", "hidden_dims": actor_dims, "activation": st.activation,
                  "obs_normalization": True,
                  "distribution_cfg": {"class_name": "omnixtreme.policies.distributions:SyncFreeGaussian",
                                       "init_std": float(st.init_noise_std), "std_type": "scalar"}},
        "critic": {"class_name": "MLPModel", "hidden_dims": list(st.critic_hidden_dims), "activation": st.activation,
                   "obs_normalization": True},
        "logger": "tensorboard", "multi_gpu": None, "check_for_nan": False,  # see stages/expert.py: guard_rollout
    }


def _last_linear(model) -> torch.nn.Linear:
    return [m for m in model.mlp.modules() if isinstance(m, torch.nn.Linear)][-1]


def run(cfg: DictConfig, run_dir: Path) -> dict:
    from omnixtreme.envs import make_env
    from omnixtreme.policies.residual import RESIDUAL_OBS_DIM, ResidualConfig, zero_init_output
    from omnixtreme.policies.residual_checkpoint import actor_from_rsl_rl, save_residual
    from omnixtreme.policies.student import read_student
    from omnixtreme.stages.residual_env import ResidualEnv, bind_knee_power

    st = cfg.stage
    base_path = resolve_base(cfg.get("base"))
    base, saved = read_student(base_path, str(cfg.device))
    if getattr(base, "kind", None) != "flow":
        raise ConfigError(f"base: '{saved['path']}' is a '{base.kind}' student; the residual needs a flow base")
    warmup = int(st.critic_warmup_iterations)
    if warmup < 0 or warmup > int(st.max_iterations):
        raise ConfigError(f"stage.critic_warmup_iterations: {warmup} must lie in [0, stage.max_iterations]")
    torch.manual_seed(int(cfg.seed))
    inherit_grounding(cfg, {str(saved["path"]): ground_motion_of(saved.get("train_config"))}, "base")
    env = make_env("g1_tracking", residual_env_config(cfg))
    check_lookahead(env, {str(saved["path"]): reference_lookahead_of(saved.get("train_config"))}, "base")
    if bool(st.power_penalty) != bind_knee_power(env):
        raise ConfigError("stage.power_penalty: the knee_power reward term is not in the env's reward manager")
    venv = ResidualEnv(env, base, seed=int(cfg.seed) + int(st.seed_offset))
    run_dir.mkdir(parents=True, exist_ok=True)
    runner = distributed.DataParallelRunner(venv, runner_config(st), log_dir=str(run_dir), device=str(env.device))
    actor = runner.alg.actor
    if actor.obs_dim != RESIDUAL_OBS_DIM:
        raise RuntimeError(f"residual observation is {actor.obs_dim}-D, expected {RESIDUAL_OBS_DIM}")
    zero_init_output(_last_linear(actor), float(st.output_init_std))
    loaded = None  # the resumed checkpoint's iteration
    if cfg.resume and (checkpoint := latest_checkpoint(run_dir)) is not None:
        runner.load(str(checkpoint))
        loaded = runner.current_learning_iteration
        runner.current_learning_iteration += 1  # rsl-rl stores the last finished iteration
        print(f"resumed from {checkpoint} (iteration {runner.current_learning_iteration})")
        # without the start sampler's failure weights a resumed run restarts from uniform starts, easier than
        # the ones it left off at: its training error steps down at every resume and creeps back
        load_sampler_state(run_dir, env)
    total = int(st.max_iterations)
    # a run resumed across device calls keeps one curve and one clock (stage.max_minutes limits this call only)
    history = (TrainingHistory.resume(run_dir / "history.json", list(env.motion.clip_names), env.device, loaded)
               if loaded is not None else TrainingHistory(list(env.motion.clip_names), env.device))
    bar = _attach_progress_bar(runner, max(total - runner.current_learning_iteration, 0), history, "residual",
                               st.get("max_minutes"), run_dir)
    stopped_by_budget = False
    # phase 1: critic warm-up (actor frozen, fixed learning rate); phase 2: PPO on both
    warm = max(0, warmup - runner.current_learning_iteration)
    change = {"actor_change_warmup": 0.0, "actor_change_ppo": 0.0}  # max |Δ weight| of the actor MLP per phase
    before = _mlp_snapshot(actor)
    if warm > 0:
        schedule = runner.alg.schedule
        actor.requires_grad_(False)
        runner.alg.schedule = "fixed"
        stopped_by_budget = learn_within_budget(runner, warm, init_at_random_ep_len=True)
        runner.current_learning_iteration += 1
        actor.requires_grad_(True)
        runner.alg.schedule = schedule
        change["actor_change_warmup"] = _max_change(before, actor)
        before = _mlp_snapshot(actor)
    rest = total - runner.current_learning_iteration
    if rest > 0 and not stopped_by_budget:
        stopped_by_budget = learn_within_budget(runner, rest, init_at_random_ep_len=warm == 0)
        change["actor_change_ppo"] = _max_change(before, actor)
        # a frozen actor's update (e.g. a stale CUDA graph) must not pass silently
        if change["actor_change_ppo"] == 0.0:
            warnings.warn("residual: PPO ran but the actor's weights did not change; the residual is its init",
                          stacklevel=1)
    bar.close()
    data_parallel = distributed.summary(env.num_envs, runner.alg.actor, runner.alg.critic)
    if not distributed.is_main():
        return data_parallel
    it = runner.current_learning_iteration
    runner.save(str(run_dir / f"model_{it}.pt"))
    residual = actor_from_rsl_rl(actor.cpu(), ResidualConfig(hidden_dims=list(_hidden(actor))))
    actor.to(env.device)
    train_config = OmegaConf.to_container(cfg, resolve=True)
    out = save_residual(run_dir / f"residual_{it}.pt", residual, base.cpu(), str(saved["path"]), iteration=it,
                        train_config=train_config, critic_warmup_iterations=warmup)
    summary = {"stage": "residual", "base": str(saved["path"]), "checkpoint": str(out), "iterations": it + 1,
               "critic_warmup_iterations": warmup, "actor_hidden_dims": _hidden(actor),
               "actuator": env.cfg.actuator.name, "dr": env.cfg.dr, **change,
               "termination_scale": env.termination_scale, "power_penalty": bool(st.power_penalty),
               "stopped_by_time_budget": stopped_by_budget,
               **history.summary(), **data_parallel}
    save_training_state(run_dir, history, env, it)
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
    print(f"residual run done: {out}")
    return summary


def _mlp_snapshot(actor) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in actor.mlp.state_dict().items()}


def _max_change(before: dict[str, torch.Tensor], actor) -> float:
    return max(float((v - before[k]).abs().max()) for k, v in actor.mlp.state_dict().items())


def _hidden(actor) -> list[int]:
    return [m.out_features for m in actor.mlp.modules() if isinstance(m, torch.nn.Linear)][:-1]
