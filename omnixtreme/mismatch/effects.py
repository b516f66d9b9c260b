"""Effect library: the physics a nominal plant may be missing, each with a null value equal to the nominal.

Every effect holds per-joint parameter arrays (J,) in SI units; joints outside its joint set keep the null
value, so one effect instance covers any joint set and a fit can move all joints' parameters at once. An
effect acts through one or more hooks the plant calls:
  edit_model(model)            model edits (armature, friction, mass) applied before a replay;
  target(q_target)             the PD target the motor actually sees (delay);
  sensed(q, state)             the position the PD law sees (encoder offset, backlash);
  gains(kp, kd)                PD gains the motor really applies;
  limit(tau, qd)               torque the motor can really give (torque / speed / power limits);
  prepare(q_meas) / warm_start(state, tick)   optional: a stateful effect rebuilds its state at a replay
                               window start from the measured history (backlash: where the play sits).
User effects subclass `Effect` and pass through `simulate_recording(effects=[...])` like the built-ins; one whose
`gains` is elementwise in kp, kd may set `elementwise_gains` (floating replays then apply it once per tick).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

BIG = 1e6
"""Stand-in for 'no limit' so null limits stay finite numbers in reports and yaml."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter of an effect: name, SI unit, null value and the bounds a fit searches."""

    name: str
    unit: str
    null: str
    """Null value: a number, or a robot attribute name ("armature", "effort_limit") evaluated per joint."""
    lo: str
    hi: str


class Effect:
    """Base class; subclasses set `name`, `specs` and override the hooks they need."""

    name = "effect"
    specs: tuple[ParamSpec, ...] = ()
    whole_body = False
    stateful = False
    thread_safe = False
    """Whether replay windows with this effect may run on several threads at once (one MjData each): true where
    the hooks keep per-step state only in the `state` dict they are given, never on the instance. False by
    default, since a user effect may (the benchmark's out-of-library cogging torque keeps the last q on itself);
    the library's effects set it."""
    elementwise_gains = False
    """Whether `gains` is elementwise in kp and kd, so that a replay may apply it once to a whole window's (ticks, J)
    gains instead of every substep (the library's gain scales set it; a subclass that changes `gains` resets it)."""

    def __init__(self, robot, joints=(), **params):
        self.robot = robot
        J = robot.num_joints
        self.joints = [robot.joint_names.index(j) if isinstance(j, str) else int(j) for j in joints]
        self.params = {s.name: self._eval(s.null) for s in self.specs}
        for key, value in params.items():
            if key not in self.params:
                raise ValueError(f"effect '{self.name}' has no parameter '{key}' (has {list(self.params)})")
            value = np.broadcast_to(np.asarray(value, dtype=np.float64), (len(self.joints),))
            self.params[key][self.joints] = value
        assert all(v.shape == (J,) for v in self.params.values())

    def _eval(self, expr: str) -> np.ndarray:
        """A spec value: a float, or a robot per-joint attribute times an optional factor ("2*armature")."""
        factor, _, attr = expr.rpartition("*")
        try:
            value = float(attr) * np.ones(self.robot.num_joints)
        except ValueError:
            value = np.asarray(getattr(self.robot, attr), dtype=np.float64).copy()
        return value * (float(factor) if factor else 1.0)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi), each (num_params, J)."""
        return (np.stack([self._eval(s.lo) for s in self.specs]), np.stack([self._eval(s.hi) for s in self.specs]))

    def null_params(self) -> np.ndarray:
        return np.stack([self._eval(s.null) for s in self.specs])

    def get_vector(self) -> np.ndarray:
        return np.stack([self.params[s.name] for s in self.specs])

    def set_vector(self, values: np.ndarray) -> None:
        for s, v in zip(self.specs, values):
            self.params[s.name] = np.asarray(v, dtype=np.float64).copy()

    def joint_params(self, j: int) -> dict[str, float]:
        return {s.name: float(self.params[s.name][j]) for s in self.specs}

    def is_null(self) -> bool:
        return bool(np.allclose(self.get_vector(), self.null_params()))

    # hooks (identity by default)
    def edit_model(self, model: mujoco.MjModel, dof_ids: np.ndarray) -> None: ...
    def target(self, q_target_fn):  # returns a function of (substep times) -> targets, see plant
        return q_target_fn
    def sensed(self, q: np.ndarray, state: dict) -> np.ndarray:
        return q
    def gains(self, kp: np.ndarray, kd: np.ndarray):
        return kp, kd
    def limit(self, tau: np.ndarray, qd: np.ndarray) -> np.ndarray:
        return tau
    def reset_state(self, q: np.ndarray, state: dict) -> None: ...


class ActionDelay(Effect):
    """The motor applies the target sent delay_s earlier (transport + driver latency)."""

    name = "action_delay"
    specs = (ParamSpec("delay_s", "s", "0", "0", "0.08"),)


class KpScale(Effect):
    """The motor's stiffness differs from the commanded kp by a factor."""

    name = "kp_scale"
    specs = (ParamSpec("scale", "1", "1", "0.3", "3"),)
    elementwise_gains = True

    def gains(self, kp, kd):
        return kp * self.params["scale"], kd


