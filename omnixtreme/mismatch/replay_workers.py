"""Forked worker processes for window replays.

MuJoCo's Python bindings (4.0.1) hold the GIL in `mj_step`: two threads stepping the floating G1 take ~90 us a
step each against ~53 us alone on this 2-core machine, so threads only take turns. Processes do not: two forked
workers step at ~54 us each. A replayer forks its workers once it exists (the children inherit its plant,
recording and caches by copy-on-write, nothing is pickled but the requests) and sends each a share of a replay's
independent windows; a worker runs the same code on the same inputs, so the predictions are bit for bit those of
one process.
"""

from __future__ import annotations

import multiprocessing as mp
import traceback
import weakref


def fork_available() -> bool:
    """Workers need the fork start method (Linux, macOS) and a parent that may have children (a daemonic
    multiprocessing worker may not)."""
    return "fork" in mp.get_all_start_methods() and not mp.current_process().daemon


class WindowWorkers:
    """`n` forked processes, each answering requests with `serve(request)` on its own copy of the parent's state.
    Requests go out with `submit(k, request)` and come back, in order, with `result(k)`; a worker's exception comes
    back as a RuntimeError carrying its traceback. The processes exit when this object is collected (or with the
    parent: they are daemons)."""

    def __init__(self, serve, n: int):
        ctx = mp.get_context("fork")
        self._conns, self._procs = [], []
        for _ in range(n):
            mine, theirs = ctx.Pipe()
            proc = ctx.Process(target=_serve_loop, args=(serve, theirs, mine), daemon=True)
            proc.start()
            theirs.close()
            self._conns.append(mine)
            self._procs.append(proc)
        self._finalizer = weakref.finalize(self, _stop, self._conns, self._procs)

    def __len__(self) -> int:
        return len(self._conns)

    def submit(self, k: int, request) -> None:
        self._conns[k].send(request)

    def result(self, k: int):
        status, value = self._conns[k].recv()
        if status == "error":
            raise RuntimeError(f"replay worker {k} failed:\n{value}")
        return value

    def close(self) -> None:
        self._finalizer()


def _serve_loop(serve, conn, parent_end) -> None:
    parent_end.close()
    while True:
        try:
            request = conn.recv()
        except EOFError:
            return
        if request is None:
            return
        try:
            conn.send(("ok", serve(request)))
        except BaseException:  # noqa: BLE001 - the parent re-raises it with the worker's traceback
            conn.send(("error", traceback.format_exc()))


def _stop(conns, procs) -> None:
    for conn in conns:
        try:
            conn.send(None)
            conn.close()
        except (OSError, ValueError):
            pass
    for proc in procs:
        proc.join(timeout=2)
        if proc.is_alive():
            proc.terminate()
