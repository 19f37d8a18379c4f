r"""Initial guesses of the OCP of eq. (16) beyond the warm start: plans that head for the target.

For the NNARX the OCP is nonconvex. After a change of the target, IPOPT started from the shifted plan (which
aims at the old target) or from :math:`u = u^{eq}` over the horizon can converge to a point where the input
stays at zero: the network's response to small inputs need not be monotonic, and the soft terminal
constraint then reports success with a terminal violation of several kelvin (a *trap*). A guess that drives
the output toward the target at the actuator limit starts IPOPT on the other side of that hump.
:func:`toward_target` builds it from the model's own rollout: full heat (or full cooling) until the
predicted output reaches the target, then the equilibrium input.

The starts of one tick are independent problems; after a change of the target there are three (the shifted
plan, the equilibrium guess, the plan toward the target), each a cold solve of 20-40 iterations, and those
ticks are the slowest of a closed loop. :class:`ParallelStarts` solves them at once on threads, each on its
own copy of the compiled solver (:mod:`tcu_lib.control.compiled` calls its C code through ``ctypes``, which
releases Python's lock meanwhile); the MPC then takes their results in its own order, so the chosen plan is
the one the starts one after the other would give (as long as no time limit acts: see ``MPC``'s
``parallel_starts``). A start the MPC leaves unused, for lack of time, finishes in the background; its
copy is used again only after it has returned.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np

from .equilibrium import Equilibrium
from .ocp import OCP
from .prediction import PredictionModel

#: Full heating and full cooling, (u_heat, u_cool).
FULL_HEAT = np.array([1.0, 0.0])
FULL_COOL = np.array([0.0, 1.0])


def toward_target(ocp: OCP, m: PredictionModel, x: np.ndarray, eq: Equilibrium,
                  u_max: np.ndarray | None = None) -> np.ndarray:
    """Input plan (Np, 2): full power toward :math:`y^{eq}` until the model's rollout from ``x`` reaches it,
    then :math:`u^{eq}` (full heating when the target lies above the current output, else full cooling;
    full is the upper bound ``u_max``, default the model's).

    Examples
    --------
    >>> from tcu_lib.control import MPC
    >>> from tcu_lib.models.linear import LinearModel
    >>> mpc = MPC(LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01), horizon=10)
    >>> U = toward_target(mpc.ocp, mpc.m, np.array([40.0, 40.0]), mpc.equilibrium(42.0))
    >>> U[:, 0].tolist()  # heat until the predicted feed temperature passes 42 degC, then u_eq = 0
    [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0]

    By hand: :math:`x^1` climbs 0.7 K per step, :math:`y` follows with :math:`y_{k+1} = y_k + 0.4 (x^1_k -
    y_k)`: :math:`y_1 .. y_6` = 40, 40.28, 40.73, 41.28, 41.89, 42.53, so six steps of full heat reach 42.
    """
    Np = ocp.Np
    up = eq.y >= m.y_of(x)
    # full power toward the target, within the model's input bounds (an absent cooler stays at 0)
    top = m.u_max if u_max is None else np.minimum(m.u_max, u_max)
    U = np.tile(np.minimum(FULL_HEAT if up else FULL_COOL, top), (Np, 1))
    # y_1 .. y_Np of the model under full power
    y = ocp.predict_outputs(x, U)
    reached = np.flatnonzero((y - eq.y) >= 0) if up else np.flatnonzero((y - eq.y) <= 0)
    k = int(reached[0]) + 1 if reached.size else Np  # u_0 .. u_{k-1} at full power bring y_k to the target
    U[k:] = eq.u
    return U


#: Environment variable: "0" turns the parallel starts' default off (the sweep's worker processes, which
#: already occupy every CPU, set it: tcu_lib.study.sweep's ``_pin_threads``, run by every worker task).
PARALLEL_ENV = "TCU_PARALLEL_STARTS"


def available_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the system has one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def parallel_by_default() -> bool:
    """Whether starts run in parallel by default: two CPUs or more, and not turned off by
    :data:`PARALLEL_ENV` = "0"."""
    return available_cpus() >= 2 and os.environ.get(PARALLEL_ENV, "1") != "0"


class ParallelStarts:
    """Independent first solves of one tick on threads: ``run`` submits them, each on its own solver made by
    ``make_solver`` (kept for the life of the pool), and returns one future per label of ``(solution,
    stats)``.

    Parameters
    ----------
    make_solver : callable
        Builds one solver called like CasADi's ``nlpsol`` (``solver(**args)``, ``solver.stats()``) whose
        call releases Python's lock (the compiled solver).
    width : int
        The most starts solved at once (threads and solver copies).
    """

    def __init__(self, make_solver: Callable[[], Any], width: int = 3):
        if not (isinstance(width, int) and width >= 2):
            raise ValueError(f"ParallelStarts: width must be an integer >= 2, got {width!r}")
        self.width = width
        self._solvers = [make_solver() for _ in range(width)]
        self._pool = ThreadPoolExecutor(max_workers=width, thread_name_prefix="mpc-start")
        self._pending: list[Future] = []

    @staticmethod
    def _solve(solver: Any, args: dict) -> tuple[dict, dict]:
        return solver(**args), solver.stats()

    def run(self, starts: Sequence[tuple[str, dict]]) -> dict[str, Future]:
        """Submit ``(label, nlpsol arguments)`` pairs (at most :attr:`width`, unique labels)."""
        if len(starts) > self.width or len({label for label, _ in starts}) != len(starts):
            raise ValueError(f"ParallelStarts.run: at most {self.width} starts with unique labels, got "
                             f"{[label for label, _ in starts]}")
        self.wait()  # a solver copy is never used by two solves at once
        futures = {label: self._pool.submit(self._solve, solver, args)
                   for (label, args), solver in zip(starts, self._solvers[:len(starts)], strict=True)}
        self._pending = list(futures.values())
        return futures

    def wait(self) -> None:
        """Block until every submitted solve has returned (also those whose result nobody took)."""
        for f in self._pending:
            f.exception()
        self._pending = []

    def close(self) -> None:
        self.wait()
        self._pool.shutdown(wait=True)
