"""The live runtime: the study's closed loop on a unit, with the safety a unit needs (``python -m tcu_lib.live
run``).

Once per second of unit time (the modulator tick of eq. 1), :class:`LiveRun` does what
:func:`tcu_lib.loop.simulate.run_closed_loop` does around its plant, with the same objects (the
:class:`~tcu_lib.loop.monitor.PlausibilityMonitor`, and in :mod:`tcu_lib.live.control` the
:class:`~tcu_lib.loop.tick.ControllerTick` and the :class:`~tcu_lib.loop.modulation.DeltaModulator`)::

    reading = unit.read()                       # feed, return (setpoint), the unit's clock and state
    checked = monitor.step(t, y_feed, y_ret, u) # plausibility
    if t is a controller tick: out = tick.step(checked.y, r)   # acts at t + delay
    ud = modulator.step(u); unit.write(ud, heartbeat)          # eq. (1), or the unit modulates the duties

Time. In **lockstep** mode (a served simulator that steps when asked) the runtime writes the next step
after its commands, the controller tick runs inline and its input acts exactly ``delay`` seconds later: the
log equals the offline closed loop's bit for bit (the columns both have; the offline log also has the
plant's hidden truths). **Free-running** (a real unit, or a simulator at ``speed``), the runtime ticks every
``1/speed`` wall seconds, ``phase`` of a second after the unit's step (aligned on the unit's clock at every
read). A controller with a delay runs in a worker thread while the modulator keeps ticking; its input acts
at ``t + delay`` or, if later, at the first tick after it is ready. The budget is ``budget_s`` of unit
time (``budget_s / speed`` wall seconds for :class:`ControllerTick`).

Safety. Each of these puts both commands in the safe state (heater off, valve ``safe_valve``) in the same
tick, as far as the link allows, with an event ``live: ...``: a lost link or a request that timed out (then
reconnect every ``reconnect_s``); a feed, return (or, with ``reference="unit"``, setpoint) value whose status
is not Good; a measurement older than ``stale_ticks`` seconds (the unit's clock minus its source time stamp);
the unit in its own safe state (``operating_mode`` 2); no plausible sensor (the monitor's ``safe``); a
refused write; a controller tick that has not returned ``budget_s`` after it started; ``missed_ticks``
modulator ticks in a row whose commands reached the unit after its next step. While safe the heartbeat goes
on (the unit stays in ``REMOTE`` with the safe commands). Control resumes once the link is up and the
readings have been good for ``recover_ticks`` seconds: the controller restarts cold (``reset``, a fresh
estimator and tick, an empty modulator, no pending input), whatever tripped. If the link is down the unit's
own heartbeat watchdog puts it in its safe state (:mod:`tcu_lib.live.sim`).

The log (:mod:`tcu_lib.live.livelog`) has one row per tick with a good reading in the study's schema; a
tick without one has no row, its events go into the next. :meth:`LiveRun.save` writes it atomically; a run
stopped by :meth:`LiveRun.stop` (Ctrl-C, SIGTERM) first leaves the unit safe.
"""

from __future__ import annotations

import asyncio
import gc
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import pandas as pd

from ..checks import finite, integer, positive
from ..events import Fallback, resolve_strict
from ..loop.monitor import PlausibilityMonitor
from ..protocols import Controller
from ..settings import BUDGET_S, MPC_DELAY_S
from . import livelog
from .control import Control, deadline
from .unit import Command, LinkLost, Reading, Refused, Unit, UnitError

#: Wall seconds before a lockstep tick that took no step is tried again (a lost link, a refused write).
RETRY_S = 0.05


