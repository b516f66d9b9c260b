"""MotionLibrary: many clips -> one concatenated (frames, features) fp32 buffer on the device.

Every clip is resampled to the control rate, run through torch FK once, and packed as one row per frame:
[joint_pos | joint_vel | body_pos_w | body_quat_w | body_lin_vel_w | body_ang_vel_w] for the tracked bodies,
plus the root angular velocity in the root frame (3, derived at load: the reset state is one column gather).
`get()` is then a single row gather (one kernel) plus free reshapes. Processed clips are cached on disk.

Grounding (`ground=True`; training turns it on through train.yaml's `ground_motion`): retargeted clips often
float or sink as a whole (in ../shared/motions several ASAP clips stand 2-3.3 cm above the floor,
walk__gmt_walk_stand 2.3 cm below it). A robot on the floor cannot follow that offset, so it stays in every body's
z error (BeyondMimic's relative body positions keep the reference z) and in the anchor-height reward and
termination. Each clip is shifted vertically by one constant so that its stance level (`stance_level`: the median
lower sole height over the frames near the floor) is at z = 0; clips already within `ground_tolerance` of it are
left bit-for-bit as they are. The shift is kept in `clip_ground_offsets`.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch

from omnixtreme import PROJECT_ROOT
from omnixtreme.motion import cache
from omnixtreme.motion.clip import MotionFormatError, RawClip
from omnixtreme.motion.complexity import ComplexityConfig, ComplexityTable, clip_metrics, foot_contacts
from omnixtreme.motion.io import find_motion_files, fps_from_index, load_clip
from omnixtreme.motion.kinematics import Kinematics, angular_velocity, linear_velocity
from omnixtreme.motion.resample import resample_clip
from omnixtreme.motion.validation import ValidationConfig
from omnixtreme.robot import RobotConfig, load_robot
from omnixtreme.utils.math import quat_apply, quat_apply_inverse, quat_make_continuous


@dataclass
class MotionFrame:
    """Reference state for N (clip, frame) pairs; all (N, ...) fp32 on the library's device, quaternions wxyz."""

    joint_pos: torch.Tensor
    """(N, 29) joint angles [rad]."""
    joint_vel: torch.Tensor
    """(N, 29) joint speeds [rad/s]."""
    body_pos_w: torch.Tensor
    """(N, B, 3) tracked-body origins in the world [m]."""
    body_quat_w: torch.Tensor
    """(N, B, 4) tracked-body orientations."""
    body_lin_vel_w: torch.Tensor
    """(N, B, 3) tracked-body origin velocities in the world [m/s]."""
    body_ang_vel_w: torch.Tensor
    """(N, B, 3) tracked-body angular velocities in the world [rad/s]."""
    root_pos: torch.Tensor
    """(N, 3) root (pelvis) position."""
    root_quat: torch.Tensor
    """(N, 4) root orientation."""
    root_lin_vel_w: torch.Tensor
    """(N, 3) root linear velocity in the world."""
    root_ang_vel_w: torch.Tensor
    """(N, 3) root angular velocity in the world."""
    root_ang_vel_b: torch.Tensor | None = None
    """(N, 3) root angular velocity in the root frame (the free joint's qvel[3:6]); None if not stored."""
    packed: torch.Tensor | None = None
    """(N, D) the packed library rows all fields above are views of (MotionLibrary.get), or None."""


@dataclass
class LoadStats:
    """What MotionLibrary.load did."""

    cache_hits: int = 0
    """Clips served from the cache (no parsing, no FK)."""
    processed: int = 0
    """Clips parsed, validated and run through FK."""
    skipped: list[str] = dataclasses.field(default_factory=list)
    """Error messages of invalid clips left out (only with skip_invalid=True)."""
    seconds: float = 0.0
    """Wall time of the whole load."""


def frame_layout(num_joints: int, num_bodies: int) -> dict[str, tuple[slice, tuple[int, ...]]]:
    """Column slice and per-frame shape of every field in a packed frame row."""
    shapes = {"joint_pos": (num_joints,), "joint_vel": (num_joints,), "body_pos_w": (num_bodies, 3),
              "body_quat_w": (num_bodies, 4), "body_lin_vel_w": (num_bodies, 3), "body_ang_vel_w": (num_bodies, 3)}
    layout, start = {}, 0
    for name, shape in shapes.items():
        width = math.prod(shape)
        layout[name] = (slice(start, start + width), shape)
        start += width
    return layout


def stance_level(soles: torch.Tensor, cfg: ComplexityConfig) -> float:
    """Height [m] the clip's feet stand at: the median lower sole over the frames within `contact_height` of its
    `floor_percentile` (the complexity metrics' floor). Not that percentile itself: a clip that stands on the
    floor and dips a toe 3.5 cm into it now and then (dance__gmt_dance_waltz) would be lifted 3.5 cm."""
    lowest = soles.min(dim=-1).values
    low = torch.quantile(lowest, cfg.floor_percentile / 100.0)
    return float(lowest[lowest <= low + cfg.contact_height].median())


