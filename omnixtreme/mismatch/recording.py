"""Recording format v1: one `.npz` per experiment, validated on load (one clear error per bad file).

Required: t (T,) strictly increasing control ticks [s]; joint_names (29,); q, qd, q_target (T, 29);
kp, kd (29,) or (T, 29); fixed_base (bool, pelvis held on a gantry).
Optional: tau_ff, tau_measured (T, 29); imu_quat (T, 4 wxyz), imu_gyro, imu_acc (T, 3);
base_pos (T, 3), base_quat (T, 4 wxyz), base_linvel, base_angvel (T, 3) — motion capture, needed for
floating-base replay.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

FORMAT_VERSION = 1
GAP_FACTOR = 1.5
"""A tick interval longer than this multiple of the median interval counts as a gap (lost packets)."""

OPTIONAL_WIDTH = {
    "tau_ff": None, "tau_measured": None,  # None = number of joints
    "imu_quat": 4, "imu_gyro": 3, "imu_acc": 3,
    "base_pos": 3, "base_quat": 4, "base_linvel": 3, "base_angvel": 3,
}
QUAT_TOL = 1e-3
"""A quaternion whose norm differs from 1 by more than this is rejected (not silently renormalised)."""
REQUIRED = ("t", "joint_names", "q", "qd", "q_target", "kp", "kd", "fixed_base")


class RecordingError(ValueError):
    """A recording file is malformed; the message names the file and the problem."""


@dataclass
class Recording:
    """One validated experiment; arrays are float64, time along axis 0."""

    t: np.ndarray
    joint_names: tuple[str, ...]
    q: np.ndarray
    qd: np.ndarray
    q_target: np.ndarray
    kp: np.ndarray
    """(T, J): per-tick gains (a (J,) file value is broadcast on load)."""
    kd: np.ndarray
    fixed_base: bool
    optional: dict[str, np.ndarray] = field(default_factory=dict)
    source: str = "<memory>"

    @property
    def num_ticks(self) -> int:
        return len(self.t)

    @property
    def control_dt(self) -> float:
        return float(np.median(np.diff(self.t)))

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def get(self, name: str) -> np.ndarray | None:
        return self.optional.get(name)


def _fail(path, problem: str):
    raise RecordingError(f"{path}: {problem}")


def validate(rec: Recording, expected_joints: tuple[str, ...] | None = None) -> Recording:
    """Check shapes, joint names/order, time base and finiteness; returns the recording (gains broadcast)."""
    src = rec.source
    t = np.asarray(rec.t, dtype=np.float64)
    if t.ndim != 1 or len(t) < 2:
        _fail(src, f"'t' must have shape (T,) with T >= 2, got {t.shape}")
    T, J = len(t), len(rec.joint_names)
    if expected_joints is not None and tuple(rec.joint_names) != tuple(expected_joints):
        if sorted(rec.joint_names) == sorted(expected_joints):
            _fail(src, "'joint_names' are the robot's joints in a different order; reorder the columns to "
                       f"the robot order ({expected_joints[0]}, {expected_joints[1]}, ...)")
        unknown = sorted(set(rec.joint_names) - set(expected_joints))
        missing = sorted(set(expected_joints) - set(rec.joint_names))
        _fail(src, f"'joint_names' do not match the robot: unknown {unknown}, missing {missing}")
    if not np.all(np.isfinite(t)):
        _fail(src, "'t' contains NaN or inf")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0))
        _fail(src, f"'t' is not strictly increasing at index {i + 1} (t={t[i]:.6g} then {t[i + 1]:.6g})")
    med = float(np.median(dt))
    if np.any(dt > GAP_FACTOR * med):
        i = int(np.argmax(dt > GAP_FACTOR * med))
        _fail(src, f"'t' has a gap of {dt[i]:.4g} s at index {i + 1} (control dt {med:.4g} s); "
                   "split the recording at gaps")
    for name in ("q", "qd", "q_target"):
        arr = np.asarray(getattr(rec, name), dtype=np.float64)
        if arr.shape != (T, J):
            _fail(src, f"'{name}' must have shape (T, {J}) = ({T}, {J}), got {arr.shape}")
        setattr(rec, name, arr)
    for name in ("kp", "kd"):
        arr = np.asarray(getattr(rec, name), dtype=np.float64)
        if arr.shape == (J,):
            arr = np.broadcast_to(arr, (T, J)).copy()
        if arr.shape != (T, J):
            _fail(src, f"'{name}' must have shape ({J},) or ({T}, {J}), got {arr.shape}")
        if np.any(arr < 0):
            _fail(src, f"'{name}' has negative gains")
        setattr(rec, name, arr)
    for name, arr in list(rec.optional.items()):
        if name not in OPTIONAL_WIDTH:
            _fail(src, f"unknown key '{name}' (optional keys: {sorted(OPTIONAL_WIDTH)})")
        width = OPTIONAL_WIDTH[name] or J
        arr = np.asarray(arr, dtype=np.float64)
        if arr.shape != (T, width):
            _fail(src, f"'{name}' must have shape ({T}, {width}), got {arr.shape}")
        rec.optional[name] = arr
    for name in ("q", "qd", "q_target", "kp", "kd", *rec.optional):
        arr = getattr(rec, name) if name in REQUIRED else rec.optional[name]
        bad = ~np.isfinite(arr)
        if bad.any():
            tick, col = np.argwhere(bad)[0]
            where = f"joint '{rec.joint_names[col]}'" if arr.shape[1] == J else f"column {col}"
            _fail(src, f"'{name}' contains NaN/inf (first at tick {tick}, {where})")
    if not rec.fixed_base and not {"base_pos", "base_quat"} <= set(rec.optional):
        # Not an error for diagnosis by fingerprints, but replay needs the base pose; say so up front.
        _fail(src, "floating-base recording (fixed_base=False) needs 'base_pos' and 'base_quat' for replay")
    for name in ("base_quat", "imu_quat"):
        if name in rec.optional:
            norm = np.linalg.norm(rec.optional[name], axis=1)
            bad = np.abs(norm - 1.0) > QUAT_TOL
            if bad.any():
                tick = int(np.argmax(bad))
                _fail(src, f"'{name}' is not a unit quaternion (w, x, y, z) at tick {tick} (norm {norm[tick]:.6g}; "
                           f"{int(bad.sum())} ticks off by more than {QUAT_TOL:g}); normalise it")
    rec.t = t
    rec.joint_names = tuple(str(n) for n in rec.joint_names)
    return rec


def load_recording(path: str | Path, expected_joints: tuple[str, ...] | None = None) -> Recording:
    """Load and validate a v1 `.npz`; `expected_joints` is the robot's joint order (RobotConfig.joint_names)."""
    path = Path(path)
    if not path.is_file():
        _fail(path, "recording not found")
    try:
        raw = np.load(path, allow_pickle=False)
        data = {k: raw[k] for k in raw.files}
    except Exception as exc:  # zip/pickle/format errors all mean the same to the user
        _fail(path, f"not a readable .npz file ({exc})")
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        _fail(path, f"missing required key(s) {missing} (required: {list(REQUIRED)})")
    version = int(data.pop("format_version", FORMAT_VERSION))
    if version != FORMAT_VERSION:
        _fail(path, f"format_version {version} is not supported (this tool reads v{FORMAT_VERSION})")
    names = data["joint_names"]
    if names.ndim != 1:
        _fail(path, f"'joint_names' must have shape (J,), got {names.shape}")
    fixed = data["fixed_base"]
    if fixed.size != 1:
        _fail(path, f"'fixed_base' must be a single bool, got shape {fixed.shape}")
    rec = Recording(
        t=data["t"], joint_names=tuple(str(n) for n in names), q=data["q"], qd=data["qd"],
        q_target=data["q_target"], kp=data["kp"], kd=data["kd"], fixed_base=bool(fixed.item()),
        optional={k: v for k, v in data.items() if k not in REQUIRED}, source=str(path),
    )
    return validate(rec, expected_joints)


def save_recording(rec: Recording, path: str | Path) -> Path:
    """Validate, then write atomically (temp file + rename) so a crash never leaves a half-written file."""
    path = Path(path)
    validate(rec)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {f.name: getattr(rec, f.name) for f in fields(rec) if f.name in REQUIRED}
    arrays["joint_names"] = np.array(rec.joint_names)
    arrays["fixed_base"] = np.array(bool(rec.fixed_base))
    arrays["format_version"] = np.array(FORMAT_VERSION)
    arrays.update(rec.optional)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz.tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
