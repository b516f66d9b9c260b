"""The policy protocol every trained policy meets, and a registry of checkpoint loaders by class name.

A policy maps the env's observation TensorDict to actions (N, 29); `reset(dones)` clears per-world state
(history, flow-sampler noise) of the worlds that were reset. Loaders are classes with
`can_load(path) -> bool` and `from_checkpoint(path, device) -> Policy`; `load_policy(path, class_name)`
picks one by registry name, by "pkg.module:Class", or ("auto") by asking every registered class in turn.
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path
from typing import Protocol, runtime_checkable

import torch
from tensordict import TensorDict

from omnixtreme.config import ConfigError


def numbered_checkpoints(run_dir: str | Path, prefix: str) -> list[Path]:
    """`<prefix>_<it>.pt` files of a run folder, oldest (lowest iteration) first; other `<prefix>_*.pt` files
    (`student_final.pt`, `model_best.pt`) are not numbered checkpoints and are left out."""
    numbered = (p for p in Path(run_dir).glob(f"{prefix}_*.pt") if re.fullmatch(rf"{prefix}_\d+\.pt", p.name))
    return sorted(numbered, key=lambda p: int(p.stem.rsplit("_", 1)[1]))


def is_numbered_checkpoint(path: str | Path, prefix: str) -> bool:
    """Whether a file is named like a `<prefix>_<it>.pt` checkpoint, also under a tag (`flow_student_168.pt`:
    the slim copies tools/gpu_pipeline.sh brings back are tagged by run)."""
    return re.fullmatch(rf"(?:.+_)?{prefix}_\d+\.pt", Path(path).name) is not None


def load_numbered_checkpoint(path: str | Path, prefix: str, fmt: str, what: str, device: str = "cpu"
                             ) -> tuple[Path, dict]:
    """(file, saved dict) of a checkpoint file or a run folder's latest `<prefix>_<it>.pt`, checked to carry
    `format == fmt`; any problem is one PolicyLoadError naming the path."""
    p = Path(path)
    if p.is_dir():
        found = numbered_checkpoints(p, prefix)
        if not found:
            raise PolicyLoadError(f"checkpoint: run folder '{path}' holds no {prefix}_<it>.pt")
        p = found[-1]
    try:
        saved = torch.load(p, map_location=device, weights_only=False)
    except Exception as exc:  # noqa: BLE001
        raise PolicyLoadError(f"checkpoint: '{p}' cannot be read: {exc}") from None
    if not isinstance(saved, dict) or saved.get("format") != fmt:
        raise PolicyLoadError(f"checkpoint: '{p}' is not a {what} checkpoint")
    return p, saved


class PolicyLoadError(ConfigError):
    """A checkpoint cannot be loaded; the message names the path and the problem."""


@runtime_checkable
class Policy(Protocol):
    obs_groups: tuple[str, ...]
    """Observation groups the policy reads (the env computes at least these)."""
    train_config: dict | None
    """The (resolved) train config the policy was trained with: robot, DR preset, actuator, sim, ... or None."""

    def __call__(self, obs: TensorDict) -> torch.Tensor:
        """Deterministic actions (N, num_actions) for observations of N worlds."""
        ...

    def reset(self, dones: torch.Tensor) -> None:
        """Clear per-world state of the worlds where dones (N,) is true."""
        ...


class PolicyLoader(Protocol):
    @classmethod
    def can_load(cls, path: Path) -> bool: ...

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str = "cpu") -> Policy: ...


_LOADERS: dict[str, type] = {}


def register_policy(name: str, cls: type) -> type:
    """Register a loader class under a name (also reachable as cls.__name__)."""
    _LOADERS[name] = cls
    return cls


def registered_policies() -> list[str]:
    return sorted(_LOADERS)


def resolve_policy_class(class_name: str) -> type:
    if class_name in _LOADERS:
        return _LOADERS[class_name]
    for cls in _LOADERS.values():
        if cls.__name__ == class_name:
            return cls
    if ":" in class_name:
        module, _, attr = class_name.partition(":")
        try:
            return getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as exc:
            raise PolicyLoadError(f"policy: cannot import '{class_name}': {exc}") from None
    raise PolicyLoadError(f"policy: unknown class '{class_name}' (registered: {registered_policies()}, "
                          "or give 'pkg.module:Class')")


def load_policy(path: str | Path, device: str = "cpu", class_name: str = "auto") -> Policy:
    """Load a policy checkpoint (file or run folder) with the named loader class, or the first that can."""
    p = Path(path)
    if not p.exists():
        raise PolicyLoadError(f"checkpoint: '{path}' does not exist")
    if class_name != "auto":
        return resolve_policy_class(class_name).from_checkpoint(p, device)
    for cls in _LOADERS.values():
        if cls.can_load(p):
            return cls.from_checkpoint(p, device)
    raise PolicyLoadError(f"checkpoint: no policy loader recognises '{path}' (registered: {registered_policies()})")
