"""The controller side of a live tick: the study's controller tick, its delay and the delta modulator.

:class:`Control` holds what :func:`tcu_lib.loop.simulate.run_closed_loop` holds around its controller, with
the same objects: the :class:`~tcu_lib.loop.tick.ControllerTick` (estimator and controller under the real-time
budget), the inputs waiting for their computation delay, and the :class:`~tcu_lib.loop.modulation.
DeltaModulator` of eq. (1). The live runtime (:mod:`tcu_lib.live.runtime`) calls :meth:`Control.step` once per
modulator tick while it controls, :meth:`Control.abandon` when it trips and :meth:`Control.restart` (a cold
start) when it resumes.

A tick runs inline when its input must act in the same second (delay 0) or when the unit waits for the
client (lockstep); then its input acts exactly ``delay`` seconds later, as offline. Otherwise it runs in a
worker thread while the modulator keeps ticking, and its input acts at ``t + delay`` or, if it is ready later,
at the first modulator tick after it is; a tick that has not returned ``deadline_ticks`` seconds after it
started is a missed deadline (:meth:`Control.step` says so; the runtime trips).
"""

from __future__ import annotations

import math
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

from ..events import Fallback
from ..loop.modulation import DeltaModulator
from ..loop.tick import ControllerTick, Tick
from ..protocols import Controller


@dataclass
class _Inflight:
    """A controller tick running in the worker thread."""

    t: int  # the tick it started at
    future: Future
    row: dict  # the row of that tick (its record goes there)
    abandoned: bool = False


class Control:
    """The controller tick, the delay and the modulator of one live run (module notes).

    Parameters
    ----------
    controller : tcu_lib.protocols.Controller
        The study's controller (its period a whole number of seconds).
    delay : int
        Computation delay [s], below the period (or 0 for a period of 1 s).
    threaded : bool
        Run ticks in a worker thread (free-running with a delay) instead of inline.
    budget_s : float or None
        The tick's real-time budget in wall seconds (:class:`~tcu_lib.loop.tick.ControllerTick`).
    deadline_ticks : int or None
        Seconds of unit time after which a threaded tick that has not returned is a missed deadline.
    strict : bool
        Programming errors of the estimator or controller propagate.

    Attributes
    ----------
    u : (float, float)
        The analog input acting now.
    control_s : float
        Wall time of the last inline controller tick [s] (0 when none ran in the last :meth:`step`).
    """

    def __init__(self, controller: Controller, delay: int, threaded: bool, budget_s: float | None,
                 deadline_ticks: int | None, strict: bool) -> None:
        self.controller = controller
        self.period = int(getattr(controller, "period_s", 1))
        self.delay, self.threaded = delay, threaded
        self.budget_s, self.deadline_ticks, self.strict = budget_s, deadline_ticks, strict
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="controller") if threaded else None
        self._inflight: _Inflight | None = None
        self.control_s = 0.0
        self.restart(0, (0.0, 0.0))

    def restart(self, t: int, u_init: tuple[float, float]) -> None:
        """A cold start at run time ``t``: the controller reset, a fresh estimator and tick, an empty
        modulator, no pending input; ``u_init`` acts until the first input."""
        self.controller.reset()
        self.tick = ControllerTick(self.controller, budget_s=self.budget_s, strict=self.strict, u_init=u_init)
        self.modulator = DeltaModulator(("heat", "cool"))
        self.u = self.tick.u_prev
        self.pending: list[tuple[int, tuple[float, float]]] = []
        self.t_start = t

    def abandon(self) -> None:
        """The runtime tripped: no pending input acts, a running tick's result is dropped."""
        if self._inflight is not None:
            self._inflight.abandoned = True
        self.pending = []

    @property
    def busy(self) -> bool:
        """A tick is still running in the worker thread (the controller cannot be reset yet)."""
        if self._inflight is not None and self._inflight.abandoned and self._inflight.future.done():
            self._inflight = None  # an abandoned tick that finished: forgotten
        return self._inflight is not None

    def step(self, t: int, y: float, r: float, row: dict, events: list[str]) -> tuple[Fallback, str]:
        """The controller's part of the tick at ``t``: start a tick when one is due, collect a finished one,
        let the pending inputs act. Returns the row's flags and a missed deadline ("" if none)."""
        flags = Fallback.NONE
        self.control_s = 0.0
        if (t - self.t_start) % self.period == 0:
            if self._pool is not None:
                if self._inflight is None:
                    self._inflight = _Inflight(t, self._pool.submit(self.tick.step, y, r), row)
            else:
                t0 = time.perf_counter()
                out = self.tick.step(y, r)
                self.control_s = time.perf_counter() - t0
                flags |= self._record(out, row, events)
                self._schedule(t + self.delay, out.u)
        inflight = self._inflight
        if inflight is not None and inflight.future.done():
            self._inflight = None
            out = inflight.future.result()  # a programming error in strict mode propagates here
            if inflight.row is row:  # it returned within its own tick
                flags |= self._record(out, row, events)
            else:  # the row of an earlier tick gets its record
                inflight.row.update(out.info)
                inflight.row["fallback"] = int(inflight.row.get("fallback", 0)) | int(out.fallback)
                inflight.row["event"] = "; ".join(x for x in (inflight.row.get("event", ""),
                                                              *out.events) if x)
            self._schedule(max(inflight.t + self.delay, t), out.u)
        elif (inflight is not None and self.deadline_ticks is not None
              and t - inflight.t >= self.deadline_ticks):
            return flags, (f"deadline: the controller tick of t={inflight.t} s has not returned after "
                           f"{t - inflight.t} s")
        while self.pending and self.pending[0][0] <= t:
            self.u = self.pending.pop(0)[1]
        return flags, ""

    def modulate(self) -> tuple[int, int]:
        """The binary commands of this second from the acting input, eq. (1)."""
        heat, cool = self.modulator.step(self.u).tolist()
        return int(heat), int(cool)

    def _schedule(self, t_eff: int, u: tuple[float, float]) -> None:
        # as run_closed_loop: a newer input supersedes older ones that would act at the same time or later
        self.pending = [p for p in self.pending if p[0] < t_eff]
        self.pending.append((t_eff, u))

    @staticmethod
    def _record(out: Tick, row: dict, events: list[str]) -> Fallback:
        events += out.events
        row.update(out.info)
        return out.fallback

    def close(self) -> None:
        """Let the worker thread go (a tick still running finishes in the background)."""
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)


def deadline(budget_s: float | None) -> int | None:
    """Seconds of unit time a threaded tick may take: the budget, rounded up to whole ticks."""
    return None if budget_s is None else int(math.ceil(budget_s))
