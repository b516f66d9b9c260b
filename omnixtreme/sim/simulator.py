"""Batched MuJoCo-Warp simulator: N worlds, the actuator law inside the decimation loop, torch views.

Data flow per control step (`step()`): decimation x [tau = actuator.torque(q, qd, q_target, tau_ff);
ctrl = tau (29 gear-1 torque motors); mujoco_warp.step], then NaN/overflow check + default-pose reset of
bad worlds, then a kinematics refresh. On CUDA this whole sequence is ONE CUDA graph (see cuda_graph.py);
on CPU it runs eagerly. All state tensors are zero-copy torch views of the Warp arrays: write them in
place (`copy_`, slicing assignment), never rebind them, so captured graphs stay valid.
"""

from __future__ import annotations

from contextlib import contextmanager

import logging
import math
import os
import re
import time
from typing import Sequence

import mujoco
import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp

from omnixtreme.actuators.base import ActuatorModel
from omnixtreme.robot import RobotConfig
from omnixtreme.sim.config import SimConfig
from omnixtreme.sim.cuda_graph import capture_or_none, cuda_graph_supported

log = logging.getLogger(__name__)

# Model fields derived from randomisable ones by `set_const()`; batched along with their source so the
# recomputed constants can differ per world.
_DERIVED_FIELDS: dict[str, tuple[str, ...]] = {
    "body_mass": ("body_subtreemass", "body_invweight0", "dof_invweight0"),
    "body_inertia": ("body_invweight0", "dof_invweight0"),
    "body_ipos": ("body_invweight0", "dof_invweight0"),
    "dof_armature": ("body_invweight0", "dof_invweight0"),
}

_FREE_NQ, _FREE_NV = 7, 6


def _round_up(x: int, multiple: int = 16) -> int:
    return int(math.ceil(x / multiple) * multiple)


def _init_warp() -> None:
    # Per-module load/compile messages would flood test and training logs (hundreds of modules);
    # OMNIXTREME_WARP_VERBOSE=1 keeps them. Kernels are cached on disk (WARP_CACHE_PATH or ~/.cache/warp).
    if not os.environ.get("OMNIXTREME_WARP_VERBOSE"):
        wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)
    wp.init()


def _batchable_fields() -> set[str]:
    import dataclasses

    from mujoco_warp._src import types as mjw_types

    out = set()
    for f in dataclasses.fields(mjw_types.Model):
        shape = getattr(f.type, "shape", ())
        if shape and shape[0] == "*":
            out.add(f.name)
    return out