class ClipProcessor:
    """Resample -> FK -> velocities -> complexity metrics -> packed fp32 rows, for one robot and settings."""

    def __init__(self, robot: RobotConfig, device, control_dt: float, complexity_cfg: ComplexityConfig,
                 ground: bool = False, ground_tolerance: float = 0.005):
        self.robot = robot
        self.ground = bool(ground)
        self.ground_tolerance = float(ground_tolerance)
        self.model = robot.compile_model()
        self.device = torch.device(device)
        self.dt = control_dt
        self.complexity_cfg = complexity_cfg
        # FK runs in float64: it is done once per clip, and the finite-difference velocities need the precision.
        self.kin = Kinematics(self.model, self.device, torch.float64)
        names = list(robot.tracked_bodies)
        if robot.root_body not in names:  # the root pose is read from the body list, so it must be in it
            names.append(robot.root_body)
        self.body_names = tuple(names)
        self.body_ids = self.kin.body_ids(self.body_names)
        self.root_index = self.body_names.index(robot.root_body)
        self.layout = frame_layout(robot.num_joints, len(self.body_names))

    def process(self, clip: RawClip) -> dict:
        """A cache entry for one validated clip."""
        traj = resample_clip(clip, self.dt, self.device)
        pos, quat = self.kin.forward(self.kin.qpos(traj.root_pos, traj.root_quat, traj.joint_pos))
        quat = quat_make_continuous(quat, dim=0)
        ids = self.body_ids
        soles = torch.stack([self.kin.sole_height(pos, quat, f) for f in self.robot.foot_bodies], dim=-1)
        offset = 0.0
        floor = stance_level(soles, self.complexity_cfg)
        if self.ground and abs(floor) > self.ground_tolerance:
            offset = -floor
            pos = pos.clone()
            pos[..., 2] += offset
            soles = soles + offset
        feet = self.kin.body_ids(self.robot.foot_bodies)
        foot_speed = linear_velocity(pos[:, feet], self.dt).norm(dim=-1)
        metrics = clip_metrics(traj.joint_pos, self.kin.center_of_mass(pos, quat), soles, foot_speed, self.dt,
                               self.complexity_cfg)
        # how the stance feet sit: a sole pitched toe-down while on the floor (heel up) is a retargeting artefact
        # (e.g. ankle pitch left at 0 under bent knees) that a robot standing flat cannot follow
        toe = quat_apply(quat[:, feet], torch.tensor([1.0, 0.0, 0.0], dtype=quat.dtype, device=quat.device)
                         .expand(quat.shape[0], len(feet), 3))
        pitch = torch.rad2deg(torch.asin(toe[..., 2].clamp(-1.0, 1.0)))  # + toe up, - toe down
        stance = foot_contacts(soles, foot_speed, self.complexity_cfg)
        stance_pitch = float(pitch[stance].median()) if bool(stance.any()) else math.nan
        fields = [traj.joint_pos, linear_velocity(traj.joint_pos, self.dt), pos[:, ids], quat[:, ids],
                  linear_velocity(pos[:, ids], self.dt), angular_velocity(quat[:, ids], self.dt)]
        rows = torch.cat([f.reshape(traj.num_frames, -1) for f in fields], dim=1).to(torch.float32)
        return {"name": clip.name, "fps_source": float(clip.fps), "frames": rows.cpu(), "metrics": metrics,
                "body_names": list(self.body_names), "ground_offset_m": offset, "floor_level_m": floor,
                "stance_foot_pitch_deg": stance_pitch}

    def settings(self, checks: ValidationConfig) -> dict:
        """Everything besides the source bytes that changes a cache entry."""
        contact = {k: v for k, v in dataclasses.asdict(self.complexity_cfg).items() if k != "normalization"}
        return {"control_dt": self.dt, "checks": dataclasses.asdict(checks), "contact": contact,
                "ground": [self.ground, self.ground_tolerance, "v3"],  # v3: stance_level (v2 shifted by the 2 % sole)
                "bodies": self.body_names,
                "feet": self.robot.foot_bodies, "joints": self.robot.joint_names,
                "model": cache.model_fingerprint(self.model)}


