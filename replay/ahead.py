"""The controller run during the localizer's pass, in a forked child: ``vico replay`` with a
controller (``--law``, ``ta`` by default) on two cores.

A replay drives the controller twice at 200 Hz (``Ts = 5 ms``): on the localizer's estimates
and on the ground truth. Run after the pass, the two runs cost about 55 us a step each, 0.22 s
on a 20 s log, which the user waits for; during the pass the second core has time to spare
(the reader process, niced, leaves some). :class:`ControlAhead` forks a child before the pass;
the localizer's loop hands it the estimates and the ground truth gathered so far every
:data:`EVERY_NS` of log time, less often on long logs (:meth:`ControlAhead.feed`), and the
child steps both runs (:class:`~vico.control.simulate.StreamingSimulation`) as far as the
poses received settle them. After the pass :meth:`ControlAhead.results` sends the rest and
gets both runs back.

The results are what :func:`vico.replay.run._control_runs` computes after the pass, bit for
bit: the streaming runs check that the steps taken ahead tracked exactly the references of the
whole stream (and start again where they did not). Streaming needs the robot base before the
pass (``--robot-base`` given, or the base a vico synthetic log carries; ``auto`` places the base
from the whole camera path, so it waits), estimates that stay as the localizer gave them (no
hand-eye calibration), and a second core with ``fork`` (:func:`vico.replay.forked.available`).
A child that fails in any way is not the replay's failure: :meth:`results` returns ``None`` and
the replay runs the controller after the pass as it would without a child.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from collections.abc import Callable
from typing import Any

import numpy as np

from vico.datasets.forking import opencv_idle
from vico.datasets.types import PoseEstimate, Status, Trajectory

from .pipeline import LocalizerRun, estimate_span

__all__ = ["ENABLED", "EVERY_NS", "GROWTH", "ControlAhead"]

#: Log time between two hand-overs to the child [ns], at least; once the pass is longer than
#: ``GROWTH`` times that, ``1 / GROWTH`` of the log time so far. Each hand-over plans the whole
#: prefix again (O(n) in the poses so far), so a fixed interval would make the child's planning
#: quadratic in the log's length; a growing one keeps it near linear (about ``GROWTH ln(T)``
#: hand-overs), while the steps left for after the pass stay under ``1 / GROWTH`` of the run.
EVERY_NS = 1_000_000_000
GROWTH = 20

#: Whether a replay may run its controller during the pass (off: after it, as without a
#: second core; ``vico benchmark`` workers that fill the cores turn off
#: :data:`vico.replay.forked.ENABLED`, which turns this off too).
ENABLED = True
_NICE = 10  # the child's niceness over the replay's, as the reader process's

Outcome = tuple[bool, Any]  # (ok, value) or (False, the exception)


def window_of(truth: Trajectory, estimates: list[PoseEstimate], margin_ns: int) -> Trajectory:
    """The ground truth over the estimates' span, ``margin_ns`` each side (``reference.tum``,
    as :func:`vico.replay.run.evaluate_stage` cuts it)."""
    span = estimate_span(estimates)
    assert span is not None, "no estimates"
    return truth.between(span[0] - margin_ns, span[1] + margin_ns)


class _Runs:
    """The child's side: the two streaming runs and what they have received."""

    def __init__(
        self,
        law: str,
        config: Any,
        T_world_base: Any,
        measured: bool,
        latency: float,
        margin_ns: int,
    ) -> None:
        from vico.control.simulate import StreamingSimulation

        def make() -> StreamingSimulation:
            return StreamingSimulation(law, config, strict_start=False, T_world_base=T_world_base)

        self.on_estimates = make()
        self.on_truth = make()
        self.measured = measured
        self.latency = latency
        self.margin_ns = margin_ns
        self.estimates: list[PoseEstimate] = []
        self.processing: list[float] = []
        self.truth: Trajectory | None = None

    def take(
        self, estimates: list[PoseEstimate], processing: list[float], truth: Trajectory | None
    ) -> None:
        self.estimates.extend(estimates)
        self.processing.extend(processing)
        if truth is not None:
            self.truth = truth

    def lag(self) -> Any:
        return np.asarray(self.processing, dtype=np.float64) if self.measured else self.latency

    def advance(self) -> None:
        if not self.estimates:
            return
        self.on_estimates.advance(self.estimates, self.lag())
        if self.truth is not None and len(self.truth) > 1:
            window = window_of(self.truth, self.estimates, self.margin_ns)
            if len(window) > 1:
                self.on_truth.advance(window, 0.0)

    def finish(self, window: Trajectory | None) -> tuple[Outcome | None, Outcome | None]:
        """Both runs as :func:`vico.replay.run._control_runs` makes them: ``None`` where that
        does not run one (no usable estimate; no ground-truth window of two poses or more)."""
        has_truth = window is not None and len(window) > 1
        on_estimates: Outcome | None = None
        if any(e.status is not Status.LOST for e in self.estimates):
            try:
                value = self.on_estimates.finish(
                    self.estimates, truth=window if has_truth else None, latency=self.lag()
                )
                on_estimates = (True, value)
            except Exception as exc:
                on_estimates = (False, exc)
        on_truth: Outcome | None = None
        if window is not None and has_truth:
            try:
                on_truth = (True, self.on_truth.finish(window, truth=window, latency=0.0))
            except Exception as exc:
                on_truth = (False, exc)
        return on_estimates, on_truth


