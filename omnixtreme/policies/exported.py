"""Inference-only expert actors: fp16 safetensors + JSON metadata, and the loader that rebuilds a torch module.

File layout (`<name>.safetensors`):
  tensors  mlp.<i>.weight / mlp.<i>.bias   fp16   Linear layers of the actor MLP (i = index in the Sequential)
           obs_normalizer.mean / .std      fp32   the empirical obs normalizer (kept fp32: x - mean is taken
                                                  before dividing by std + eps, so fp16 means would cost accuracy)
  metadata {"format": "omnixtreme.expert_actor", "version": "1", "config": <JSON of `meta`>}
and the same JSON next to it as `<name>.json` (human-readable sidecar). `meta` holds what inference needs:
obs groups and layout, hidden dims, activation, normalizer eps, action law (q* = q0 + action_scale * a, and
where action_scale comes from), joint order, control dt, plus provenance: seed, commit, iteration, source
checkpoint and the full train config.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file
from tensordict import TensorDict
from torch import nn

from omnixtreme import PROJECT_ROOT
from omnixtreme.policies.base import PolicyLoadError, register_policy

FORMAT = "omnixtreme.expert_actor"
VERSION = 1


def git_commit(root: Path = PROJECT_ROOT) -> dict:
    """{"commit": sha or None, "dirty": bool or None} of the project checkout."""
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10,
                             check=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                                    capture_output=True, text=True, timeout=10).stdout.strip())
        return {"commit": sha, "dirty": dirty}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


class MLPActor(nn.Module):
    """normalize(x) -> Linear/activation stack; the inference part of an rsl-rl MLPModel with a Gaussian head."""

    def __init__(self, obs_dim: int, hidden_dims: list[int], action_dim: int, activation: str = "elu",
                 normalizer_eps: float = 1e-2):
        super().__init__()
        from rsl_rl.modules import MLP

        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))
        self.eps = float(normalizer_eps)
        self.mlp = MLP(obs_dim, action_dim, list(hidden_dims), activation)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.to(self.obs_mean.dtype)
        return self.mlp((x - self.obs_mean) / (self.obs_std + self.eps))


def _actor_tensors(actor: nn.Module) -> tuple[dict[str, torch.Tensor], float]:
    """Export tensors of an rsl-rl MLPModel actor (deterministic head checked)."""
    from rsl_rl.modules.distribution import GaussianDistribution

    from omnixtreme.policies.distributions import SyncFreeGaussian

    dist = getattr(actor, "distribution", None)
    if dist is not None and type(dist) not in (GaussianDistribution, SyncFreeGaussian):  # mean = the MLP output
        raise ValueError(f"export: actors with a {type(dist).__name__} head are not supported (Gaussian only)")
    tensors = {f"mlp.{k}": v.detach().to(torch.float16).contiguous().cpu() for k, v in actor.mlp.state_dict().items()}
    norm = actor.obs_normalizer
    if isinstance(norm, nn.Identity):
        dim = actor.mlp[0].in_features
        mean, std, eps = torch.zeros(dim), torch.ones(dim), 0.0
    else:
        mean, std, eps = norm._mean.squeeze(0), norm._std.squeeze(0), float(norm.eps)
    tensors["obs_normalizer.mean"] = mean.detach().float().contiguous().cpu()
    tensors["obs_normalizer.std"] = std.detach().float().contiguous().cpu()
    return tensors, eps


def export_metadata(policy, tensors: dict, eps: float) -> dict:
    """The JSON metadata of an exported expert (see the module docstring)."""
    from omnixtreme.envs.observations import group_layouts
    from omnixtreme.robot import load_robot

    train = policy.train_config or {}
    layers = sorted(int(k.split(".")[1]) for k in tensors if k.startswith("mlp.") and k.endswith(".weight"))
    weights = [tensors[f"mlp.{i}.weight"] for i in layers]
    obs_dim, action_dim = int(weights[0].shape[1]), int(weights[-1].shape[0])
    activation = (train.get("stage") or {}).get("activation", "elu")
    robot = load_robot(train.get("robot", "unitree_g1"))
    env_obs = ((train.get("env") or {}).get("observations") or train.get("observations") or {})
    layouts = group_layouts(robot.num_joints, len(robot.tracked_bodies), int(env_obs.get("history_length", 15)))
    sim = train.get("sim") or {}
    meta = {
        "format": FORMAT, "version": VERSION, "class": "MLPActor", "dtype": "float16",
        "obs_groups": list(policy.obs_groups), "obs_dim": obs_dim, "action_dim": action_dim,
        "hidden_dims": [int(w.shape[0]) for w in weights[:-1]], "activation": activation, "normalizer_eps": eps,
        "obs_layout": {g: {"dim": layouts[g].dim, "slices": layouts[g].as_dict()} for g in policy.obs_groups
                       if g in layouts},
        "action": {
            "law": "q_target = default_joint_pos + action_scale * action (PD with kp, kd)",
            "action_scale_source": f"robots/{robot.name}: action_scale_factor * effort_limit / kp "
                                   f"(action_scale_factor = {robot.action_scale_factor})",
            "action_scale": robot.action_scale.tolist(), "default_joint_pos": robot.q0.tolist(),
            "kp": robot.kp.tolist(), "kd": robot.kd.tolist(), "joint_names": list(robot.joint_names),
        },
        "control_dt": float(sim.get("physics_dt", 0.005)) * int(sim.get("decimation", 4)),
        "robot": robot.name, "tracked_bodies": list(robot.tracked_bodies), "anchor_body": robot.anchor_body,
        "motion": train.get("motion"), "seed": train.get("seed"),
        "iteration": getattr(policy, "iteration", None),
        "source_checkpoint": str(getattr(policy, "checkpoint", None)),
        **git_commit(),
        "train_config": train,
    }
    lay = meta["obs_layout"].get(policy.obs_groups[0]) if policy.obs_groups else None
    if lay is not None and lay["dim"] != obs_dim:
        raise ValueError(f"export: actor input dim {obs_dim} != '{policy.obs_groups[0]}' layout dim {lay['dim']}")
    return meta


def export_expert(checkpoint, out: str | Path, device: str = "cpu") -> dict:
    """Write `out` (.safetensors) + `out`.json from an rsl-rl expert checkpoint (file, run folder, or a loaded
    RslRlExpertPolicy); returns the metadata."""
    from omnixtreme.policies.rsl_rl_expert import RslRlExpertPolicy

    policy = checkpoint if isinstance(checkpoint, RslRlExpertPolicy) else RslRlExpertPolicy.from_checkpoint(
        checkpoint, device)
    out = Path(out)
    if out.suffix != ".safetensors":
        raise ValueError(f"export: out '{out}' must end in .safetensors")
    tensors, eps = _actor_tensors(policy.actor)
    meta = export_metadata(policy, tensors, eps)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(out), metadata={"format": FORMAT, "version": str(VERSION), "config": json.dumps(meta)})
    out.with_suffix(".json").write_text(json.dumps(meta, indent=2) + "\n")
    return meta


def read_exported(path: str | Path) -> tuple[dict[str, torch.Tensor], dict]:
    """(tensors, metadata) of an exported actor file."""
    p = Path(path)
    if not p.is_file():
        raise PolicyLoadError(f"checkpoint: '{path}' does not exist")
    try:
        with safe_open(str(p), framework="pt") as f:
            header = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as exc:  # noqa: BLE001
        raise PolicyLoadError(f"checkpoint: '{path}' is not a safetensors file: {exc}") from None
    if header.get("format") != FORMAT:
        raise PolicyLoadError(f"checkpoint: '{path}' is not an exported expert actor (format {header.get('format')!r})")
    return tensors, json.loads(header["config"])


def load_exported_actor(path: str | Path, device: str = "cpu", dtype: torch.dtype = torch.float32
                        ) -> tuple[MLPActor, dict]:
    """Rebuild the actor module (weights cast from fp16 to `dtype`) and return it with its metadata."""
    tensors, meta = read_exported(path)
    actor = MLPActor(meta["obs_dim"], meta["hidden_dims"], meta["action_dim"], meta["activation"],
                     meta["normalizer_eps"])
    state = {k[len("mlp."):]: v for k, v in tensors.items() if k.startswith("mlp.")}
    actor.mlp.load_state_dict(state, strict=True)
    actor.obs_mean.copy_(tensors["obs_normalizer.mean"])
    actor.obs_std.copy_(tensors["obs_normalizer.std"])
    return actor.to(device=device, dtype=dtype).eval(), meta


class ExportedExpertPolicy(nn.Module):
    """Policy-protocol wrapper of an exported actor (`.safetensors`)."""

    def __init__(self, actor: MLPActor, meta: dict, path: Path | None = None):
        super().__init__()
        self.actor = actor
        self.meta = meta
        self.obs_groups = tuple(meta["obs_groups"])
        self.train_config = meta.get("train_config")
        self.checkpoint = path
        self.iteration = meta.get("iteration")

    @classmethod
    def can_load(cls, path: Path) -> bool:
        return Path(path).suffix == ".safetensors"

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str = "cpu") -> "ExportedExpertPolicy":
        actor, meta = load_exported_actor(path, device)
        return cls(actor, meta, Path(path))

    @torch.no_grad()
    def forward(self, obs: TensorDict) -> torch.Tensor:
        return self.actor(torch.cat([obs[g] for g in self.obs_groups], dim=-1))

    def reset(self, dones: torch.Tensor) -> None:
        pass


register_policy("exported_expert", ExportedExpertPolicy)
