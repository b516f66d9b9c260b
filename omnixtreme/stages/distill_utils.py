"""Helpers of the distill stage: phase timers without host syncs, inference benchmark, GPU memory, resume, the
reference-lookahead check shared with the residual and student stages."""

from __future__ import annotations

import time

import torch


class Timer:
    """Accumulated wall time per named phase. On CUDA it records events (no sync per start/stop) and
    synchronises once in `read()`; on the CPU it uses perf_counter."""

    def __init__(self, device):
        self.cuda = torch.device(device).type == "cuda"
        self.reset()

    def reset(self) -> None:
        self._open: dict[str, object] = {}
        self._spans: dict[str, list] = {}

    def _now(self):
        if self.cuda:
            e = torch.cuda.Event(enable_timing=True)
            e.record()
            return e
        return time.perf_counter()

    def start(self, name: str) -> None:
        self._open[name] = self._now()

    def stop(self, name: str) -> None:
        self._spans.setdefault(name, []).append((self._open.pop(name), self._now()))

    def read(self) -> dict[str, float]:
        """Seconds per phase (sum over its spans)."""
        if self.cuda:
            torch.cuda.synchronize()
            return {k: sum(a.elapsed_time(b) for a, b in v) / 1000.0 for k, v in self._spans.items()}
        return {k: sum(b - a for a, b in v) for k, v in self._spans.items()}


@torch.no_grad()
def inference_benchmark(student, obs: torch.Tensor, repeats: int = 5) -> dict[str, float]:
    """Student inference speed on the last rollout batch: world-steps/s at the batch size of the env and the
    latency of one world (batch 1), each after one warm-up call."""
    student.eval()
    out = {}
    for label, x in (("batch", obs), ("single", obs[:1])):
        student.act(x)
        timer = Timer(obs.device)
        timer.start("act")
        for _ in range(repeats):
            student.act(x)
        timer.stop("act")
        seconds = timer.read()["act"] / repeats
        if label == "batch":
            out["student_inference_steps_per_s"] = x.shape[0] / seconds
            out["student_inference_batch"] = int(x.shape[0])
        else:
            out["student_latency_batch1_ms"] = 1000.0 * seconds
    return out


def gpu_memory(device) -> dict[str, float]:
    """Peak allocated / reserved GPU memory [MB] of this process (empty on the CPU)."""
    if torch.device(device).type != "cuda":
        return {}
    return {"gpu_max_allocated_mb": torch.cuda.max_memory_allocated(device) / 2**20,
            "gpu_max_reserved_mb": torch.cuda.max_memory_reserved(device) / 2**20}


def sampler_state(env) -> dict:
    """The start sampler's failure weights, for a student checkpoint (`resume_student` puts them back)."""
    return {"sampler_fail_ema": env.sampler.fail_ema.detach().cpu()}


def resume_student(run_dir, model, optimizer, device, env=None) -> tuple[int, list]:
    """Load the newest `student_<it>.pt` of run_dir into model and optimizer (and, with `env`, the start
    sampler's failure weights saved by `sampler_state`): (next iteration, history). (0, []) when the run has no
    checkpoint yet."""
    from omnixtreme.policies.student import student_checkpoints

    checkpoints = student_checkpoints(run_dir)
    if not checkpoints:
        return 0, []
    last = checkpoints[-1]
    saved = torch.load(last, map_location=device, weights_only=False)
    model.load_state_dict(saved["model"])
    optimizer.load_state_dict(saved["optimizer"])
    if env is not None and saved.get("sampler_fail_ema") is not None:
        from omnixtreme.stages.expert import restore_sampler_weights

        restore_sampler_weights(env, saved["sampler_fail_ema"], last)
    print(f"resumed from {last} (iteration {saved['iteration']})")
    return int(saved["iteration"]) + 1, list(saved.get("history", []))


def check_lookahead(env, trained: dict[str, int], what: str) -> None:
    """Every policy must see the reference frame it was trained on (`observations.reference_lookahead`)."""
    env_l = int(env.cfg.observations.reference_lookahead)
    wrong = {name: l for name, l in trained.items() if l != env_l}
    if wrong:
        from omnixtreme.config import ConfigError

        raise ConfigError(f"{what}: trained with observations.reference_lookahead {sorted(set(wrong.values()))} "
                          f"({', '.join(sorted(wrong))}), this run uses {env_l}: pass "
                          f"++observations.reference_lookahead={next(iter(wrong.values()))}")


def inherit_grounding(cfg, trained: dict[str, bool], what: str) -> bool:
    """Set the run's `ground_motion` to the one its teachers / base were trained with: their actions are only
    right for the reference they saw, and the saved config then tells export and deploy what this policy saw."""
    values = set(trained.values())
    if len(values) > 1:
        from omnixtreme.config import ConfigError

        on = sorted(name for name, g in trained.items() if g)
        raise ConfigError(f"{what}: mixed clip grounding (ground_motion true for {', '.join(on)}, false for the "
                          "rest); train them alike")
    asked = cfg.get("ground_motion")
    value = values.pop() if values else bool(asked)
    if asked is not None and bool(asked) != value:
        print(f"[{what}] ground_motion={str(value).lower()}: as the {what} were trained (the run asked for "
              f"{str(bool(asked)).lower()})", flush=True)
    from omegaconf import open_dict

    with open_dict(cfg):
        cfg.ground_motion = value
    return value


def bf16_autocast(device, enabled: bool):
    """bfloat16 autocast of a student's forward (and the backward through it) on `device`; parameters, optimizer
    state and the loss reduction stay float32 (autocast keeps mse_loss / reductions in float32)."""
    return torch.autocast(device_type=torch.device(device).type, dtype=torch.bfloat16, enabled=enabled)


def gradient_steps(student, optimizer, buffer, steps: int, batch_size: int, max_grad_norm: float,
                   mixed_precision: bool = False) -> torch.Tensor:
    """`steps` supervised updates of the student on batches drawn from the aggregated DAgger buffer (its own
    loss: flow matching or MSE to the teacher's action); gradients averaged over ranks under torchrun.
    `mixed_precision`: the forward under bf16 autocast. Returns the summed loss as a device tensor (no host sync)."""
    from omnixtreme import distributed

    device = next(student.parameters()).device
    loss_sum = torch.zeros((), device=device)
    for _ in range(steps):
        o, a = buffer.sample(batch_size)
        with bf16_autocast(device, mixed_precision):
            loss = student.loss(o, a).float()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        distributed.average_gradients(student.parameters())
        torch.nn.utils.clip_grad_norm_(student.parameters(), max_grad_norm)
        optimizer.step()
        loss_sum += loss.detach()
    return loss_sum
