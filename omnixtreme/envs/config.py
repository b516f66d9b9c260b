"""Configuration dataclasses of the tracking task (plain dataclasses with defaults, Hydra-buildable).

Every number of the task lives here: reward weights and sigmas (BeyondMimic / OmniXtreme Tab. VII),
termination thresholds, observation noise and adaptive-sampling constants; the domain-randomization presets
(`DR_PRESETS`, OmniXtreme Tab. I style) are in `omnixtreme/envs/dr.py`, next to the code that applies them.
`register_configs()` puts them into Hydra's ConfigStore.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from omnixtreme.envs.dr import DR_PRESETS, DRConfig, dr_preset  # noqa: F401  (re-exported)


# --------------------------------------------------------------------------------------------- rewards
@dataclass
class RewardTermConfig:
    """One reward term: weight x func(state, std=..., **params)."""

    weight: float = 0.0
    """Weight of the term; 0 disables it (it is then not even computed)."""
    std: float | None = None
    """Sigma of exp(-e^2 / std^2) tracking kernels; None for penalty terms."""
    func: str | None = None
    """Registry name of the term function (rewards.REWARD_TERMS); None = the field name."""
    params: dict[str, Any] = field(default_factory=dict)
    """Extra keyword arguments passed to the term function."""


def _rt(weight: float, std: float | None = None) -> Any:
    return field(default_factory=lambda: RewardTermConfig(weight=weight, std=std))


@dataclass
class RewardsConfig:
    """Reward terms (OmniXtreme Tab. VII = BeyondMimic's weights and sigmas)."""

    anchor_pos: RewardTermConfig = _rt(0.5, 0.3)
    """Torso (anchor) position, 0.5 exp(-|e|^2 / 0.3^2), world frame."""
    anchor_ori: RewardTermConfig = _rt(0.5, 0.4)
    """Torso (anchor) orientation, 0.5 exp(-angle^2 / 0.4^2)."""
    body_pos: RewardTermConfig = _rt(1.0, 0.3)
    """Relative body positions (reference re-anchored at the robot torso), mean over tracked bodies."""
    body_ori: RewardTermConfig = _rt(1.0, 0.4)
    """Relative body orientations, mean squared angle over tracked bodies."""
    body_lin_vel: RewardTermConfig = _rt(1.0, 1.0)
    """Body linear velocities (world frame), mean squared error over tracked bodies."""
    body_ang_vel: RewardTermConfig = _rt(1.0, 3.14)
    """Body angular velocities (world frame), mean squared error over tracked bodies."""
    action_rate: RewardTermConfig = _rt(-0.1)
    """|a_t - a_{t-1}|^2."""
    joint_limit: RewardTermConfig = _rt(-10.0)
    """Sum over joints of the distance outside the soft joint limits [rad]."""
    undesired_contacts: RewardTermConfig = _rt(-0.1)
    """Number of non-foot geoms (RobotConfig.undesired_contact_geoms) in contact."""
    extra: dict[str, RewardTermConfig] = field(default_factory=dict)
    """Further terms by name (later stages, e.g. the knee power penalty); func names a registered term."""
    scale_by_dt: bool = True
    """Multiply every term by the control dt (Isaac Lab / mjlab convention the PPO settings assume)."""
    only_positive: bool = False
    """Clip each step's total reward at 0 (legged_gym's only_positive_rewards). With noisy early actions the
    action-rate and limit penalties outweigh tracking, so ending an episode early pays: on an H100 the mean
    episode of 8 batched experts fell from 20 to 6 steps in the first 2 minutes. False = BeyondMimic."""
    soft_joint_limit_factor: float = 0.9
    """Soft joint limits = mid +- factor * half range (joint_limit term)."""
    adaptive_std: bool = False
    """PBHC's adaptive tracking sigmas: per clip, each built-in kernel's std^2 shrinks to the running mean of its
    error (never grows back, never below adaptive_std_min_ratio x the configured std); envs/adaptive_std.py."""
    adaptive_std_rate: float = 0.001
    """EMA rate (per env step) of the per-clip mean kernel error the adaptive sigmas follow."""
    adaptive_std_min_ratio: float = 0.1
    """Floor of an adaptive std as a fraction of its configured std."""


# ----------------------------------------------------------------------------------------- terminations
@dataclass
class TerminationConfig:
    """Early-termination thresholds (BeyondMimic); all multiplied by `scale`."""

    anchor_z: float = 0.25
    """|z_ref - z_robot| of the anchor (torso) [m]."""
    anchor_ori: float = 0.8
    """|g_ref,z - g_robot,z| of the anchor's projected gravity."""
    ee_z: float = 0.25
    """Max over end effectors of |z_ref - z_robot| [m]."""
    scale: float = 1.0
    """termination_scale: multiplies all thresholds (the residual stage uses 1.5)."""
    enabled: bool = True
    """False: only time-outs and bad (NaN) worlds end episodes (evaluation of long clips, debugging)."""


# ------------------------------------------------------------------------------------------ observations
@dataclass
class NoiseConfig:
    """Uniform observation noise half-widths (BeyondMimic's training noise); scaled by the DR preset."""

    anchor_pos: float = 0.25
    """Anchor position error [m]."""
    anchor_ori: float = 0.05
    """Anchor 6-D orientation error."""
    base_lin_vel: float = 0.5
    """Base linear velocity [m/s]."""
    base_ang_vel: float = 0.2
    """Base angular velocity [rad/s]."""
    joint_pos: float = 0.01
    """q - q0 [rad]."""
    joint_vel: float = 0.5
    """qd [rad/s]."""


@dataclass
class ObservationConfig:
    """Which observation groups to compute and how."""

    groups: list[str] = field(default_factory=lambda: ["policy", "critic", "student"])
    """Groups returned by get_observations(); drop "student" for expert PPO to save work."""
    history_length: int = 15
    """K: number of past proprioceptive frames p stacked in the student's h."""
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    """Noise half-widths for the policy and student groups (critic is noise-free)."""
    noise_enabled: bool = True
    """Master switch for observation noise (also scaled by the DR preset's obs_noise_scale)."""
    reference_lookahead: int = 0
    """Reference frame the observations show, relative to the robot's current frame (clamped to the clip's
    last frame). 0: the current frame; the reward after the next action is measured against frame + 1, which the
    policy never sees. 1: BeyondMimic / mjlab (their command advances before the observation, so the policy sees
    the very frame the next reward and termination compare with). Saved with every policy: the ONNX metadata, the
    deploy loop and the mismatch tool's policy driver follow it; distill / residual / student refuse teachers or a
    base trained with another value."""


# ---------------------------------------------------------------------------------------------- sampling
@dataclass
class SamplerConfig:
    """Start-frame sampling (BeyondMimic adaptive sampling over time bins of every clip)."""

    mode: str = "adaptive"
    """"adaptive" (failure-weighted), "uniform" (over time) or "start" (frame 0)."""
    bin_duration_s: float = 1.0
    """Length of one time bin [s] (BeyondMimic: 1 s)."""
    uniform_ratio: float = 0.1
    """Uniform mass added per clip: w_b = fail_ema_b + uniform_ratio / bins_in_clip."""
    alpha: float = 0.001
    """EMA rate of the per-bin failure counts (per env step)."""
    kernel_size: int = 3
    """BeyondMimic's non-causal smoothing of the bin weights: bin b gets sum_i lambda^i w_{b+i} (normalised),
    i < kernel_size, so a failure also raises the bins just *before* it (the lead-in); 1 = no smoothing."""
    kernel_lambda: float = 0.8
    """Decay of the smoothing kernel (BeyondMimic: 0.8). It stays inside each clip (its last bin repeats)."""


# ------------------------------------------------------------------------------------------------ the env
@dataclass
class ActuatorConfig:
    """Which actuator model drives the joints (omnixtreme.actuators registry)."""

    name: str = "ideal_pd"
    """Registry name or "pkg.mod:Class"; wrapped in `delayed` when the DR preset has an action delay."""
    params: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments of the model."""


@dataclass
class MotionConfig:
    """Where the reference motions come from (ignored when a MotionLibrary is passed to make_env)."""

    paths: list[str] = field(default_factory=list)
    """Clip files or folders; empty = synthetic clips."""
    synthetic: list[str] = field(default_factory=lambda: ["squat"])
    """Synthetic clip kinds used when `paths` is empty (stand, squat, wave, step, turn, hop)."""
    synthetic_duration_s: float = 4.0
    """Length of each synthetic clip [s]."""
    cache_dir: str | None = "data/cache"
    """MotionLibrary cache folder."""
    ground: bool = False
    """Shift each clip vertically so its feet stand on the floor (retargeted clips float or sink by cm);
    train.yaml turns it on (`ground_motion`), saved configs without the key keep the clips as stored."""
    ground_tolerance: float = 0.005
    """Clips whose stance level is within this of z = 0 [m] are left as they are."""


@dataclass
class TrackingEnvConfig:
    """The G1 tracking task."""

    num_envs: int = 4
    """Number of parallel worlds."""
    device: str = "cpu"
    """Torch / Warp device ("cpu", "cuda:0")."""
    seed: int = 0
    """Seed of the env's torch generator (sampling, noise, DR)."""
    robot: str = "unitree_g1"
    """Robot config name (robots/<name>)."""
    physics_dt: float = 0.005
    """Physics step [s]."""
    decimation: int = 4
    """Physics steps per control step (50 Hz control)."""
    episode_length_s: float = 10.0
    """Maximum episode length [s]; episodes also time out at the end of their clip."""
    action_clip: float | None = None
    """Clip actions to [-c, c] before use (None: no clipping)."""
    clip_assignment: str = "free"
    """"free": every reset draws clip and frame from all clips; "groups": contiguous equal world groups
    per clip (clip c gets worlds [c*N/C, (c+1)*N/C)); an explicit tensor can be passed to make_env."""
    dr: str = "none"
    """Domain randomization preset name (see DR_PRESETS); `dr_overrides` edits fields of it."""
    dr_overrides: dict[str, Any] = field(default_factory=dict)
    """Field overrides applied on top of the preset."""
    actuator: ActuatorConfig = field(default_factory=ActuatorConfig)
    """Actuator model."""
    motion: MotionConfig = field(default_factory=MotionConfig)
    """Reference motion source."""
    rewards: RewardsConfig = field(default_factory=RewardsConfig)
    """Reward terms."""
    terminations: TerminationConfig = field(default_factory=TerminationConfig)
    """Termination thresholds."""
    observations: ObservationConfig = field(default_factory=ObservationConfig)
    """Observation groups and noise."""
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    """Start-frame sampling."""
    sim: dict[str, Any] = field(default_factory=dict)
    """Extra SimConfig fields (e.g. nconmax, njmax) passed through to the simulator."""
    compile: bool = False
    """torch.compile the state / reward / termination / observation functions (fuses hundreds of small
    kernels; needs Triton on CUDA or a C++ compiler on the CPU); any compile failure falls back to eager."""
    cuda_graph: bool = True
    """On CUDA, capture the whole env step (physics + state + reward + termination + reset + obs) as one
    CUDA graph (see envs/graphed.py); falls back to eager with a warning if capture fails."""

    def dr_config(self) -> DRConfig:
        cfg = dr_preset(self.dr)
        for key, value in self.dr_overrides.items():
            if not hasattr(cfg, key):
                raise ValueError(f"dr_overrides: DRConfig has no field '{key}'")
            setattr(cfg, key, tuple(value) if isinstance(value, list) else value)
        return cfg


def reference_lookahead_of(train_config) -> int:
    """`observations.reference_lookahead` a policy was trained with, from its saved train config (0 when the
    config predates the field or is missing): whatever runs the policy must show it that reference frame."""
    obs = (train_config or {}).get("observations") or {}
    return int(obs.get("reference_lookahead", 0) or 0)


def ground_motion_of(train_config) -> bool:
    """Whether a policy was trained on grounded clips (MotionConfig.ground), from its saved train config: the
    `ground_motion` key of train.yaml, or an env block's motion.ground; False when the config predates both
    (those policies saw the clips as stored). Whatever runs the policy must show it the same reference."""
    cfg = train_config or {}
    if "ground_motion" in cfg:
        return bool(cfg["ground_motion"])
    motion = (cfg.get("env") or {}).get("motion")
    return bool(motion.get("ground", False)) if isinstance(motion, dict) else False


def register_configs() -> None:
    """Register the env config (group `env`, name `g1_tracking`) and the DR presets (group `dr`) with Hydra."""
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(group="env", name="g1_tracking", node=TrackingEnvConfig)
    for name, preset in DR_PRESETS.items():
        cs.store(group="dr", name=name, node=preset)
