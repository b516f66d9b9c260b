"""Synthetic recordings: `simulate_recording(plant, excitation, effects=..., noise=..., seed=...)`.

The benchmark writes its concealed cases with this, and anyone can make their own: pass any `Effect`
(built-in or a subclass with its own hooks) and the recording carries no trace of what was concealed.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from omnixtreme.mismatch.effects import Effect
from omnixtreme.mismatch.plant import Plant
from omnixtreme.mismatch.recording import Recording
from omnixtreme.mismatch.replay import effect_delay, sensor_offset


def stepped_gains(plant: Plant, T: int, kd_schedule, gain_block_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(kp, kd), each (T, J): the robot's nominal gains, kd cycled through the factors `kd_schedule` in blocks of
    `gain_block_s` seconds (the gain steps of a system-identification test)."""
    factors = np.asarray(kd_schedule, dtype=np.float64)
    if factors.ndim != 1 or len(factors) == 0 or not np.all(np.isfinite(factors) & (factors > 0)):
        raise ValueError(f"kd_schedule must be a non-empty list of positive factors on kd, got {kd_schedule!r}")
    if not gain_block_s > 0:
        raise ValueError(f"gain_block_s must be a positive length in seconds, got {gain_block_s!r}")
    robot = plant.robot
    block = (np.arange(T) * plant.control_dt // gain_block_s).astype(int)
    factor = factors[block % len(factors)]
    kp = np.broadcast_to(robot.kp, (T, robot.num_joints)).astype(np.float64)
    return kp, robot.kd[None] * factor[:, None]


@dataclass
class Excitation:
    """Gantry excitation: per-joint multisine (random phases) around the default pose, inside joint limits."""

    duration_s: float = 60.0
    """Recording length [s]."""
    amplitude: float = 0.35
    """Peak target excursion per joint [rad] before clipping to the joint range."""
    f_min_hz: float = 0.2
    """Lowest excited frequency [Hz]."""
    f_max_hz: float = 2.5
    """Highest excited frequency [Hz]; a multisine over [f_min, f_max] gives fast moves and reversals."""
    num_sines: int = 6
    """Sines per joint."""
    range_margin: float = 0.1
    """Keep targets this far [rad] from the joint limits."""
    kd_schedule: tuple[float, ...] = (1.0,)
    """Factors on the nominal kd, cycled in blocks of `gain_block_s` (a gantry test that steps the damping
    gain separates a driver-gain error (kd_scale) from mechanical damping (viscous_friction))."""
    gain_block_s: float = 5.0
    """Length of one gain block [s]."""

    def gains(self, plant: Plant, T: int) -> tuple[np.ndarray, np.ndarray]:
        """(kp, kd), each (T, J): nominal gains, kd stepped through `kd_schedule`."""
        return stepped_gains(plant, T, self.kd_schedule, self.gain_block_s)

    def targets(self, plant: Plant, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(t (T,), q_target (T, J)) at the control rate."""
        robot, dt = plant.robot, plant.control_dt
        t = np.arange(int(round(self.duration_s / dt))) * dt
        J = robot.num_joints
        freqs = np.exp(rng.uniform(np.log(self.f_min_hz), np.log(self.f_max_hz), (J, self.num_sines)))
        phases = rng.uniform(0, 2 * np.pi, (J, self.num_sines))
        wave = np.sin(2 * np.pi * freqs[None] * t[:, None, None] + phases[None]).sum(-1) / np.sqrt(self.num_sines)
        ramp = np.clip(t / 1.0, 0, 1)[:, None]  # 1-s fade-in so the first window starts near rest
        q_target = robot.q0[None] + ramp * self.amplitude * wave / 2.0
        lo = plant.model.jnt_range[[plant.model.joint(n).id for n in robot.joint_names], 0] + self.range_margin
        hi = plant.model.jnt_range[[plant.model.joint(n).id for n in robot.joint_names], 1] - self.range_margin
        return t, np.clip(q_target, lo, hi)


@dataclass
class SensorNoise:
    """White measurement noise added to the recorded q and qd."""

    q_std: float = 2e-4
    """Encoder noise [rad]."""
    qd_std: float = 0.01
    """Velocity estimate noise [rad/s]."""
    base_pos_std: float = 2e-4
    """Floating base only: motion-capture position noise [m]."""
    base_rot_std: float = 1e-3
    """Floating base only: motion-capture orientation noise [rad] (a random small rotation per tick)."""
    base_linvel_std: float = 0.01
    """Floating base only: base linear velocity noise [m/s] (world frame)."""
    base_angvel_std: float = 0.01
    """Floating base only: base angular velocity noise [rad/s] (body frame, as a gyro)."""


def simulate_recording(plant: Plant, excitation: Excitation | tuple, effects: list[Effect] = (),
                       noise: SensorNoise | None = None, seed: int = 0, kp: np.ndarray | None = None,
                       kd: np.ndarray | None = None, tau_ff: np.ndarray | None = None,
                       q_start: np.ndarray | None = None) -> Recording:
    """Run the plant (with the concealed effects) under the excitation; return a v1 fixed-base recording
    (a `floating.FloatingExcitation` gives a floating-base one: the robot standing on the floor; a
    `policy_floating.PolicyExcitation` one of a tracking expert following its clip on the floor).

    `excitation` is an `Excitation` (its gain schedule gives kp, kd) or an explicit (t, q_target) pair;
    `kp`, `kd` ((T, J), default: the excitation's or the robot's nominal gains), `tau_ff` and `q_start`
    (default: the first target, at rest) let a recording's own inputs be replayed (the diagnoser's twins).
    """
    from omnixtreme.mismatch.floating import FloatingExcitation, simulate_floating
    from omnixtreme.mismatch.policy_floating import PolicyExcitation, simulate_policy_floating

    if isinstance(excitation, FloatingExcitation):  # the robot standing on the floor
        return simulate_floating(plant, excitation, effects, noise, seed)
    if isinstance(excitation, PolicyExcitation):  # a tracking expert on the floor
        return simulate_policy_floating(plant, excitation, effects, noise, seed)
    rng = np.random.default_rng(seed)
    noise = noise or SensorNoise()
    t, q_target = excitation.targets(plant, rng) if isinstance(excitation, Excitation) else excitation
    T, J = q_target.shape
    d = plant.cfg.decimation
    effects = [e for e in effects if not e.is_null()]
    if isinstance(excitation, Excitation):
        gkp, gkd = excitation.gains(plant, T)
    else:
        gkp, gkd = np.broadcast_to(plant.robot.kp, (T, J)), np.broadcast_to(plant.robot.kd, (T, J))
    kp = np.asarray(gkp if kp is None else np.broadcast_to(kp, (T, J)), dtype=np.float64)
    kd = np.asarray(gkd if kd is None else np.broadcast_to(kd, (T, J)), dtype=np.float64)
    tau_ff = np.zeros((T, J)) if tau_ff is None else np.asarray(tau_ff, dtype=np.float64)
    plant.apply_model_edits(effects)
    targets = plant.substep_targets(t, q_target, effect_delay(effects, J))
    data = mujoco.MjData(plant.model)
    q_start = q_target[0].copy() if q_start is None else np.asarray(q_start, dtype=np.float64).copy()
    q_end, qd_end = plant.simulate(data, q_start, np.zeros(J), targets, kp, kd, tau_ff, effects, d)
    plant.apply_model_edits([])
    # Tick k records the state at t[k], before its target acts: shift the end-of-tick states by one.
    q_true = np.vstack([q_start, q_end[:-1]])
    qd_true = np.vstack([np.zeros(J), qd_end[:-1]])
    q_meas = q_true + sensor_offset(effects, J) + rng.normal(0, noise.q_std, (T, J))
    qd_meas = qd_true + rng.normal(0, noise.qd_std, (T, J))
    optional = {} if not np.any(tau_ff) else {"tau_ff": tau_ff.copy()}
    return Recording(t=t, joint_names=plant.robot.joint_names, q=q_meas, qd=qd_meas, q_target=q_target,
                     kp=kp.copy(), kd=kd.copy(), fixed_base=True, optional=optional, source="<simulated>")