def _child(conn: Any, runs: _Runs) -> None:
    with contextlib.suppress(AttributeError, OSError):
        os.nice(_NICE)
    try:
        while True:
            msg = conn.recv()
            if msg[0] == "more":
                runs.take(*msg[1:])
                while conn.poll():  # catch up on what came meanwhile before stepping
                    msg = conn.recv()
                    if msg[0] != "more":
                        break
                    runs.take(*msg[1:])
                if msg[0] == "more":
                    runs.advance()
                    continue
            if msg[0] == "finish":
                runs.take(msg[1], msg[2], None)
                ahead = (runs.on_estimates.steps_ahead, runs.on_truth.steps_ahead)
                outcome = runs.finish(msg[3])
                restarts = (runs.on_estimates.restarts, runs.on_truth.restarts)
                try:
                    conn.send(("done", outcome, ahead, restarts))
                except Exception as exc:  # an exception that does not pickle: its text
                    conn.send(("failed", f"{type(exc).__name__}: {exc}"))
                return
            return  # "stop"
    except EOFError:  # the replay went away
        return
    finally:
        with contextlib.suppress(Exception):
            conn.close()


class ControlAhead:
    """The controller's two runs in a child during the pass (see the module)."""

    def __init__(
        self,
        law: str,
        config: Any,
        T_world_base: Any,
        latency: float | str,
        truth: Trajectory | None,
        margin_ns: int,
    ) -> None:
        measured = latency == "measured"
        runs = _Runs(
            law, config, T_world_base, measured, 0.0 if measured else float(latency), margin_ns
        )
        self._measured = measured
        self._fixed_truth = truth  # read before the pass (else gathered in it)
        self._sent = 0  # estimates handed over
        self._next_ns: int | None = None  # the next hand-over's stamp
        self._first_ns = 0  # the first estimate's stamp
        self._last_truth: Trajectory | None = None
        context = multiprocessing.get_context("fork")
        self._conn, child_end = context.Pipe(duplex=True)
        self._process = context.Process(
            target=_child, args=(child_end, runs), name="vico-control", daemon=True
        )
        with opencv_idle():  # the child must not inherit OpenCV's workers' locks
            self._process.start()
        child_end.close()
        self._broken = False
        #: after :meth:`results`: the control steps of each run (on the estimates, on the
        #: ground truth) taken during the pass, and how often a run had to start again
        self.steps_ahead: tuple[int, int] = (0, 0)
        self.restarts: tuple[int, int] = (0, 0)

    def _send(self, msg: tuple[Any, ...]) -> None:
        if self._broken:
            return
        try:
            self._conn.send(msg)
        except (OSError, ValueError):  # the child is gone: the replay controls after the pass
            self._broken = True

    def _tail(self, run: LocalizerRun) -> tuple[list[PoseEstimate], list[float]]:
        n = len(run.estimates)
        estimates = run.estimates[self._sent : n]
        processing = run.processing_s[self._sent : n] if self._measured else []
        self._sent = n
        return estimates, processing

    def feed(self, run: LocalizerRun, truth_so_far: Callable[[], Trajectory | None]) -> None:
        """After each frame of the pass: every :data:`EVERY_NS` of log time (or ``1 / GROWTH``
        of the time so far, when longer), what is new."""
        if self._broken or not run.estimates:
            return
        stamp = run.estimates[-1].stamp_ns
        if self._next_ns is None:
            self._first_ns = self._next_ns = stamp
        if stamp < self._next_ns:
            return
        self._next_ns = stamp + max(EVERY_NS, (stamp - self._first_ns) // GROWTH)
        truth = self._fixed_truth
        if truth is None:
            try:
                truth = truth_so_far()
            except Exception:  # the pass itself will say what is wrong with it
                truth = None
        if truth is self._last_truth:
            truth = None  # nothing new: not sent again
        else:
            self._last_truth = truth
        estimates, processing = self._tail(run)
        self._send(("more", estimates, processing, truth))

    def results(
        self, run: LocalizerRun, window: Trajectory | None
    ) -> tuple[Outcome | None, Outcome | None] | None:
        """Both runs on the whole pass (``window``: the ground truth over the estimates' span),
        as ``(ok, value or exception)`` each (``None`` for a run not made), or ``None`` when
        the child failed."""
        estimates, processing = self._tail(run)
        self._send(("finish", estimates, processing, window))
        try:
            if self._broken:
                return None
            msg = self._conn.recv()
        except (EOFError, OSError):
            return None
        finally:
            self.close()
        if msg[0] != "done":
            return None
        self.steps_ahead, self.restarts = msg[2], msg[3]
        return msg[1]

    def close(self) -> None:
        """End the child (idempotent)."""
        with contextlib.suppress(Exception):
            self._conn.close()
        if self._process.is_alive():
            self._process.terminate()
        self._process.join()
