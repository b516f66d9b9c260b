"""`SimConfig`: everything the batched simulator needs besides the robot and the actuator model."""

from __future__ import annotations

from dataclasses import dataclass

# Model fields given a per-world leading dimension by default: what the DR presets (friction, CoM offset,
# masses, restitution via solref, joint armature/damping/friction) write. Batching a field costs only
# num_worlds copies of it; a field not listed here is shared by all worlds and `model_field()` refuses it.
#
# Defaults and why:
# * nconmax: the contact buffer is global (nconmax * num_worlds); a G1 standing flat has 28 contacts
#   (2 per capsule-plane pair x 14 foot capsules), +20 covers knees/hands/pelvis after a fall on average.
# * njmax: a hard per-world cap on constraint rows: 4 per foot contact (pyramidal cone, condim 3), 1 per
#   other contact (condim 1), 1 per limited joint, 1 per dof for frictionloss (DR may turn it on).
# * graph_conditional: a conditional node (wp.capture_while) pauses and resumes the stream capture, which
#   gives the stream a new capture id; torch then stops routing the actuator law's temporaries into the
#   graph's private pool (unsafe or a failed capture). With thousands of worlds some world nearly always
#   needs every iteration anyway, so the early exit saves little. Eager runs may enable it.
DEFAULT_RANDOMIZED_FIELDS: tuple[str, ...] = (
    "geom_friction",
    "geom_solref",
    "body_mass",
    "body_ipos",
    "body_inertia",
    "dof_armature",
    "dof_damping",
    "dof_frictionloss",
)


@dataclass
class SimConfig:
    """Batched MuJoCo-Warp simulation settings (one instance per Simulator)."""

    num_worlds: int = 64
    """Number of parallel worlds (leading dimension of every tensor)."""
    device: str = "cpu"
    """Torch/Warp device: "cpu" (tests, eager) or "cuda:0" (training, CUDA-graph captured)."""
    physics_dt: float = 0.005
    """Physics time step [s] (MjModel.opt.timestep)."""
    decimation: int = 4
    """Physics substeps per control step (control dt = physics_dt * decimation = 0.02 s, 50 Hz)."""
    iterations: int = 10
    """Newton solver iterations (10, as mjlab/BeyondMimic tracking: enough at dt 5 ms with warm start)."""
    ls_iterations: int = 20
    """Line-search iterations per solver iteration (20, as mjlab/BeyondMimic tracking)."""
    nconmax: int | None = None
    """Contacts per world (buffer shared by all worlds); None: 2 per foot capsule + 20 (= 48 for the G1)."""
    njmax: int | None = None
    """Constraint rows per world; None: 4 per foot contact + 20 + limited joints + nv (= 208 for the G1)."""
    randomized_fields: tuple[str, ...] = DEFAULT_RANDOMIZED_FIELDS
    """mujoco_warp Model fields with a per-world leading dim (put_model batch_sizes); see model_field()."""
    use_cuda_graph: bool | None = None
    """Capture step/reset/forward as CUDA graphs. None: on for CUDA devices, off on CPU (always eager)."""
    graph_conditional: bool = False
    """Solver early exit via CUDA conditional nodes; forced off under torch capture (see cuda_graph.py)."""
    max_qvel: float = 1.0e3
    """|qvel| above this (rad/s or m/s) counts as a blown-up world, like a NaN, and resets it."""
    default_root_height: float | None = None
    """Root height of the default pose; None: the lowest geom of the q0 pose just touches z = 0."""
    refresh_kinematics: bool = True
    """Rerun kinematics + com_vel after the loop so xpos/xquat/cvel match the final qpos/qvel (not stale)."""
    sensors: bool = False
    """Evaluate the MJCF's sensors (pelvis IMU, subtree angular momentum) every substep. Nothing in the env
    reads sensordata and the accelerometer forces the post-constraint RNE pass, so they are off
    (mjDSBL_SENSOR; the dynamics are unchanged); the CPU deploy plant compiles its own model with them."""
    jacobian: str = "auto"
    """Constraint Jacobian layout: "auto" (mujoco_warp: sparse when nv > 32, i.e. sparse for the G1's 35
    dofs), "dense" or "sparse". Same physics, different kernels; which is faster is a GPU benchmark question."""
    warn_solver_iterations: bool = False
    """Print mujoco_warp's 'solver / linesearch iterations limit reached' warnings (frequent with a fixed
    10 / 20 iteration budget when robots fall; the budget is a deliberate speed setting)."""

    def __post_init__(self) -> None:
        if self.num_worlds < 1:
            raise ValueError(f"SimConfig.num_worlds must be >= 1, got {self.num_worlds}")
        if self.physics_dt <= 0:
            raise ValueError(f"SimConfig.physics_dt must be > 0, got {self.physics_dt}")
        if self.decimation < 1:
            raise ValueError(f"SimConfig.decimation must be >= 1, got {self.decimation}")
        if self.iterations < 1 or self.ls_iterations < 1:
            raise ValueError("SimConfig.iterations and ls_iterations must be >= 1")
        if self.jacobian not in ("auto", "dense", "sparse"):
            raise ValueError(f"SimConfig.jacobian must be 'auto', 'dense' or 'sparse', got {self.jacobian!r}")
        self.randomized_fields = tuple(self.randomized_fields)

    @property
    def control_dt(self) -> float:
        return self.physics_dt * self.decimation
