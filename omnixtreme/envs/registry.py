"""Task registry: `make_env(name, cfg, motion=None, sim=None, clip_assignment=None)`.

`cfg` may be a TrackingEnvConfig, or a mapping / Hydra DictConfig: either the env's own fields, or the
project's train/bench config (keys num_envs|num_worlds, device, seed, robot, motion, ground_motion, dr.preset,
actuator.{name,params}, sim.{physics_dt,decimation,...}, and an optional `env:` block of env fields).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, Callable

from omnixtreme.envs.config import TrackingEnvConfig

_TASKS: dict[str, Callable[..., Any]] = {}


def register_task(name: str, factory: Callable[..., Any]) -> None:
    """Register `factory(cfg: TrackingEnvConfig, motion=None, sim=None, **kwargs) -> VecEnv` under a name."""
    _TASKS[name] = factory


def registered_tasks() -> list[str]:
    return sorted(_TASKS)


def _to_plain(cfg) -> Any:
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(cfg, (DictConfig, ListConfig)):
            return OmegaConf.to_container(cfg, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    return cfg


def _build_dataclass(cls, values: Mapping, where: str):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in values.items():
        if key not in fields:
            raise ValueError(f"{where}: unknown field '{key}' (known: {sorted(fields)})")
        default = fields[key].default_factory() if fields[key].default_factory is not dataclasses.MISSING else None
        if dataclasses.is_dataclass(default) and isinstance(value, Mapping):
            value = _build_dataclass(type(default), value, f"{where}.{key}")
        elif key == "extra" and isinstance(value, Mapping):  # RewardsConfig.extra: name -> RewardTermConfig
            from omnixtreme.envs.config import RewardTermConfig

            value = {k: v if isinstance(v, RewardTermConfig)
                     else _build_dataclass(RewardTermConfig, v, f"{where}.extra.{k}") for k, v in value.items()}
        kwargs[key] = value
    return cls(**kwargs)


def coerce_config(cfg) -> TrackingEnvConfig:
    """A TrackingEnvConfig from any of the accepted forms (see the module docstring)."""
    if isinstance(cfg, TrackingEnvConfig):
        return cfg
    if cfg is None:
        return TrackingEnvConfig()
    raw = dict(_to_plain(cfg))
    env_fields = {f.name for f in dataclasses.fields(TrackingEnvConfig)}
    values: dict[str, Any] = {}
    # Project-level (train.yaml / bench.yaml) keys.
    if "num_worlds" in raw and "num_envs" not in raw and isinstance(raw["num_worlds"], int):
        values["num_envs"] = raw["num_worlds"]
    for key in ("num_envs", "device", "seed", "robot", "episode_length_s", "action_clip", "clip_assignment",
                "dr_overrides"):
        if key in raw:
            values[key] = raw[key]
    if "dr" in raw:
        values["dr"] = raw["dr"]["preset"] if isinstance(raw["dr"], Mapping) else raw["dr"]
    if "actuator" in raw:
        values["actuator"] = raw["actuator"] if isinstance(raw["actuator"], Mapping) else {"name": raw["actuator"]}
    if "motion" in raw:
        m = raw["motion"]
        values["motion"] = {"paths": [m]} if isinstance(m, str) else ({"paths": list(m)} if isinstance(m, list) else m)
    if "ground_motion" in raw:  # train.yaml's switch for MotionConfig.ground (the `motion` key is a path there)
        if not isinstance(raw["ground_motion"], bool):
            raise ValueError(f"ground_motion: must be true or false, got {raw['ground_motion']!r}")
        values["motion"] = {**values.get("motion", {}), "ground": raw["ground_motion"]}
    if "sim" in raw and isinstance(raw["sim"], Mapping):
        sim = dict(raw["sim"])
        for key in ("physics_dt", "decimation"):
            if key in sim:
                values[key] = sim.pop(key)
        values["sim"] = sim
    for key in ("rewards", "terminations", "observations", "sampler"):
        if key in raw:
            values[key] = raw[key]
    if "env" in raw and isinstance(raw["env"], Mapping):  # explicit env block wins
        unknown = set(raw["env"]) - env_fields
        if unknown:
            raise ValueError(f"env config: unknown fields {sorted(unknown)} (known: {sorted(env_fields)})")
        values.update(raw["env"])
    values = {k: v for k, v in values.items() if k in env_fields}
    return _build_dataclass(TrackingEnvConfig, values, "env config")


def load_motion(cfg: TrackingEnvConfig, robot=None):
    """The MotionLibrary a config asks for: its clip paths, or synthetic clips when there are none."""
    from omnixtreme.motion import MotionLibrary

    dt = cfg.physics_dt * cfg.decimation
    if cfg.motion.paths:
        return MotionLibrary.load(cfg.motion.paths, robot, cfg.device, control_dt=dt, cache_dir=cfg.motion.cache_dir,
                                  ground=cfg.motion.ground, ground_tolerance=cfg.motion.ground_tolerance)
    from omnixtreme.motion import synthetic  # the generator of small test / demo clips

    clips = [synthetic.make_clip(kind, robot=robot, duration=cfg.motion.synthetic_duration_s)
             for kind in cfg.motion.synthetic]
    return MotionLibrary.from_clips(clips, robot, cfg.device, control_dt=dt, ground=cfg.motion.ground,
                                    ground_tolerance=cfg.motion.ground_tolerance)


def _make_tracking(cfg: TrackingEnvConfig, motion=None, sim=None, **kwargs):
    from omnixtreme.envs.tracking_env import TrackingEnv
    from omnixtreme.robot import load_robot

    robot = kwargs.pop("robot", None) or load_robot(cfg.robot)
    if motion is None:
        motion = load_motion(cfg, robot)
    return TrackingEnv(cfg, motion, sim=sim, robot=robot, **kwargs)


def make_env(name: str, cfg=None, motion=None, sim=None, **kwargs):
    """Build a registered task. `motion`: a MotionLibrary (else loaded from cfg.motion); `sim`: an existing
    Simulator (else built from cfg); kwargs go to the task (e.g. clip_assignment=(N,) long tensor)."""
    if name not in _TASKS:
        raise ValueError(f"unknown task '{name}': registered tasks are {registered_tasks()}")
    return _TASKS[name](coerce_config(cfg), motion=motion, sim=sim, **kwargs)


register_task("g1_tracking", _make_tracking)
