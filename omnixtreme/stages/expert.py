"""Stage 1: one PPO expert per motion on the tracking env, with rsl-rl's OnPolicyRunner.

PPO itself is rsl-rl's; this module only maps the Hydra stage config to rsl-rl's train_cfg, puts a progress
bar on top of rsl-rl's logger (iteration, reward, episode length, body error) and handles resume.
Under torchrun every rank trains on its own `num_envs` worlds with rsl-rl's multi-GPU PPO (omnixtreme/distributed.py);
rank 0 writes. Reward and episode length are rank 0's episodes (rsl-rl's logger); body error and throughput are
over all ranks.
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from omnixtreme import distributed
from omnixtreme.algorithms.ppo import algorithm_config
from omnixtreme.config import ConfigError, resolve_motion_path
from omnixtreme.policies.base import numbered_checkpoints
from omnixtreme.stages.history import TrainingHistory


COMPILE_MODES = (None, "default", "max-autotune-no-cudagraphs")
"""torch.compile modes rsl-rl accepts for its models (None = eager)."""


def runner_config(stage: DictConfig, num_experts: int = 1) -> dict:
    """rsl-rl train_cfg from configs/stage/expert.yaml; `num_experts` > 1: batched experts (one per clip)."""
    ppo = OmegaConf.to_container(stage.ppo, resolve=True)
    batched = bool(stage.get("batched", False))
    compile_mode = stage.get("torch_compile_mode")
    if compile_mode not in COMPILE_MODES:
        raise ConfigError(f"stage.torch_compile_mode: '{compile_mode}' is not one of {COMPILE_MODES} (rsl-rl runs "
                          "actor and critic in several patterns per iteration, which CUDA-graph modes break)")

    def mlp(hidden, stochastic: bool) -> dict:
        model = {"class_name": "MLPModel", "hidden_dims": list(hidden), "activation": stage.activation,
                 "obs_normalization": True}
        if batched:
            model.update(class_name="omnixtreme.policies.batched_mlp:BatchedMLPModel", num_experts=num_experts)
        if stochastic:
            # rsl-rl's GaussianDistribution, sampled without a host read (omnixtreme/policies/distributions.py);
            # batched experts: one std per expert (ExpertGaussian) unless stage.per_expert_std=false
            dist = "SyncFreeGaussian"
            if batched and num_experts > 1 and bool(stage.get("per_expert_std", True)):
                dist = "ExpertGaussian"
            model["distribution_cfg"] = {"class_name": f"omnixtreme.policies.distributions:{dist}",
                                         "init_std": stage.init_noise_std, "std_type": "scalar"}
            if dist == "ExpertGaussian":
                model["distribution_cfg"]["num_experts"] = num_experts
        return model

    return {
        "num_steps_per_env": int(stage.num_steps_per_env),
        "save_interval": int(stage.save_interval),
        # ExBody2's teacher (stage=teacher) reads the privileged `teacher` group for both.
        "obs_groups": {"actor": [stage.get("actor_group", "policy")], "critic": [stage.get("critic_group", "critic")]},
        "algorithm": algorithm_config(stage, ppo),
        "actor": mlp(stage.policy_hidden_dims, stochastic=True),
        "critic": mlp(stage.critic_hidden_dims, stochastic=False),
        "logger": "tensorboard",
        "multi_gpu": None,
        # rsl-rl's per-step NaN check reads every observation group back to the host each env step (a GPU stall
        # per group); the env resets non-finite worlds itself and `guard_rollout` checks the whole rollout once
        # per iteration, before the update.
        "check_for_nan": False,
        "torch_compile_mode": compile_mode,
    }


def env_config(cfg: DictConfig) -> dict:
    """The tracking-env config of a train/bench config (motion resolved to an existing path)."""
    raw = OmegaConf.to_container(cfg, resolve=True)
    raw["motion"] = str(resolve_motion_path(str(cfg.motion)))
    stage = raw.pop("stage", None) or {}
    if stage.get("batched"):
        raw["clip_assignment"] = "groups"  # clip c owns worlds [c N / C, (c + 1) N / C)
    return raw


def export_experts(runner, env, cfg: DictConfig, run_dir: Path, batched: bool) -> dict[str, str]:
    """Inference-only fp16 actors, one per clip, in run_dir/experts/<clip>.safetensors (+ .json)."""
    from rsl_rl.models import MLPModel
    from tensordict import TensorDict

    from omnixtreme.policies import RslRlExpertPolicy, export_expert

    actor = runner.alg.get_policy()
    motion = env.motion
    train_config = OmegaConf.to_container(cfg, resolve=True)
    written = {}
    for clip in range(motion.num_clips if batched else 1):
        # A single policy trained on several clips (multi-motion PPO) is named after the motion folder.
        name = motion.clip_names[clip] if batched or motion.num_clips == 1 else Path(str(cfg.motion)).stem
        if batched:
            single_cfg = {**train_config, "motion": str(motion.clip_paths[clip]),
                          "stage": {**train_config["stage"], "batched": False}}
            model_cfg = runner_config(OmegaConf.create(single_cfg["stage"]))["actor"]
            model_cfg.pop("class_name")
            dummy = TensorDict({"policy": torch.zeros(1, actor.obs_dim)}, batch_size=[1])
            single = MLPModel(dummy, {"actor": ["policy"]}, "actor", env.num_actions, **model_cfg)
            single.load_state_dict(actor.expert_actor_state(clip))
        else:
            single_cfg, single = train_config, actor
        policy = RslRlExpertPolicy(single.cpu() if batched else single, ("policy",), single_cfg,
                                   latest_checkpoint(run_dir), runner.current_learning_iteration)
        out = run_dir / "experts" / f"{name}.safetensors"
        export_expert(policy, out)
        written[name] = str(out)
    if not batched:
        actor.to(env.device)
    return written


def latest_checkpoint(run_dir: Path) -> Path | None:
    checkpoints = numbered_checkpoints(run_dir, "model")
    return checkpoints[-1] if checkpoints else None


class TimeBudgetReached(Exception):
    """Raised from the logging hook when `stage.max_minutes` of training wall-clock time are used up."""


def learn_within_budget(runner, iterations: int, init_at_random_ep_len: bool) -> bool:
    """`runner.learn`, stopped cleanly (final checkpoint written, writer closed) by TimeBudgetReached;
    returns True when the time budget ended it."""
    try:
        runner.learn(num_learning_iterations=iterations, init_at_random_ep_len=init_at_random_ep_len)
        return False
    except TimeBudgetReached:
        if runner.logger.writer is not None:
            runner.save(str(Path(runner.logger.log_dir) / f"model_{runner.current_learning_iteration}.pt"))
            runner.logger.stop_logging_writer()
        return True


SAMPLER_STATE = "sampler_state.pt"
"""The adaptive start sampler's failure EMA (and the adaptive reward sigmas, when on) beside the checkpoints:
resume goes on with them, not from uniform sampling and the configured sigmas."""


def save_training_state(run_dir: Path, history: TrainingHistory, env, iteration: int) -> None:
    """history.json and the sampler state as of `iteration`: written with every checkpoint, so a run killed
    from outside (a device call's time limit) resumes with its curve and its start-frame weights."""
    history.write(run_dir / "history.json")
    tmp = run_dir / (SAMPLER_STATE + ".tmp")
    state = {"iteration": iteration, "fail_ema": env.sampler.fail_ema.detach().cpu()}
    adaptive = getattr(getattr(env, "rewards", None), "adaptive", None)
    if adaptive is not None:
        state["reward_std"] = adaptive.state_dict()
    torch.save(state, tmp)
    tmp.replace(run_dir / SAMPLER_STATE)


def restore_sampler_weights(env, fail_ema: torch.Tensor, source: Path) -> bool:
    """Put saved start-sampler failure weights back into env's sampler; False (with a warning naming `source`)
    where they were saved for other clips: the sampler then starts from uniform."""
    if fail_ema.shape != env.sampler.fail_ema.shape:
        print(f"warning: {source}: sampler state for {fail_ema.numel()} bins, the motion now has "
              f"{env.sampler.fail_ema.numel()}; starting the sampler from uniform")
        return False
    env.sampler.fail_ema.copy_(fail_ema.to(env.sampler.fail_ema.device))
    return True


def load_sampler_state(run_dir: Path, env) -> int | None:
    """Restore the sampler's failure EMA saved by `save_training_state` (None: nothing saved / other clips)."""
    path = run_dir / SAMPLER_STATE
    if not path.is_file():
        return None
    state = torch.load(path, map_location="cpu")
    if not restore_sampler_weights(env, state["fail_ema"], path):
        return None
    adaptive = getattr(getattr(env, "rewards", None), "adaptive", None)
    if adaptive is not None and "reward_std" in state and not adaptive.load_state_dict(state["reward_std"]):
        print(f"warning: {path}: adaptive reward sigmas saved for other clips or terms; starting from the config's")
    return int(state["iteration"])


def rollout_is_finite(storage) -> bool:
    """Whether the rollout's observations, actions and rewards are all finite (one host read for all)."""
    parts = [storage.rewards.isfinite().all(), storage.actions.isfinite().all()]
    parts += [v.isfinite().all() for v in storage.observations.values() if v.is_floating_point()]
    return bool(torch.stack(parts).all())


def guard_rollout(runner) -> None:
    """Check the collected rollout for NaN/inf once per iteration, before returns and the update use it
    (instead of rsl-rl's per-step check, which stalls the GPU every env step)."""
    compute_returns = runner.alg.compute_returns

    def checked(*args, **kwargs):
        if not rollout_is_finite(runner.alg.storage):
            raise FloatingPointError(f"iteration {runner.current_learning_iteration}: the rollout holds NaN/inf "
                                     "(observations, actions or rewards); the env's own non-finite-world reset "
                                     "did not catch it")
        return compute_returns(*args, **kwargs)

    runner.alg.compute_returns = checked


def replay_env_steps(logger, steps: list[tuple], process_env_step) -> None:
    """rsl-rl's `Logger.process_env_step` over a whole rollout's steps at once (same buffers, same episode order,
    one host read instead of one per step); `process_env_step` (the logger's own) for what this does not cover
    (intrinsic rewards)."""
    if logger.writer is None or not steps:
        return  # rsl-rl's logger records nothing without a writer
    if any(len(step) > 3 and step[3] is not None for step in steps):
        for step in steps:
            process_env_step(*step)
        return
    for _, _, extras, *_ in steps:
        if "episode" in extras:
            logger.ep_extras.append(extras["episode"])
        elif "log" in extras:
            logger.ep_extras.append(extras["log"])
    cur, length = logger.cur_reward_sum, logger.cur_episode_length
    ended = torch.stack([step[1] for step in steps]) > 0  # (T, N)
    sums, lengths = [], []
    for step, done in zip(steps, ended):
        cur += step[0]
        length += 1
        sums.append(cur.clone())
        lengths.append(length.clone())
        cur.masked_fill_(done, 0)
        length.masked_fill_(done, 0)
    # row-major (step, world) order = rsl-rl's per-step extends of nonzero() world ids
    out = torch.stack([torch.stack(sums)[ended], torch.stack(lengths)[ended]]).cpu()
    logger.rewbuffer.extend(out[0].tolist())
    logger.lenbuffer.extend(out[1].tolist())


def _attach_progress_bar(runner, total: int, history: TrainingHistory, desc: str = "expert",
                         max_minutes: float | None = None, run_dir: Path | None = None) -> tqdm:
    """Replace rsl-rl's per-iteration console block with one tqdm line (tensorboard logging is unchanged)
    and record the iteration in `history`; past `max_minutes` of wall-clock time, stop training. With
    `run_dir`, the history and sampler state are saved at every checkpoint iteration (rsl-rl's save_interval)."""
    bar = tqdm(total=total, desc=desc, unit="it", dynamic_ncols=True, disable=not distributed.is_main())
    original_log = runner.logger.log
    original_step = runner.logger.process_env_step
    pending: list[tuple] = []
    guard_rollout(runner)

    def process_env_step(rewards, dones, extras, *args):
        history.record_step(runner.env.clip_ids, extras["body_pos_error"])
        # rsl-rl's logger reads finished episodes back to the host every step (nonzero, .cpu()): each read waits
        # for the step's GPU work and leaves the GPU idle while Python prepares the next step. The same calls,
        # in the same order on the same (cloned) tensors, run once per iteration instead, in `log`
        # (`replay_env_steps`: all steps at once, one host read).
        pending.append((rewards, dones, extras, *args))
        if len(pending) == runner.cfg["num_steps_per_env"] and rewards.is_cuda:
            torch.cuda.synchronize(rewards.device)  # rsl-rl's collect-time clock stops next: let it see the GPU work

    def log(**kwargs):
        with torch.inference_mode():  # as rsl-rl's rollout, where these calls came from
            replay_env_steps(runner.logger, pending, original_step)
        pending.clear()
        with contextlib.redirect_stdout(io.StringIO()):
            original_log(**kwargs)
        row = history.end_iteration(kwargs["it"], runner.logger, kwargs["collect_time"], kwargs["learn_time"],
                                    runner.env.num_envs * distributed.world_size(), runner.cfg["num_steps_per_env"],
                                    kwargs)
        postfix = {k: f"{row[k]:.{d}f}" for k, d in (("reward", 2), ("episode_length", 0), ("mpjpe_mm", 1))
                   if k in row}
        postfix["steps/s"] = f"{row['env_steps_per_s']:.0f}"
        bar.set_postfix(postfix)
        bar.update(1)
        if run_dir is not None and distributed.is_main() and kwargs["it"] % runner.cfg["save_interval"] == 0:
            save_training_state(run_dir, history, runner.env, kwargs["it"])
        if max_minutes is not None and distributed.from_main(history.session_wall_s() >= 60.0 * float(max_minutes)):
            raise TimeBudgetReached(kwargs["it"])

    runner.logger.log = log
    runner.logger.process_env_step = process_env_step
    return bar


def make_runner(cfg: DictConfig, log_dir: Path, obs_groups: list[str] | None = None):
    """(rsl-rl runner, env) of a train config: the tracking env (batched experts: one clip per world group, the
    expert id observed), rsl-rl's runner on it (data-parallel under torchrun), the expert-major layout."""
    from omnixtreme.envs import make_env

    torch.manual_seed(int(cfg.seed))
    raw = env_config(cfg)
    if obs_groups is not None:
        raw["observations"] = {**(raw.get("observations") or {}), "groups": list(obs_groups)}
    env = make_env("g1_tracking", raw)
    batched = bool(cfg.stage.get("batched", False))
    if batched:
        from omnixtreme.envs.wrappers import ExpertIdObservation

        if env.motion.num_clips > env.num_envs:
            raise ConfigError(f"stage.batched: {env.motion.num_clips} clips need at least as many worlds "
                              f"(num_envs={env.num_envs})")
        env = ExpertIdObservation(env)
    train_cfg = runner_config(cfg.stage, num_experts=env.motion.num_clips)
    runner = distributed.DataParallelRunner(env, train_cfg, log_dir=str(log_dir), device=str(env.device))
    if batched:  # E equal consecutive world groups: no per-forward sort / scatter / host read of group sizes
        from omnixtreme.policies.batched_mlp import use_expert_major_layout

        use_expert_major_layout(runner, env.motion.num_clips)
    return runner, env


def run(cfg: DictConfig, run_dir: Path, obs_groups: list[str] | None = None, export: bool = True) -> dict:
    """PPO on the tracking env; `obs_groups` restricts the env's observation groups (None: its default),
    `export=False` skips the fp16 expert export (policies that do not read the `policy` group)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    runner, env = make_runner(cfg, run_dir, obs_groups)
    batched = bool(cfg.stage.get("batched", False))
    if cfg.resume:
        checkpoint = latest_checkpoint(run_dir)
        if checkpoint is not None:
            runner.load(str(checkpoint))
            print(f"resumed from {checkpoint} (iteration {runner.current_learning_iteration})")
            load_sampler_state(run_dir, env)
    remaining = int(cfg.stage.max_iterations) - runner.current_learning_iteration
    history = (TrainingHistory.resume(run_dir / "history.json", list(env.motion.clip_names), env.device,
                                      runner.current_learning_iteration) if cfg.resume
               else TrainingHistory(list(env.motion.clip_names), env.device))
    max_minutes = cfg.stage.get("max_minutes")
    bar = _attach_progress_bar(runner, max(remaining, 0), history, str(cfg.stage.get("name", "expert")), max_minutes,
                               run_dir)
    stopped_by_budget = remaining > 0 and learn_within_budget(runner, remaining, init_at_random_ep_len=True)
    bar.close()
    data_parallel = distributed.summary(env.num_envs, runner.alg.actor, runner.alg.critic)
    if not distributed.is_main():
        return data_parallel
    experts = export_experts(runner, env, cfg, run_dir, batched) if export else {}
    summary = {"run_dir": str(run_dir), "iterations": runner.current_learning_iteration + 1,
               "stopped_by_time_budget": stopped_by_budget, "max_minutes": max_minutes,
               "checkpoint": str(latest_checkpoint(run_dir)), "experts": experts, **history.summary(),
               **data_parallel}
    save_training_state(run_dir, history, env, runner.current_learning_iteration)
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary))
    return summary
