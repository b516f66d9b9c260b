"""Checks shared by every entry point: one clear error for a bad config, before anything is built or written."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig

from omnixtreme import PROJECT_ROOT


class ConfigError(ValueError):
    """A config value is invalid; the message names the key and the problem."""


SYNTHETIC_DIR = PROJECT_ROOT / "data" / "motions" / "synthetic"


def resolve_motion_path(motion: str) -> Path:
    """A clip file or folder; the project's synthetic clips are generated on first use."""
    path = Path(motion)
    if not path.is_absolute() and not path.exists():
        path = PROJECT_ROOT / path
    if not path.exists() and path.resolve().is_relative_to(SYNTHETIC_DIR.resolve()):
        from omnixtreme.motion import synthetic

        synthetic.write_synthetic_folder(SYNTHETIC_DIR)
    if not path.exists():
        raise ConfigError(f"motion: '{motion}' does not exist (give a clip file or a folder of clips)")
    return path


def validate_common(cfg: DictConfig) -> None:
    device = str(cfg.get("device", "cpu"))
    if not (device == "cpu" or device.startswith("cuda")):
        raise ConfigError(f"device: '{device}' is not 'cpu', 'cuda' or 'cuda:N'")
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(f"device: '{device}' requested but torch sees no CUDA device")
    num_envs = cfg.get("num_envs", None)
    if num_envs is not None and (not isinstance(num_envs, int) or num_envs <= 0):
        raise ConfigError(f"num_envs: must be a positive integer, got {num_envs!r}")
    sim = cfg.get("sim", {})
    if sim.get("physics_dt", 0.005) <= 0 or int(sim.get("decimation", 4)) < 1:
        raise ConfigError(f"sim: physics_dt must be > 0 and decimation >= 1, got {dict(sim)}")
    ground = cfg.get("ground_motion")
    if ground is not None and not isinstance(ground, bool):  # null: eval's "as the policy was trained"
        raise ConfigError(f"ground_motion: must be true or false, got {ground!r}")
    if cfg.get("motion") is not None:
        resolve_motion_path(str(cfg.motion))