class KdScale(Effect):
    """The motor's damping differs from the commanded kd by a factor."""

    name = "kd_scale"
    specs = (ParamSpec("scale", "1", "1", "0.2", "5"),)
    elementwise_gains = True

    def gains(self, kp, kd):
        return kp, kd * self.params["scale"]


class Armature(Effect):
    """Reflected rotor inertia differs from the motor table [kg m^2] (absolute value, null = table)."""

    name = "armature"
    specs = (ParamSpec("armature", "kg m^2", "armature", "0.2*armature", "6*armature"),)

    def edit_model(self, model, dof_ids):
        model.dof_armature[dof_ids] = self.params["armature"]


class ViscousFriction(Effect):
    """Joint torque -b qd the nominal plant lacks (MuJoCo joint damping, integrated implicitly)."""

    name = "viscous_friction"
    specs = (ParamSpec("b", "N m s/rad", "0", "0", "3*kd"),)

    def edit_model(self, model, dof_ids):
        model.dof_damping[dof_ids] = self.params["b"]


class CoulombFriction(Effect):
    """Dry friction of magnitude tau_c (MuJoCo frictionloss: stiction included, no chattering)."""

    name = "coulomb_friction"
    specs = (ParamSpec("tau_c", "N m", "0", "0", "0.3*effort_limit"),)

    def edit_model(self, model, dof_ids):
        model.dof_frictionloss[dof_ids] = self.params["tau_c"]


class TorqueLimit(Effect):
    """The motor saturates at tau_max below the nominal effort limit."""

    name = "torque_limit"
    specs = (ParamSpec("tau_max", "N m", "effort_limit", "0.002*effort_limit", "effort_limit"),)

    def limit(self, tau, qd):
        return np.minimum(np.maximum(tau, -self.params["tau_max"]), self.params["tau_max"])


class TorqueSpeedLimit(Effect):
    """Available torque flat to v_x1, falling linearly to zero at v_x2 (the OmniXtreme envelope)."""

    name = "torque_speed_limit"
    specs = (ParamSpec("v_x1", "rad/s", str(BIG), "0.01", str(BIG)),
             ParamSpec("v_x2", "rad/s", str(2 * BIG), "0.02", str(2 * BIG)),
             ParamSpec("tau_peak", "N m", "effort_limit", "0.002*effort_limit", "effort_limit"))

    def limit(self, tau, qd):
        p = self.params
        falloff = np.clip((p["v_x2"] - np.abs(qd)) / np.maximum(p["v_x2"] - p["v_x1"], 1e-6), 0.0, 1.0)
        lim = p["tau_peak"] * falloff
        return np.clip(tau, -lim, lim)


class PowerLimit(Effect):
    """Mechanical power |tau qd| while motoring is capped at p_max (driver current/voltage limit)."""

    name = "power_limit"
    specs = (ParamSpec("p_max", "W", str(BIG), "0.01", str(BIG)),)

    def limit(self, tau, qd):
        motoring = tau * qd > 0
        lim = self.params["p_max"] / np.maximum(np.abs(qd), 1e-6)
        return np.where(motoring, np.clip(tau, -lim, lim), tau)