@dataclass(frozen=True)
class RunSettings:
    """How the runtime runs (module notes).

    Attributes
    ----------
    speed : float
        Unit seconds per wall second (1 for a real unit; a served simulator's ``--speed``).
    lockstep : bool
        Step a lockstep simulator after every tick (``speed`` unused).
    duration_s : int or None
        Seconds to run; None: the reference's ``duration`` if it has one, else until stopped.
    delay_s : int or None
        Computation delay [s]; None: 0 for a controller of period 1 s, else :data:`~tcu_lib.settings.
        MPC_DELAY_S` (the rule of :func:`tcu_lib.study.experiments.run`).
    budget_s : float or None
        Real-time budget of a controller tick [s of unit time]; None: none.
    stale_ticks : float
        Oldest acceptable measurement [s of unit time]: two modulator ticks.
    recover_ticks : int
        Seconds of good readings before control resumes after a trip.
    missed_ticks : int
        Late modulator ticks in a row that trip (free-running).
    safe_valve : int
        Valve position of the safe state (0 closed, 1 open).
    phase : float
        Where in the unit's second the runtime ticks (free-running), in [0.05, 0.8].
    reconnect_s : float
        Wall seconds between reconnect attempts.
    progress_s : float or None
        Wall seconds between progress lines; None: none.
    strict : bool or None
        Programming errors of the estimator or controller propagate (default ``TCU_STRICT``).
    freeze_gc : bool
        Freeze the garbage collector's view of the objects alive when the run starts (:func:`gc.freeze`,
        undone at its end): with torch and CasADi loaded, one full collection took 190 ms, a stall of
        several ticks at high speed; frozen, the collector walks only what the run creates.
    """

    speed: float = 1.0
    lockstep: bool = False
    duration_s: int | None = None
    delay_s: int | None = None
    budget_s: float | None = BUDGET_S
    stale_ticks: float = 2.0
    recover_ticks: int = 3
    missed_ticks: int = 2
    safe_valve: int = 0
    phase: float = 0.3
    reconnect_s: float = 1.0
    progress_s: float | None = 10.0
    strict: bool | None = None
    freeze_gc: bool = True

    def __post_init__(self) -> None:
        positive(self.speed, "RunSettings: speed")
        if self.duration_s is not None:
            integer(self.duration_s, "RunSettings: duration_s", minimum=1)
        if self.delay_s is not None:
            integer(self.delay_s, "RunSettings: delay_s")
        if self.budget_s is not None:
            positive(self.budget_s, "RunSettings: budget_s")
        positive(self.stale_ticks, "RunSettings: stale_ticks")
        integer(self.recover_ticks, "RunSettings: recover_ticks", minimum=1)
        integer(self.missed_ticks, "RunSettings: missed_ticks", minimum=1)
        if self.safe_valve not in (0, 1):
            raise ValueError(f"RunSettings: safe_valve must be 0 or 1, got {self.safe_valve!r}")
        if not 0.05 <= finite(self.phase, "RunSettings: phase") <= 0.8:
            raise ValueError(f"RunSettings: phase must lie in [0.05, 0.8] of a second, got {self.phase!r}")
        positive(self.reconnect_s, "RunSettings: reconnect_s")
        if self.progress_s is not None:
            positive(self.progress_s, "RunSettings: progress_s")