class MotionLibrary:
    """All clips in one device buffer with per-clip offsets; see the module docstring for the row layout."""

    def __init__(self, entries: list[dict], processor: ClipProcessor, paths: list[Path | None],
                 complexity_normalization: str = "minmax", stats: LoadStats | None = None):
        if not entries:
            raise ValueError("MotionLibrary needs at least one clip")
        device = processor.device
        self.device = device
        self.dt = processor.dt
        self.body_names: tuple[str, ...] = processor.body_names
        self.root_index = processor.root_index
        self.layout = processor.layout
        self.clip_names: tuple[str, ...] = tuple(e["name"] for e in entries)
        self.clip_paths = tuple(paths)
        counts = [int(e["frames"].shape[0]) for e in entries]
        self.clip_num_frames = torch.tensor(counts, dtype=torch.long, device=device)
        self.clip_offsets = torch.cumsum(self.clip_num_frames, 0) - self.clip_num_frames
        self._clip_last = self.clip_num_frames - 1  # get()'s clamp bound, built once (not per call)
        self.clip_fps_source = torch.tensor([e["fps_source"] for e in entries], dtype=torch.float32, device=device)
        self.clip_ground_offsets = torch.tensor([float(e.get("ground_offset_m", 0.0)) for e in entries])
        """(C,) vertical shift [m] grounding added to each clip (CPU; 0 where it was within tolerance or off)."""
        self.clip_floor_levels = torch.tensor([float(e.get("floor_level_m", math.nan)) for e in entries])
        """(C,) stance level of each clip as stored [m] (`stance_level`; 0 = its feet stand on the floor)."""
        self.clip_stance_foot_pitch = torch.tensor([float(e.get("stance_foot_pitch_deg", math.nan)) for e in entries])
        """(C,) median pitch of the feet on the floor [deg]: - = toe down / heel up (a robot stands flat)."""
        frames = torch.cat([e["frames"] for e in entries]).to(device)
        # Derived per-frame column, computed once here on the library's device (the same float32 ops as the
        # env did on every reset): the root angular velocity in the root frame, so that a reset state
        # (qpos, qvel) is one column gather of a frame row (reset_state).
        root = self._unpack(frames)
        width = frames.shape[1]
        self.frames = torch.cat([frames, quat_apply_inverse(root.root_quat, root.root_ang_vel_w)], dim=1)
        """(total_frames, D) fp32 packed rows (layout in `self.layout`)."""
        self.layout = {**self.layout, "root_ang_vel_b": (slice(width, width + 3), (3,))}
        cols = lambda name, lo, hi: list(range(self.layout[name][0].start + lo, self.layout[name][0].start + hi))
        r, nj = self.root_index, processor.robot.num_joints
        qpos_cols = cols("body_pos_w", 3 * r, 3 * r + 3) + cols("body_quat_w", 4 * r, 4 * r + 4) + cols(
            "joint_pos", 0, nj)
        qvel_cols = cols("body_lin_vel_w", 3 * r, 3 * r + 3) + cols("root_ang_vel_b", 0, 3) + cols("joint_vel", 0, nj)
        self._nq = len(qpos_cols)
        self._reset_cols = torch.tensor(qpos_cols + qvel_cols, dtype=torch.long, device=device)
        self.complexity = ComplexityTable.from_metrics(self.clip_names, [e["metrics"] for e in entries],
                                                       complexity_normalization, device)
        self.load_stats = stats or LoadStats()

    # ---- construction -------------------------------------------------------------------------------------
    @classmethod
    def load(cls, paths_or_dir, robot: RobotConfig | None = None, device: torch.device | str = "cpu",
             control_dt: float = 0.02, cache_dir: str | Path | None = "data/cache", fps: float | None = None,
             checks: ValidationConfig = ValidationConfig(), complexity: ComplexityConfig = ComplexityConfig(),
             skip_invalid: bool = False, ground: bool = False, ground_tolerance: float = 0.005) -> "MotionLibrary":
        """Load clips from files or folders (recursively; .csv Unitree, .npz mjlab), using the cache if given.
        ground / ground_tolerance: put each clip's floor level at z = 0 (module docstring).

        A relative cache_dir is taken from the project root. With skip_invalid, bad clips are left out with a
        warning (messages in load_stats.skipped) instead of raising MotionFormatError.
        """
        start = time.perf_counter()
        robot = robot or load_robot()
        processor = ClipProcessor(robot, device, control_dt, complexity, ground, ground_tolerance)
        files = find_motion_files(paths_or_dir)
        if not files:
            raise MotionFormatError(str(paths_or_dir), "no motion files (.csv, .npz) found")
        cache_root = None if cache_dir is None else (Path(cache_dir) if Path(cache_dir).is_absolute()
                                                     else PROJECT_ROOT / cache_dir)
        settings = processor.settings(checks)
        stats, entries, kept = LoadStats(), [], []
        for path in files:
            try:
                entry = cls._load_one(path, fps, robot, checks, processor, settings, cache_root, stats)
            except MotionFormatError as exc:
                if not skip_invalid:
                    raise
                warnings.warn(f"skipping invalid clip: {exc}", stacklevel=2)
                stats.skipped.append(str(exc))
                continue
            entries.append(entry)
            kept.append(path)
        lib = cls(entries, processor, kept, complexity.normalization, stats)
        stats.seconds = time.perf_counter() - start
        return lib

    @staticmethod
    def _load_one(path, fps, robot, checks, processor, settings, cache_root, stats) -> dict:
        if cache_root is None:
            stats.processed += 1
            return processor.process(load_clip(path, fps, robot, checks))
        if not path.is_file():
            raise MotionFormatError(path, "file not found")
        # The CSV frame rate lives outside the file (index.csv), so it is part of the key too.
        rate = fps if fps is not None else (fps_from_index(path) if path.suffix.lower() == ".csv" else None)
        key = cache.cache_key(cache.file_digest(path), {**settings, "fps": rate})
        target = cache.entry_path(cache_root, path.stem, key)
        entry = cache.read_entry(target)
        if entry is not None:
            stats.cache_hits += 1
            return entry
        entry = processor.process(load_clip(path, fps, robot, checks))
        cache.write_entry(target, entry)
        stats.processed += 1
        return entry

    @classmethod
    def from_clips(cls, clips: list[RawClip], robot: RobotConfig | None = None, device="cpu",
                   control_dt: float = 0.02, complexity: ComplexityConfig = ComplexityConfig(),
                   ground: bool = False, ground_tolerance: float = 0.005) -> "MotionLibrary":
        """A library from in-memory clips (synthetic data, tests); no cache."""
        processor = ClipProcessor(robot or load_robot(), device, control_dt, complexity, ground, ground_tolerance)
        entries = [processor.process(c) for c in clips]
        return cls(entries, processor, [c.path for c in clips], complexity.normalization,
                   LoadStats(processed=len(entries)))

    # ---- queries ------------------------------------------------------------------------------------------
    @property
    def num_clips(self) -> int:
        return len(self.clip_names)

    @property
    def total_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def clip_durations(self) -> torch.Tensor:
        """(C,) seconds from the first to the last frame of each clip."""
        return (self.clip_num_frames - 1).to(torch.float32) * self.dt

    def get(self, clip_ids: torch.Tensor, frame_ids: torch.Tensor) -> MotionFrame:
        """Reference frames for (clip, frame) pairs; frame ids are clamped into [0, clip length - 1]."""
        clip_ids = torch.as_tensor(clip_ids, dtype=torch.long, device=self.device)
        frame_ids = torch.as_tensor(frame_ids, dtype=torch.long, device=self.device)
        last = self._clip_last[clip_ids]
        rows = self.clip_offsets[clip_ids] + torch.minimum(frame_ids.clamp(min=0), last)
        return self._unpack(self.frames.index_select(0, rows))  # row gather: same values as frames[rows]

    def get_clip(self, clip_id: int) -> MotionFrame:
        """Every frame of one clip (views into the buffer, no copy)."""
        start = int(self.clip_offsets[clip_id])
        return self._unpack(self.frames[start:start + int(self.clip_num_frames[clip_id])])

    def _unpack(self, rows: torch.Tensor) -> MotionFrame:
        n = rows.shape[0]
        f = {name: rows[:, sl].view(n, *shape) for name, (sl, shape) in self.layout.items()}
        r = self.root_index
        return MotionFrame(**f, root_pos=f["body_pos_w"][:, r], root_quat=f["body_quat_w"][:, r],
                           root_lin_vel_w=f["body_lin_vel_w"][:, r], root_ang_vel_w=f["body_ang_vel_w"][:, r],
                           packed=rows)

    def reset_state(self, frame: MotionFrame) -> tuple[torch.Tensor, torch.Tensor]:
        """(qpos (N, 7 + J), qvel (N, 6 + J)) of the free-floating robot at `frame` (from get): root position,
        quaternion, joints | root linear velocity (world), root angular velocity (root frame), joint speeds.
        One column gather of the packed rows; qpos / qvel are views of one fresh (N, 13 + 2 J) tensor."""
        state = frame.packed.index_select(1, self._reset_cols)
        return state[:, :self._nq], state[:, self._nq:]

    def memory_bytes(self) -> int:
        """Device bytes held by the frame buffer and the per-clip index tensors."""
        tensors = (self.frames, self.clip_num_frames, self.clip_offsets, self.clip_fps_source)
        return sum(t.numel() * t.element_size() for t in tensors)

    @property
    def bytes_per_clip_second(self) -> float:
        """memory_bytes() per second of clip time (at the control rate)."""
        return self.memory_bytes() / max(self.total_frames * self.dt, 1e-9)

    def __repr__(self) -> str:
        hours = self.total_frames * self.dt / 3600
        return (f"MotionLibrary({self.num_clips} clips, {self.total_frames} frames = {hours:.2f} h at "
                f"{1 / self.dt:.0f} Hz, {self.memory_bytes() / 2**20:.1f} MiB on {self.device})")