class EncoderOffset(Effect):
    """The encoder reads q + offset: the PD law and the recording see the offset, the physics does not."""

    name = "encoder_offset"
    specs = (ParamSpec("offset", "rad", "0", "-0.1", "0.1"),)

    def sensed(self, q, state):
        return q + self.params["offset"]


class Backlash(Effect):
    """Gear play of total width: the motor-side position the PD law sees trails the joint by up to width/2."""

    name = "backlash"
    specs = (ParamSpec("width", "rad", "0", "0", "0.1"),)
    stateful = True

    def reset_state(self, q, state):
        state["backlash_y"] = q.copy()

    def prepare(self, q_meas: np.ndarray) -> None:
        """Run the play operator over the measured positions (T, J): where the gear sits at every tick."""
        half = 0.5 * self.params["width"]
        y = np.empty_like(q_meas)
        cur = q_meas[0].copy()
        for k in range(len(q_meas)):
            cur = np.clip(cur, q_meas[k] - half, q_meas[k] + half)
            y[k] = cur
        self._history = y

    def warm_start(self, state, tick: int) -> None:
        # a window starting mid-recording inherits the play state the measured history left, not y = q
        if getattr(self, "_history", None) is not None:
            state["backlash_y"] = self._history[tick].copy()

    def sensed(self, q, state):
        half = 0.5 * self.params["width"]
        y = np.clip(state["backlash_y"], q - half, q + half)  # play operator: y moves only when pushed
        state["backlash_y"] = y
        return y


class MassOffset(Effect):
    """A body is delta_kg heavier than modelled (payload, battery); inertia scaled with the mass."""

    name = "mass_offset"
    specs = ()
    whole_body = True

    def __init__(self, robot, joints=(), body: str = "torso_link", delta_kg: float = 0.0):
        super().__init__(robot, ())
        self.body, self.delta_kg = body, float(delta_kg)

    def edit_model(self, model, dof_ids):
        b = model.body(self.body).id
        scale = (model.body_mass[b] + self.delta_kg) / model.body_mass[b]
        model.body_mass[b] *= scale
        model.body_inertia[b] *= scale

    def is_null(self):
        return self.delta_kg == 0.0


class GroundFriction(Effect):
    """Floor sliding friction differs from the model (floating-base data only; no-op on a gantry)."""

    name = "ground_friction"
    specs = ()
    whole_body = True

    def __init__(self, robot, joints=(), mu: float | None = None):
        super().__init__(robot, ())
        self.mu = mu

    def edit_model(self, model, dof_ids):
        if self.mu is not None:
            model.geom_friction[:, 0] = self.mu

    def is_null(self):
        return self.mu is None


LIBRARY: dict[str, type[Effect]] = {cls.name: cls for cls in (
    ActionDelay, KpScale, KdScale, Armature, ViscousFriction, CoulombFriction, TorqueLimit, TorqueSpeedLimit,
    Backlash, EncoderOffset, MassOffset, GroundFriction, PowerLimit)}


for _cls in LIBRARY.values():  # every library hook keeps its per-step state in `state` (backlash's
    _cls.thread_safe = True  # `_history` is written by prepare(), before the windows run)


def make_effect(name: str, robot, joints=(), **params) -> Effect:
    if name not in LIBRARY:
        raise ValueError(f"unknown effect '{name}': the library has {sorted(LIBRARY)}")
    return LIBRARY[name](robot, joints, **params)


def group_effects(robot, items) -> list[Effect]:
    """One effect instance per name from per-joint items (anything with .effect, .joint, .params)."""
    by_name: dict[str, list] = {}
    for it in items:
        by_name.setdefault(it.effect, []).append(it)
    return [make_effect(name, robot, [it.joint for it in its],
                        **{s.name: [it.params[s.name] for it in its] for s in LIBRARY[name].specs})
            for name, its in by_name.items()]