class Simulator:
    """`num_worlds` G1 worlds on mujoco_warp with the actuator law applied every physics substep."""

    def __init__(self, robot: RobotConfig, actuator: ActuatorModel, cfg: SimConfig):
        _init_warp()
        self.robot = robot
        self.actuator = actuator
        self.cfg = cfg
        self.num_worlds = N = cfg.num_worlds
        self.device = torch.device(cfg.device)
        if self.device.type == "cuda" and self.device.index is None:
            self.device = torch.device("cuda", torch.cuda.current_device())
        self.wp_device = wp.get_device(str(self.device))
        if actuator.num_worlds != N:
            raise ValueError(f"actuator was built for {actuator.num_worlds} worlds, SimConfig.num_worlds is {N}")

        # ---- host model ----
        mjm = robot.compile_model()
        for model in (actuator, getattr(actuator, "inner", None)):  # e.g. identified armature (model edits)
            if hasattr(model, "edit_model"):
                model.edit_model(mjm)
        mjm.opt.timestep = cfg.physics_dt
        mjm.opt.iterations = cfg.iterations
        mjm.opt.ls_iterations = cfg.ls_iterations
        if not cfg.sensors:
            mjm.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_SENSOR
        mjm.opt.jacobian = {"auto": mujoco.mjtJacobian.mjJAC_AUTO, "dense": mujoco.mjtJacobian.mjJAC_DENSE,
                            "sparse": mujoco.mjtJacobian.mjJAC_SPARSE}[cfg.jacobian]
        self.mj_model = mjm
        self._check_layout(mjm)
        self.nq, self.nv, self.nu, self.nbody, self.ngeom = mjm.nq, mjm.nv, mjm.nu, mjm.nbody, mjm.ngeom
        self.num_joints = robot.num_joints

        self.default_root_height = (
            float(cfg.default_root_height) if cfg.default_root_height is not None else self._standing_height(mjm)
        )
        mjd = mujoco.MjData(mjm)
        mjd.qpos[:] = self._default_qpos_np()
        mujoco.mj_forward(mjm, mjd)
        self.mj_data = mjd

        # ---- device model/data ----
        self.randomized_fields = self._resolve_randomized_fields(cfg.randomized_fields)
        self.nconmax = cfg.nconmax if cfg.nconmax is not None else self.default_nconmax(mjm)
        self.njmax = cfg.njmax if cfg.njmax is not None else self.default_njmax(mjm)
        self.use_cuda_graph = self._want_cuda_graph()
        with wp.ScopedDevice(self.wp_device):
            self.wp_model = mjw.put_model(mjm, batch_sizes={f: N for f in self.randomized_fields})
            self.wp_model.opt.graph_conditional = bool(cfg.graph_conditional) and not self.use_cuda_graph
            if cfg.graph_conditional and self.use_cuda_graph:
                log.warning("SimConfig.graph_conditional ignored: conditional nodes cannot share a torch graph")
            if not cfg.warn_solver_iterations:
                self.wp_model.opt.warn_overflow = int(self.wp_model.opt.warn_overflow) & ~(
                    int(mjw.OverflowType.LS_ITERATIONS) | int(mjw.OverflowType.ITERATIONS))
            self.wp_data = mjw.put_data(mjm, mjd, nworld=N, nconmax=self.nconmax, njmax=self.njmax)
        wp.synchronize_device(self.wp_device)
        self._make_views()

        # ---- buffers the env writes / reads (static storage: graph-safe) ----
        dev = self.device
        self.q_target = robot.tensor("q0", dev).expand(N, -1).clone()
        self.tau_ff = torch.zeros(N, self.num_joints, device=dev)
        self.bad_world_mask = torch.zeros(N, dtype=torch.bool, device=dev)
        self.nan_resets = torch.zeros((), dtype=torch.long, device=dev)
        self.default_qpos = torch.as_tensor(self._default_qpos_np(), dtype=torch.float32, device=dev)
        self.default_qvel = torch.zeros(self.nv, dtype=torch.float32, device=dev)
        self._reset_mask = torch.zeros(N, dtype=torch.bool, device=dev)
        self._reset_qpos = self.default_qpos.expand(N, -1).clone()
        self._reset_qvel = torch.zeros(N, self.nv, device=dev)
        ncon = self._con_dist.shape[0]
        self._con_index32 = torch.arange(ncon, device=dev, dtype=torch.int32)  # int32 like Warp's arrays: no casts
        self._one_f32 = torch.ones((), device=dev)
        # One dump slot per (contact slot, geom side) after the N * ngeom flags: the unused contact slots (most
        # of the nconmax per world) write there without all hitting one address (atomics on a single address
        # serialise on a GPU; here every write has its own address).
        self._con_dump = (N * self.ngeom + torch.arange(2 * ncon, device=dev, dtype=torch.int32)).view(ncon, 2)
        self._bk_cache: tuple[torch.Tensor, torch.Tensor] | None = None  # (ids, root ids) of body_kinematics

        # ---- CUDA graphs ----
        self._step_graph = self._reset_graph = self._reset_poses_graph = self._forward_graph = None
        self._inline = False
        self._eager_stream = None
        if self.device.type == "cuda":
            # Eager CUDA work (fallback, setup) runs torch and Warp on one stream: Warp's own.
            self._eager_stream = wp.stream_to_torch(self.wp_device)
        if self.use_cuda_graph:
            self._capture_graphs()
        # Known state after warm-up/capture: every world at the default pose.
        self.reset()

    # ------------------------------------------------------------------ setup helpers
    def _check_layout(self, mjm: mujoco.MjModel) -> None:
        src = f"{self.robot.mjcf}"
        if mjm.njnt < 1 or mjm.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError(f"{src}: the first joint must be the root free joint")
        if mjm.nq != _FREE_NQ + self.robot.num_joints or mjm.nv != _FREE_NV + self.robot.num_joints:
            raise ValueError(f"{src}: expected nq={_FREE_NQ + self.robot.num_joints}, got nq={mjm.nq} nv={mjm.nv}")
        if mjm.nu != self.robot.num_joints:
            raise ValueError(f"{src}: expected one actuator per joint ({self.robot.num_joints}), got {mjm.nu}")
        for i in range(mjm.nu):
            jid = mjm.actuator_trnid[i, 0]
            if (
                mjm.actuator_trntype[i] != mujoco.mjtTrn.mjTRN_JOINT
                or mjm.joint(jid).name != self.robot.joint_names[i]
                or not np.allclose(mjm.actuator_gear[i], [1, 0, 0, 0, 0, 0])
                or mjm.actuator_gaintype[i] != mujoco.mjtGain.mjGAIN_FIXED
                or mjm.actuator_biastype[i] != mujoco.mjtBias.mjBIAS_NONE
                or mjm.actuator_gainprm[i, 0] != 1.0
            ):
                raise ValueError(
                    f"{src}: actuator {i} ({mjm.actuator(i).name}) must be a gear-1 torque motor on joint "
                    f"{self.robot.joint_names[i]} (the actuator law writes ctrl = tau)"
                )

    def _default_qpos_np(self) -> np.ndarray:
        q = np.zeros(self.mj_model.nq)
        q[2] = getattr(self, "default_root_height", 0.793)
        q[3] = 1.0
        q[_FREE_NQ:] = self.robot.q0
        return q

    def _standing_height(self, mjm: mujoco.MjModel) -> float:
        """Root height at which the lowest robot geom of the q0 pose touches the floor (z = 0)."""
        d = mujoco.MjData(mjm)
        z0 = 1.0
        d.qpos[:] = 0.0
        d.qpos[2], d.qpos[3] = z0, 1.0
        d.qpos[_FREE_NQ:] = self.robot.q0
        mujoco.mj_kinematics(mjm, d)
        lowest = np.inf
        for g in range(mjm.ngeom):
            if mjm.geom_bodyid[g] == 0:
                continue  # world geoms (floor)
            pos, axis, size = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3)[:, 2], mjm.geom_size[g]
            gtype = mjm.geom_type[g]
            if gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
                low = pos[2] - size[0]
            elif gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
                low = pos[2] - abs(axis[2]) * size[1] - size[0]
            else:
                low = pos[2] - mjm.geom_rbound[g]
            lowest = min(lowest, low)
        return float(z0 - lowest)

    @staticmethod
    def default_nconmax(mjm: mujoco.MjModel) -> int:
        """2 contacts per foot capsule (capsule-plane) + 20 for knees, hands, pelvis after a fall."""
        feet = sum(1 for g in range(mjm.ngeom) if "foot" in (mjm.geom(g).name or ""))
        return _round_up(2 * feet + 20)

    @staticmethod
    def default_njmax(mjm: mujoco.MjModel) -> int:
        """Rows: 4 per foot contact (pyramidal condim 3), 1 per other contact, 1 per limited joint and dof."""
        feet = sum(1 for g in range(mjm.ngeom) if "foot" in (mjm.geom(g).name or ""))
        limited = int(np.sum(mjm.jnt_limited))
        return _round_up(4 * 2 * feet + 20 + limited + mjm.nv)

    def _resolve_randomized_fields(self, fields: Sequence[str]) -> tuple[str, ...]:
        batchable = _batchable_fields()
        out: list[str] = []
        for f in fields:
            if f not in batchable:
                raise ValueError(
                    f"SimConfig.randomized_fields: '{f}' is not a per-world (batchable) mujoco_warp Model field"
                )
            for name in (f, *_DERIVED_FIELDS.get(f, ())):
                if name not in out:
                    out.append(name)
        return tuple(out)

    def _want_cuda_graph(self) -> bool:
        if self.device.type != "cuda":
            if self.cfg.use_cuda_graph:
                log.warning("SimConfig.use_cuda_graph ignored on %s: CPU runs eagerly", self.device)
            return False
        if self.cfg.use_cuda_graph is False:
            return False
        ok, why = cuda_graph_supported(self.device)
        if not ok:
            log.warning("CUDA graphs disabled: %s; running eagerly", why)
        return ok

    def _make_views(self) -> None:
        d = self.wp_data
        t = wp.to_torch
        self.qpos = t(d.qpos)  # (N, nq)
        self.qvel = t(d.qvel)  # (N, nv)
        self.joint_pos = self.qpos[:, _FREE_NQ:]
        self.joint_vel = self.qvel[:, _FREE_NV:]
        self.root_pos = self.qpos[:, 0:3]
        self.root_quat = self.qpos[:, 3:7]
        self.root_lin_vel_w = self.qvel[:, 0:3]  # free joint: linear velocity in the world frame
        self.root_ang_vel_b = self.qvel[:, 3:6]  # free joint: angular velocity in the body frame
        self.body_pos_w = t(d.xpos)  # (N, nbody, 3)
        self.body_quat_w = t(d.xquat)  # (N, nbody, 4) wxyz
        self.ctrl = t(d.ctrl)  # (N, nu)
        self.applied_torque = self.ctrl  # gear-1 motors without ctrlrange: actuator force == ctrl == tau
        self.cvel = t(d.cvel)  # (N, nbody, 6) [ang, lin] at subtree_com of the body's root
        self.subtree_com = t(d.subtree_com)  # (N, nbody, 3)
        self.xfrc_applied = t(d.xfrc_applied)  # (N, nbody, 6) external wrench (pushes)
        self.qfrc_applied = t(d.qfrc_applied)
        self._qacc_warmstart = t(d.qacc_warmstart)
        self._qacc = t(d.qacc)
        self._act = t(d.act) if self.mj_model.na > 0 else None
        self._time = t(d.time)
        self._nacon = t(d.nacon)
        self._con_dist = t(d.contact.dist)
        self._con_geom = t(d.contact.geom).view(-1, 2)
        self._con_world = t(d.contact.worldid)
        self._body_rootid = torch.as_tensor(self.mj_model.body_rootid, dtype=torch.long, device=self.device)

    # ------------------------------------------------------------------ the captured bodies
    def _wp_scope(self):
        """Warp device + stream for eager work (torch shares Warp's stream on CUDA)."""
        return _WarpScope(self)

    def _substeps(self) -> None:
        into = getattr(self.actuator, "torque_into", None)  # torque straight into ctrl (ActuatorModel)
        for _ in range(self.cfg.decimation):
            if into is not None:
                into(self.ctrl, self.joint_pos, self.joint_vel, self.q_target, self.tau_ff)
            else:
                self.ctrl.copy_(self.actuator.torque(self.joint_pos, self.joint_vel, self.q_target, self.tau_ff))
            mjw.step(self.wp_model, self.wp_data)

    def _write_state(self, mask: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        """Masked state write + clearing of per-world dynamic state; only static-shape ops (graph-safe)."""
        m = mask.unsqueeze(-1)
        torch.where(m, qpos, self.qpos, out=self.qpos)  # elementwise, out aliases an input exactly: safe
        torch.where(m, qvel, self.qvel, out=self.qvel)
        self.ctrl.masked_fill_(m, 0.0)
        self._qacc_warmstart.masked_fill_(m, 0.0)
        self._qacc.masked_fill_(m, 0.0)
        self.qfrc_applied.masked_fill_(m, 0.0)
        self.xfrc_applied.masked_fill_(m.unsqueeze(-1), 0.0)
        self._time.masked_fill_(mask, 0.0)
        if self._act is not None:
            self._act.masked_fill_(m, 0.0)
        self.actuator.reset(mask)

    def _kinematics(self) -> None:
        """Body poses (xpos/xquat), subtree CoM and cvel from the current qpos/qvel, all worlds."""
        mjw.fwd_kinematics(self.wp_model, self.wp_data)
        mjw.com_vel(self.wp_model, self.wp_data)

    def _check_bad_worlds(self) -> None:
        # |qvel| <= max is False for NaN and inf too, so one comparison covers qvel's three checks.
        bad = ~(torch.isfinite(self.qpos).all(dim=1) & (self.qvel.abs() <= self.cfg.max_qvel).all(dim=1))
        self.bad_world_mask.copy_(bad)
        self.nan_resets.add_(bad.sum())
        self._write_state(bad, self.default_qpos.expand_as(self.qpos), self.default_qvel.expand_as(self.qvel))

    def _step_body(self) -> None:
        self._substeps()
        self._check_bad_worlds()
        if self.cfg.refresh_kinematics:
            self._kinematics()

    def _poses(self) -> None:
        """Body / geom / site frames (xpos, xquat, xmat, ...) from qpos only: no subtree CoM, cinert, cdof, cvel."""
        mjw.kinematics(self.wp_model, self.wp_data)

    def _com(self) -> None:
        """What _kinematics adds to _poses: subtree CoM, cinert, cdof (and the rest of fwd_kinematics), cvel."""
        mjw.com_pos(self.wp_model, self.wp_data)
        mjw.camlight(self.wp_model, self.wp_data)
        mjw.flex(self.wp_model, self.wp_data)
        mjw.tendon(self.wp_model, self.wp_data)
        mjw.com_vel(self.wp_model, self.wp_data)

    def _reset_body(self) -> None:
        self._write_state(self._reset_mask, self._reset_qpos, self._reset_qvel)
        self._kinematics()

    def _reset_poses_body(self) -> None:
        self._write_state(self._reset_mask, self._reset_qpos, self._reset_qvel)
        self._poses()

    def _forward_body(self) -> None:
        mjw.forward(self.wp_model, self.wp_data)

    def _capture_graphs(self) -> None:
        t0 = time.perf_counter()
        self._reset_mask.fill_(True)
        self._step_graph = capture_or_none(self._step_body, self.device, "Simulator.step (decimation loop)")
        self._reset_graph = capture_or_none(self._reset_body, self.device, "Simulator.reset")
        self._reset_poses_graph = capture_or_none(self._reset_poses_body, self.device, "Simulator.reset(com=False)")
        self._forward_graph = capture_or_none(self._forward_body, self.device, "Simulator.forward")
        self.nan_resets.zero_()
        self.bad_world_mask.zero_()
        captured = [g.name for g in (self._step_graph, self._reset_graph, self._forward_graph) if g is not None]
        log.info("captured CUDA graphs %s in %.1f s", captured, time.perf_counter() - t0)

    # ------------------------------------------------------------------ public API
    @property
    def graphs_captured(self) -> dict[str, bool]:
        return {
            "step": self._step_graph is not None,
            "reset": self._reset_graph is not None,
            "forward": self._forward_graph is not None,
        }

    @contextmanager
    def inline(self):
        """Run step/reset/forward bodies directly on the current stream, without their own graphs or
        stream switches: for an outer capture (e.g. the whole env step in one CUDA graph) that records them."""
        previous = self._inline
        self._inline = True
        try:
            yield self
        finally:
            self._inline = previous

    def step(self) -> None:
        """One control step: decimation x (actuator law -> ctrl -> mjw.step), NaN check, kinematics."""
        if self._inline:
            self._step_body()
        elif self._step_graph is not None:
            self._step_graph.replay()
        else:
            with self._wp_scope():
                self._step_body()

    def reset(
        self,
        mask: torch.Tensor | None = None,
        qpos: torch.Tensor | None = None,
        qvel: torch.Tensor | None = None,
        com: bool = True,
    ) -> None:
        """Write qpos/qvel (full (N, nq)/(N, nv) tensors; rows outside `mask` are ignored) into the masked
        worlds (None: all), clear their ctrl/warm start/applied forces/actuator state, run kinematics.
        qpos None: default pose; qvel None: zeros.
        com=False: only the frames (body_pos_w, body_quat_w, geom / site frames) are recomputed; subtree_com,
        cvel (body velocities), cinert, cdof (and camera / light / tendon kinematics) keep their pre-reset
        values until the next step or `com_kinematics()` (a step recomputes everything from qpos / qvel)."""
        N = self.num_worlds
        graph = self._reset_graph if com else self._reset_poses_graph
        kin = self._kinematics if com else self._poses
        if mask is not None:
            mask = torch.as_tensor(mask, device=self.device)
            if mask.dtype != torch.bool:  # world indices
                ids = mask.long()
                mask = torch.zeros(N, dtype=torch.bool, device=self.device)
                mask[ids] = True
            if mask.shape != (N,):
                raise ValueError(f"reset mask must have shape ({N},), got {tuple(mask.shape)}")
        if qpos is not None and qpos.shape != (N, self.nq):
            raise ValueError(f"reset qpos must have shape ({N}, {self.nq}), got {tuple(qpos.shape)}")
        if qvel is not None and qvel.shape != (N, self.nv):
            raise ValueError(f"reset qvel must have shape ({N}, {self.nv}), got {tuple(qvel.shape)}")
        if self._inline or graph is None:
            # Run the body on the given tensors: the staging buffers only exist for the reset graph, which
            # reads them (inline, i.e. inside an outer capture such as the env step, or eager: 3 copies saved).
            mask = self._reset_mask.fill_(True) if mask is None else mask
            qpos = self.default_qpos.expand(N, -1) if qpos is None else qpos.to(self.device, self.qpos.dtype)
            qvel = self.default_qvel.expand(N, -1) if qvel is None else qvel.to(self.device, self.qvel.dtype)
            if self._inline:
                self._write_state(mask, qpos, qvel)
                kin()
            else:
                with self._wp_scope():
                    self._write_state(mask, qpos, qvel)
                    kin()
            return
        if mask is None:
            self._reset_mask.fill_(True)
        else:
            self._reset_mask.copy_(mask)
        if qpos is None:
            self._reset_qpos.copy_(self.default_qpos.expand(N, -1))
        else:
            self._reset_qpos.copy_(qpos)
        if qvel is None:
            self._reset_qvel.zero_()
        else:
            self._reset_qvel.copy_(qvel)
        graph.replay()

    def forward(self) -> None:
        """Full mujoco_warp forward (kinematics, contacts, constraint forces) for all worlds, no integration."""
        if self._inline:
            self._forward_body()
        elif self._forward_graph is not None:
            self._forward_graph.replay()
        else:
            with self._wp_scope():
                self._forward_body()

    def com_kinematics(self) -> None:
        """Recompute subtree CoM, cinert, cdof and cvel from the current frames and qvel, all worlds (eager):
        completes a `reset(com=False)` for readers of body velocities outside a step."""
        with self._wp_scope():
            self._com()

    def kinematics(self) -> None:
        """Recompute body poses and cvel from qpos/qvel for all worlds (eager; step/reset already do it)."""
        with self._wp_scope():
            self._kinematics()

    def set_const(self) -> None:
        """Recompute derived model constants (subtree mass, invweight0) after editing masses/inertias/armature.
        Not graph-captured: call it from startup/reset-time DR, not every step."""
        with self._wp_scope():
            mjw.set_const(self.wp_model, self.wp_data)

    def body_lin_vel_w(self, ids) -> torch.Tensor:
        """Linear velocity of the body origins in the world frame, (N, len(ids), 3)."""
        ids = self._as_ids(ids)
        cvel = self.cvel[:, ids]
        offset = self.body_pos_w[:, ids] - self.subtree_com[:, self._body_rootid[ids]]
        # cvel's linear part is the velocity of the point at the root's subtree CoM: shift to the origin.
        return cvel[..., 3:6] + torch.cross(cvel[..., 0:3], offset, dim=-1)

    def body_kinematics(self, ids) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(pos, quat, lin vel, ang vel) of the bodies `ids` in the world frame, each (N, len(ids), .): the
        same values as body_pos_w[:, ids], body_quat_w[:, ids], body_lin_vel_w(ids), body_ang_vel_w(ids),
        with one gather per source buffer (the env's per-step state)."""
        ids = self._as_ids(ids)
        cache = self._bk_cache
        if cache is None or cache[0] is not ids:
            cache = self._bk_cache = (ids, self._body_rootid[ids])
        # index_select: the same gathers as [:, ids] with a cheaper kernel (no advanced-indexing setup)
        pos, quat = self.body_pos_w.index_select(1, ids), self.body_quat_w.index_select(1, ids)
        cvel = self.cvel.index_select(1, ids)
        offset = pos - self.subtree_com.index_select(1, cache[1])
        lin = cvel[..., 3:6] + torch.cross(cvel[..., 0:3], offset, dim=-1)
        return pos, quat, lin, cvel[..., 0:3]

    def body_ang_vel_w(self, ids) -> torch.Tensor:
        """Angular velocity of the bodies in the world frame, (N, len(ids), 3)."""
        return self.cvel[:, self._as_ids(ids), 0:3]

    def geom_in_contact(self) -> torch.Tensor:
        """(N, ngeom) bool: geom is part of an active contact (dist < 0) in its world. No host sync."""
        return self.geom_contact_indicator() > 0

    def geom_contact_indicator(self) -> torch.Tensor:
        """(N, ngeom) float32: 1 where a geom is part of an active contact (dist < 0) in its world, else 0 (a
        fresh tensor; no host sync). Index math in int32 (Warp's dtype: no int64 casts); one index_put_ of ones:
        a geom in several contacts is written 1 several times (order-independent), plain stores, no atomics,
        and every unused contact slot (most of nconmax) writes to its own dump address, not all to one."""
        ng, n = self.ngeom, self.num_worlds
        valid = (self._con_index32 < self._nacon) & (self._con_dist < 0)
        g = self._con_geom  # (ncon, 2) int32: both geoms of every contact at once
        slot = ((self._con_world * ng).unsqueeze(-1) + g).clamp_(0, n * ng - 1)  # in range whatever the slot
        flat = torch.where(valid.unsqueeze(-1) & (g >= 0), slot, self._con_dump)  # invalid: own dump slot
        out = torch.zeros(n * ng + self._con_dump.numel(), device=self.device)
        out.index_put_((flat.view(-1),), self._one_f32)
        return out[:n * ng].view(n, ng)

    def contact_count(self) -> torch.Tensor:
        """Total number of contacts over all worlds (1,) int32 view; > nconmax*N means dropped contacts."""
        return self._nacon

    def body_id(self, name: str) -> int:
        bid = mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, name)
        if bid < 0:
            raise KeyError(f"{self.robot.mjcf}: no body named '{name}'")
        return bid

    def body_ids(self, names: Sequence[str]) -> list[int]:
        return [self.body_id(n) for n in names]

    def geom_ids(self, pattern: str) -> list[int]:
        """Ids of the geoms whose name fully matches the regex `pattern`."""
        rx = re.compile(pattern)
        names = [self.mj_model.geom(g).name or "" for g in range(self.ngeom)]
        return [g for g, name in enumerate(names) if name and rx.fullmatch(name)]

    def model_field(self, name: str) -> torch.Tensor:
        """Zero-copy (N, ...) view of a per-world model field; write it in place (graph stays valid)."""
        if name not in self.randomized_fields:
            raise KeyError(
                f"model field '{name}' is not per-world: add it to SimConfig.randomized_fields "
                f"(now {list(self.randomized_fields)})"
            )
        return wp.to_torch(getattr(self.wp_model, name))

    def default_model_field(self, name: str) -> torch.Tensor:
        """The compiled (un-randomised) value of a model field from the host MjModel, as a float32 tensor."""
        return torch.as_tensor(np.asarray(getattr(self.mj_model, name)), dtype=torch.float32, device=self.device)

    def raw_physics_benchmark(self, num_steps: int = 200, warmup: int = 10) -> dict:
        """Plain mjw.step loop on the current state (see omnixtreme.sim.bench.raw_physics_benchmark)."""
        from omnixtreme.sim.bench import raw_step_benchmark

        return raw_step_benchmark(self, num_steps, warmup)

    # ------------------------------------------------------------------ helpers
    def _as_ids(self, ids) -> torch.Tensor:
        if isinstance(ids, torch.Tensor):
            return ids.to(self.device, torch.long)
        if isinstance(ids, int):
            ids = [ids]
        return torch.as_tensor(list(ids), dtype=torch.long, device=self.device)


class _WarpScope:
    """Eager execution scope: Warp device; on CUDA torch and Warp both on Warp's stream, ordered with the
    caller's torch stream on entry and exit."""

    def __init__(self, sim: Simulator):
        self.sim = sim
        self._ctx = []

    def __enter__(self):
        sim = self.sim
        dev = wp.ScopedDevice(sim.wp_device)
        dev.__enter__()
        self._ctx.append(dev)
        if sim._eager_stream is not None:
            self._caller = torch.cuda.current_stream(sim.device)
            sim._eager_stream.wait_stream(self._caller)
            ts = torch.cuda.stream(sim._eager_stream)
            ts.__enter__()
            self._ctx.append(ts)
        return self

    def __exit__(self, *exc):
        while self._ctx:
            self._ctx.pop().__exit__(*exc)
        if self.sim._eager_stream is not None:
            self._caller.wait_stream(self.sim._eager_stream)
        return False