class LiveRun:
    """The study's controller on a unit (module notes).

    Parameters
    ----------
    unit : tcu_lib.live.unit.Unit
        The unit (:class:`~tcu_lib.live.opcua_unit.OpcUaUnit`).
    controller : tcu_lib.protocols.Controller
        The controller, as the study builds it (:mod:`tcu_lib.live.controllers`); its own estimator.
    reference : callable or None
        ``r(t)`` [degC] of the run time ``t`` [s] (e.g. :class:`~tcu_lib.loop.references.Steps`); None:
        follow the unit's setpoint (the ``setpoint`` role).
    settings : RunSettings
        Timing and safety.
    monitor : PlausibilityMonitor, optional
        The study's plausibility monitor (:func:`tcu_lib.study.experiments.make_monitor`); reset at the start.
    out : text stream, optional
        Where progress lines go (stderr).
    """

    def __init__(self, unit: Unit, controller: Controller, reference: Callable[[float], float] | None,
                 settings: RunSettings = RunSettings(), monitor: PlausibilityMonitor | None = None,
                 out: TextIO | None = None) -> None:
        self.unit, self.controller, self.reference, self.settings = unit, controller, reference, settings
        self.monitor = monitor
        self.out = out if out is not None else sys.stderr
        period = getattr(controller, "period_s", 1)
        if not (float(period).is_integer() and period >= 1):
            raise ValueError(f"LiveRun: controller.period_s must be a whole number of seconds >= 1, got "
                             f"{period!r}")
        self.period = int(period)
        s = settings
        self.delay = (0 if self.period == 1 else MPC_DELAY_S) if s.delay_s is None else s.delay_s
        if self.delay >= self.period and self.period > 1:
            raise ValueError(f"LiveRun: delay_s must be below the controller period {self.period} s, got "
                             f"{self.delay}")
        duration = s.duration_s if s.duration_s is not None else getattr(reference, "duration", None)
        self.duration = int(duration) if duration is not None else None
        budget = s.budget_s if s.budget_s is None or s.lockstep else s.budget_s / s.speed
        #: The controller tick, its delay and the modulator (:class:`~tcu_lib.live.control.Control`).
        self.control = Control(controller, self.delay, not s.lockstep and self.delay >= 1, budget,
                               deadline(s.budget_s), resolve_strict(s.strict))
        self.safe_input = (0.0, float(s.safe_valve))
        self.rows: list[dict[str, Any]] = []
        #: Per logged tick: (a controller tick ran inline, the runtime's own wall time, the unit's calls'
        #: wall time, the controller tick's wall time) [s] (benchmarks/bench_live.py reads them).
        self.timings: list[tuple[bool, float, float, float]] = []
        self._io = 0.0
        #: Counters of the run: ticks, rows, trips, reconnects, missed (late) modulator ticks.
        self.stats = {"ticks": 0, "trips": 0, "reconnects": 0, "missed": 0, "late_max_s": 0.0}
        self._stop = False
        self.tripped: str | None = None
        self._good = 0
        self._heartbeat = 0
        self._events: list[str] = []  # events of ticks without a row
        self._late_run = 0
        self._last_connect = -math.inf
        self._last_error = ""
        self._interlock: float | None = None
        self._w0 = self._t_read = 0.0
        self._t = 0
        self._tick_wall = 1.0 / s.speed

    def stop(self) -> None:
        """Ask the run to end after the current tick (safe from a signal handler)."""
        self._stop = True

    def _say(self, events: list[str], text: str) -> None:
        """A live event, with the run time it happened at (it may land in a later row)."""
        events.append(f"live: t={self._t} s: {text}")

    def _trip(self, reason: str, events: list[str]) -> None:
        if self.tripped is None:
            self.stats["trips"] += 1
            valve = "open" if self.settings.safe_valve else "closed"
            self._say(events,
                      f"{reason}; safe state (heater off, valve {valve}); the controller restarts cold "
                      f"after {self.settings.recover_ticks} s of good readings")
        self.tripped = reason
        self._good = 0
        self.control.abandon()

    # --------------------------------------------------------------------------------------------- run
    async def run(self) -> pd.DataFrame:
        """Connect, run until the duration is reached or :meth:`stop` is called, leave the unit safe.

        Returns
        -------
        pandas.DataFrame
            The log (module notes), also kept for :meth:`save`.

        Raises
        ------
        tcu_lib.live.unit.UnitError
            The first connect failed (the message says why: wrong password, untrusted certificate, ...).
        """
        self.rows, self.timings = [], []
        if self.monitor is not None:
            self.monitor.reset()
        await self.unit.connect()
        if self.settings.freeze_gc:  # unfrozen in _finish
            gc.freeze()
        self._last_connect = self._w0 = time.monotonic()
        t, last_progress = 0, time.monotonic()
        try:
            while not self._stop and (self.duration is None or t < self.duration):
                if self.settings.lockstep:  # the run time counts the steps the unit took
                    if await self._step(t):
                        t += 1
                    else:
                        await asyncio.sleep(RETRY_S)
                else:  # the run time follows the clock
                    t = await self._wait(t)
                    if self.duration is not None and t >= self.duration:
                        break
                    await self._step(t)
                    t += 1
                self.stats["ticks"] += 1
                if self.settings.progress_s is not None and \
                        time.monotonic() - last_progress >= self.settings.progress_s:
                    self._progress(t)
                    last_progress = time.monotonic()
        finally:
            await self._finish()
        return self.log()

    async def _wait(self, t: int) -> int:
        """Sleep until tick ``t`` is due; ticks overtaken by the clock are skipped (and counted missed)."""
        due = self._w0 + t * self._tick_wall
        now = time.monotonic()
        if now > due + self._tick_wall:  # more than a tick late: on to the current tick
            skipped = int((now - self._w0) / self._tick_wall) - t
            self._t = t
            self._missed(skipped, f"the runtime woke {1e3 * (now - due):.0f} ms late; {skipped} tick(s) "
                         f"skipped", self._events)
            return t + skipped
        if due > now:
            await asyncio.sleep(due - now)
        return t

    def _missed(self, n: int, what: str, events: list[str]) -> None:
        self.stats["missed"] += n
        self._late_run += n
        self._say(events, f"missed tick: {what}")
        if self._late_run >= self.settings.missed_ticks:
            self._trip(f"deadline: {self._late_run} modulator tick(s) in a row missed", events)

    def _align(self, reading: Reading, t_read: float) -> float:
        """Shift the schedule so that ticks fall ``phase`` after the unit's step; the wall time of the
        unit's next step."""
        frac = reading.clock % 1.0
        err = (frac - self.settings.phase + 0.5) % 1.0 - 0.5
        if abs(err) > 0.1:
            self._w0 -= err * self._tick_wall
        return t_read + (1.0 - frac) * self._tick_wall

    async def _connect(self, events: list[str]) -> bool:
        if time.monotonic() - self._last_connect < self.settings.reconnect_s:
            return False
        self._last_connect = time.monotonic()
        try:
            await self.unit.connect()
        except UnitError as exc:
            if str(exc) != self._last_error:
                self._say(events, f"reconnect failed: {exc}")
                self._last_error = str(exc)
            return False
        self.stats["reconnects"] += 1
        self._last_error = ""
        self._say(events, f"reconnected to {self.unit.name}")
        return True

    async def _step(self, t: int) -> bool:
        """One modulator tick at run time ``t`` [s] (module notes); whether the unit took its command (and,
        in lockstep mode, its step)."""
        self._t, events = t, self._events
        self._events = []
        start = time.perf_counter()
        self._io = 0.0
        reading = await self._timed(self._read(events))
        if reading is None:
            self._events = events
            return False
        next_step = self._align(reading, self._t_read) if not self.settings.lockstep else math.inf
        problems = reading.problems(("feed", "return"), () if self.reference is not None else ("setpoint",),
                                    self.settings.stale_ticks)
        if problems:
            self._trip("; ".join(problems), events)
        row: dict[str, Any] = {}
        flags, usable = self._decide(t, reading, not problems, row, events)
        ud = (0, self.settings.safe_valve) if self.tripped is not None else self.control.modulate()
        written = await self._timed(self._write(reading, ud, next_step, events))
        if not (usable and written):
            self._events = events  # no row: the events go into the next one
            return written
        self.rows.append(livelog.fill_row(row, t, reading, self.control.u, ud if self._binary else None,
                                          self.tripped is not None, int(flags), events,
                                          self.monitor is not None))
        total, ctrl = time.perf_counter() - start, self.control.control_s
        self.timings.append((ctrl > 0, total - self._io - ctrl, self._io, ctrl))
        return True

    async def _timed(self, coro: Any) -> Any:
        """Await ``coro`` (a call to the unit), counting its wall time as the tick's input and output."""
        t0 = time.perf_counter()
        try:
            return await coro
        finally:
            self._io += time.perf_counter() - t0

    async def _read(self, events: list[str]) -> Reading | None:
        """The unit's reading, (re)connecting first; None when there is none this tick."""
        if not self.unit.connected and not await self._connect(events):
            return None
        self._t_read = time.monotonic()
        try:
            return await self.unit.read()
        except UnitError as exc:
            await self._link_error(exc, events)
            return None

    def _decide(self, t: int, reading: Reading, ok: bool, row: dict,
                events: list[str]) -> tuple[Fallback, bool]:
        """Monitor, recovery and control (the acting input ``control.u``): the row's flags, and whether the
        row is usable."""
        feed, ret = reading.get("feed"), reading.get("return")
        usable = ok and feed is not None
        y_feed = feed.value if feed is not None else math.nan
        y_ret = ret.value if ret is not None else math.nan
        flags = Fallback.NONE
        y_ctrl, monitor_safe = y_feed, False
        c = self.control
        if usable and self.monitor is not None:
            checked = self.monitor.step(t, y_feed, y_ret, c.u)
            events += checked.events
            y_ctrl, monitor_safe = checked.y, checked.safe
            row["alarm"] = ",".join(checked.alarms)
            if checked.substituted or monitor_safe:
                flags |= Fallback.IMPLAUSIBLE_MEASUREMENT
            if monitor_safe:
                self._trip("monitor: no plausible sensor", events)
        self._note_interlock(reading, events)
        c.control_s = 0.0
        if self.tripped is not None and usable and not monitor_safe and not c.busy:
            self._good += 1
            if self._good >= self.settings.recover_ticks:
                c.restart(t, self.safe_input)
                self.tripped, self._late_run = None, 0
                self._say(events, "control resumes; the controller restarted cold")
        row["r"] = self._reference(t, reading)
        if self.tripped is None:
            f, missed = c.step(t, y_ctrl, row["r"], row, events)
            flags |= f
            if missed:
                self._trip(f"{missed} (budget {self.settings.budget_s:g} s)", events)
        if self.tripped is not None:
            c.u = self.safe_input
            flags |= Fallback.SAFE_INPUT
        return flags, usable

    async def _write(self, reading: Reading, ud: tuple[int, ...], next_step: float,
                     events: list[str]) -> bool:
        """Write the commands (the modulated ``ud`` or the analog input), the heartbeat and the step."""
        command = ud if self._binary else self.control.u
        self._heartbeat += 1
        step = None
        if self.settings.lockstep:
            sv = reading.get("step")
            step = int(sv.value) + 1 if sv is not None and math.isfinite(sv.value) else None
        try:
            await self.unit.write(Command(float(command[0]), float(command[1]), self._heartbeat, step))
        except UnitError as exc:
            await self._link_error(exc, events)
            return False
        late = time.monotonic() - next_step
        if late > 0:
            self.stats["late_max_s"] = max(self.stats["late_max_s"], late)
            self._missed(1, f"the commands reached the unit {1e3 * late:.0f} ms after its step", events)
        else:
            self._late_run = 0
        return True

    @property
    def _binary(self) -> bool:
        return self.unit.actuation == "binary"

    def _reference(self, t: int, reading: Reading) -> float:
        if self.reference is not None:
            return float(self.reference(float(t)))
        sp = reading.get("setpoint")
        return sp.value if sp is not None else math.nan

    def _note_interlock(self, reading: Reading, events: list[str]) -> None:
        v = reading.get("interlock")
        if v is None or not math.isfinite(v.value) or v.value == self._interlock:
            return
        if self._interlock is not None or v.value:
            self._say(events, "the unit's interlock cuts the heater" if v.value else
                      "the unit's interlock released the heater")
        self._interlock = v.value

    async def _link_error(self, exc: UnitError, events: list[str]) -> None:
        self._trip(f"{'link lost' if isinstance(exc, LinkLost) else 'refused'}: {exc}", events)
        if isinstance(exc, LinkLost):
            await self.unit.close()
            self._last_connect = time.monotonic()
        elif isinstance(exc, Refused):
            try:  # the unit is there: at least try the safe state
                await self.unit.safe(self._heartbeat)
            except UnitError as again:
                text = f"the safe state was refused too ({again}); the unit's heartbeat watchdog takes over"
                if text != self._last_error:  # once, not every second
                    self._say(events, text)
                    self._last_error = text

    def _progress(self, t: int) -> None:
        row = self.rows[-1] if self.rows else {}
        state = f"SAFE ({self.tripped})" if self.tripped else "control"
        print(f"live t={t:>6d} s  r={row.get('r', math.nan):6.2f}  "
              f"T_feed={row.get('T_feed', math.nan):6.2f}  u=({self.control.u[0]:.2f}, "
              f"{self.control.u[1]:.2f})  {state[:80]}  trips={self.stats['trips']} "
              f"missed={self.stats['missed']}", file=self.out, flush=True)

    async def _finish(self) -> None:
        """Leave the unit safe (heater off, valve safe, no further step) and close the link."""
        if self.unit.connected:
            try:
                await self.unit.safe(self._heartbeat + 1)
            except UnitError as exc:
                self._events.append(f"live: the final safe state failed ({exc}); the unit's heartbeat "
                                    f"watchdog takes over")
        await self.unit.close()
        if self.settings.freeze_gc:
            gc.unfreeze()
        self.control.close()
        if self._events and self.rows:
            last = self.rows[-1]
            last["event"] = "; ".join(x for x in (last.get("event", ""), *self._events) if x)
            self._events = []

    # --------------------------------------------------------------------------------------------- log
    def log(self) -> pd.DataFrame:
        """The log so far (:func:`tcu_lib.live.livelog.frame`)."""
        return livelog.frame(self.rows)

    def save(self, path: str | Path) -> Path:
        """Write the log atomically in the study's schema (:func:`tcu_lib.live.livelog.save`)."""
        return livelog.save(self.rows, path)
