"""Multiple-shooting replay: reset the sim to the measured state at each window start, run open loop.

Open-loop replay of a whole recording drifts (and a floating humanoid falls); resetting every window keeps
the prediction error a local, per-window measure of the model error. Windows run on a small thread pool
(MuJoCo releases the GIL inside mj_step), each thread with its own MjData.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import mujoco
import numpy as np

from omnixtreme.mismatch.effects import ActionDelay, EncoderOffset, Effect
from omnixtreme.mismatch.plant import Plant
from omnixtreme.mismatch.recording import Recording


@dataclass
class ReplayConfig:
    """How a recording is cut into shooting windows."""

    window_s: float = 1.0
    """Length of one open-loop window [s]."""
    threads: int | None = None
    """Worker threads (one MjData each); None: the replayer's default (gantry 1: without contacts mj_step is
    cheap and the numpy PD law, which holds the GIL, dominates; floating `floating.REPLAY_THREADS`)."""
    max_windows: int | None = None
    """At most this many windows, spread evenly over the recording (None: all; floating replay only, see
    `DiagnoseConfig.floating_max_windows`)."""


@dataclass
class ReplayResult:
    """Predictions and measurements for ticks 1..W of every window, (num_windows, W, J)."""

    q_pred: np.ndarray
    qd_pred: np.ndarray
    q_meas: np.ndarray
    qd_meas: np.ndarray

    @property
    def res_q(self) -> np.ndarray:
        return self.q_pred - self.q_meas

    @property
    def res_qd(self) -> np.ndarray:
        return self.qd_pred - self.qd_meas


def window_starts(rec: Recording, window_ticks: int, max_windows: int | None = None) -> np.ndarray:
    """Start ticks of back-to-back windows; with `max_windows`, that many of them spread evenly (first and last
    kept) where there are more."""
    starts = np.arange(0, rec.num_ticks - window_ticks, window_ticks)
    if max_windows is None or len(starts) <= max_windows:
        return starts
    return starts[np.unique(np.round(np.linspace(0, len(starts) - 1, max(1, max_windows))).astype(int))]


def window_ticks(starts: np.ndarray, window_ticks: int) -> np.ndarray:
    """Sorted ticks whose one-tick step lies inside a window (k0 .. k0 + W - 1 of every start k0)."""
    return np.unique(starts[:, None] + np.arange(window_ticks)[None])


def effect_delay(effects: list[Effect], J: int) -> np.ndarray:
    return sum((e.params["delay_s"] for e in effects if isinstance(e, ActionDelay)), np.zeros(J))


def sensor_offset(effects: list[Effect], J: int) -> np.ndarray:
    return sum((e.params["offset"] for e in effects if isinstance(e, EncoderOffset)), np.zeros(J))


def threads_ok(plant: Plant, effects: list[Effect]) -> bool:
    """Whether windows may run on several threads at once: every effect keeps its per-step state in the
    `state` dict (`Effect.thread_safe`), and the motor law is the numpy one (a torch actuator module keeps its
    gains on itself between set_gains and torque)."""
    return getattr(plant, "_torch_actuator", None) is None and all(e.thread_safe for e in effects)


class Replayer:
    """Replays one recording under any effect set; caches what does not depend on the effects."""

    def __init__(self, plant: Plant, rec: Recording, cfg: ReplayConfig | None = None):
        self.plant, self.rec, self.cfg = plant, rec, cfg or ReplayConfig()
        self.W = max(1, int(round(self.cfg.window_s / rec.control_dt)))
        self.starts = window_starts(rec, self.W)
        if len(self.starts) == 0:
            raise ValueError(f"{rec.source}: recording shorter than one replay window ({self.cfg.window_s} s)")
        self.tau_ff = rec.get("tau_ff") if rec.get("tau_ff") is not None else np.zeros_like(rec.q)
        self._datas = [mujoco.MjData(plant.model) for _ in range(max(1, self.cfg.threads or 1))]
        self._pool = ThreadPoolExecutor(len(self._datas)) if len(self._datas) > 1 else None
        idx = self.starts[:, None] + np.arange(1, self.W + 1)[None]
        self.q_meas, self.qd_meas = rec.q[idx], rec.qd[idx]

    def run(self, effects: list[Effect] = (), windows: np.ndarray | None = None) -> ReplayResult:
        """Replay the chosen windows (indices into self.starts; all by default)."""
        effects = [e for e in effects if not e.is_null()]
        windows = np.arange(len(self.starts)) if windows is None else np.asarray(windows)
        plant, rec, J, d = self.plant, self.rec, self.rec.q.shape[1], self.plant.cfg.decimation
        plant.apply_model_edits(effects)
        targets = plant.substep_targets(rec.t, rec.q_target, effect_delay(effects, J))
        offset = sensor_offset(effects, J)  # the encoder reads true + offset: the physics starts at meas - offset
        for e in effects:
            if hasattr(e, "prepare"):
                e.prepare(rec.q - offset)
        chunks = np.array_split(windows, len(self._datas))

        def work(args):
            data, wins = args
            out = []
            for w in wins:
                k0 = self.starts[w]
                sl = slice(k0, k0 + self.W)
                q, qd = plant.simulate(data, rec.q[k0] - offset, rec.qd[k0], targets[k0 * d:(k0 + self.W) * d],
                                       rec.kp[sl], rec.kd[sl], self.tau_ff[sl], effects, d, start_tick=k0)
                out.append((q + offset, qd))
            return out

        jobs = list(zip(self._datas, chunks))
        results = (list(self._pool.map(work, jobs)) if self._pool and threads_ok(plant, effects)
                   else [work(j) for j in jobs])
        flat = [r for chunk in results for r in chunk]
        q_pred = np.stack([r[0] for r in flat])
        qd_pred = np.stack([r[1] for r in flat])
        return ReplayResult(q_pred, qd_pred, self.q_meas[windows], self.qd_meas[windows])
