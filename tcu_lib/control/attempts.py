r"""The attempt policy of one MPC solve (:meth:`tcu_lib.control.mpc.MPC.solve`): which starts, in which order.

An *attempt* (:class:`Attempt`) is one solve of eq. (16) from one initial guess by one of the MPC's solvers
(:data:`WARM`, :data:`COLD`, :data:`IPOPT`). :meth:`MPC.solve` keeps a queue of attempts and runs it with the
rules below, one small function each (the module notes of :mod:`tcu_lib.control.mpc` say why):

1. **first starts** (:func:`first_starts`): the previous solution shifted by one step (Section IV-D) with
   its multipliers while the target is unchanged (:func:`same_target`), after a change of the target the
   shifted plan cold and the equilibrium guess; without a usable previous solution
   (:func:`usable_warm_start`) the equilibrium guess, or the caller's plan;
2. **time** (:func:`time_left`): a further attempt only while the solve has used at most half of
   ``max_wall_time``;
3. **retries** (:func:`retry`): a compiled solver that did not converge is repeated before anything else,
   a warm solve from the same plan with cold multipliers, a cold one with IPOPT from the same guess;
4. **second chance** (:func:`second_chance`): a failed dual warm start is followed by the equilibrium guess;
5. **multi-start** (:func:`wants_heading`): when the queue runs empty, once, a plan heading for the target at
   full power (:func:`~tcu_lib.control.starts.toward_target`) after a change of the target or while the
   kept solution failed or relaxed the terminal constraint;
6. **which solution is kept** (:func:`better`, :class:`Tally`): the first, then any converged one with a
   lower NLP objective.

:func:`parallel_batch` names the attempts known in advance that
:class:`~tcu_lib.control.starts.ParallelStarts` may solve at once. The functions decide on labels, solver
roles and solutions only; the MPC builds the guesses and calls the solvers.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .equilibrium import Equilibrium
from .solution import TERMINAL_TOL, MPCSolution

#: Solver roles of an attempt: the warm-started solver (the shifted multipliers), the cold one (the MPC's
#: own solver: IPOPT, a QP solver or the compiled one), and IPOPT cold (the compiled solvers' fallback).
WARM, COLD, IPOPT = "warm", "cold", "ipopt"
#: The starts (first labels) and the solver role each is solved with.
START_ROLES = {"shifted+dual": WARM, "shifted": COLD, "cold": COLD, "given": COLD, "toward_target": COLD}
#: Relative margin by which a later solution's NLP objective must be lower to replace the kept one.
IMPROVEMENT_RTOL = 1e-9


class Attempt(NamedTuple):
    """One solve to make: its label, the solver role and the initial point.

    Attributes
    ----------
    label : str
        The start (:data:`START_ROLES`), with ``"/cold"`` or ``"/ipopt"`` appended for each retry
        (:func:`retry`); reported in :attr:`MPCSolution.starts`.
    role : {"warm", "cold", "ipopt"}
        Which of the MPC's solvers solves it (:data:`WARM`, :data:`COLD`, :data:`IPOPT`).
    w0 : ndarray
        Primal initial guess (decision variables of :class:`~tcu_lib.control.ocp.OCP`).
    lam_x0, lam_g0 : ndarray or None
        Multipliers of the bounds and of the constraints (a dual warm start), or None.
    """

    label: str
    role: str
    w0: np.ndarray
    lam_x0: np.ndarray | None = None
    lam_g0: np.ndarray | None = None


def usable_warm_start(prev: MPCSolution | None, terminal: str, cost_weight: float) -> MPCSolution | None:
    """``prev`` if the next solve may start from it (the same terminal constraint and cost weight, and an
    equilibrium it aimed at), else None."""
    if (prev is not None and prev.terminal == terminal and prev.cost_weight == cost_weight
            and prev.equilibrium is not None):
        return prev
    return None


def same_target(prev: MPCSolution, eq: Equilibrium, r: float, setpoint: float | None) -> bool:
    """Whether the target of this solve is the previous solve's: the same setpoint when the caller tracks one
    (the offset-free MPC's shifted references), else the same reference and equilibrium."""
    if setpoint is None:
        assert prev.equilibrium is not None  # usable_warm_start
        return (prev.equilibrium is eq or np.array_equal(prev.equilibrium.x, eq.x)) and prev.r == r
    return prev.setpoint == setpoint


def first_starts(warm: bool, same: bool, *, given: bool, has_warm_solver: bool,
                 second_guess: bool) -> tuple[str, ...]:
    """Labels of the first attempts, in order (:data:`START_ROLES` gives their solvers).

    Parameters
    ----------
    warm : bool
        A previous solution to shift exists (:func:`usable_warm_start`).
    same : bool
        Its target is this one (:func:`same_target`; ignored without ``warm``).
    given : bool
        The caller passed an input plan (``initial`` an array; used only without ``warm``).
    has_warm_solver : bool
        The MPC has a dual warm-started solver (``dual_warm_start``).
    second_guess : bool
        After a change of the target also the equilibrium guess.

    Examples
    --------
    >>> first_starts(True, True, given=False, has_warm_solver=True, second_guess=True)
    ('shifted+dual',)
    >>> first_starts(True, False, given=False, has_warm_solver=True, second_guess=True)
    ('shifted', 'cold')
    >>> first_starts(False, False, given=False, has_warm_solver=True, second_guess=True)
    ('cold',)
    """
    if warm:
        first = "shifted+dual" if same and has_warm_solver else "shifted"
        # after a target change the shifted plan aims at the old target
        return (first, "cold") if not same and second_guess else (first,)
    return ("given",) if given else ("cold",)


def time_left(elapsed: float, n_solves: int, max_wall_time: float) -> bool:
    """Whether a further attempt may start: always the first, later ones while ``elapsed`` [s] is at most half
    of ``max_wall_time`` [s] (no time left for a second guess otherwise)."""
    return not (n_solves and elapsed > 0.5 * max_wall_time)


def retry(attempt: Attempt, success: bool, compiled: bool) -> Attempt | None:
    """The retry of a compiled solver's failed attempt, to run next, or None.

    A warm solve is repeated from the same plan with cold multipliers (a jammed warm start), a cold one (the
    NNARX's, or the linear model's QP, which is always cold) with IPOPT from the same guess. ``compiled``:
    the attempt's solver is a compiled one (:class:`~tcu_lib.control.compiled.CompiledSolver`,
    :class:`~tcu_lib.control.linear_qp.CompiledQP`); IPOPT and CasADi's QP solvers are not retried.

    >>> a = Attempt("shifted+dual", WARM, np.zeros(3))
    >>> retry(a, False, True)[:2], retry(a, True, True), retry(a, False, False)
    (('shifted+dual/cold', 'cold'), None, None)
    """
    if success or not compiled:
        return None
    if attempt.role == WARM:
        return Attempt(f"{attempt.label}/cold", COLD, attempt.w0)
    return Attempt(f"{attempt.label}/ipopt", IPOPT, attempt.w0)


def second_chance(label: str, success: bool, second_guess: bool) -> bool:
    """Whether a failed attempt is followed by the equilibrium guess: a failed dual warm start (or a retry of
    it) when ``second_guess`` is on."""
    return label.split("/")[0] == "shifted+dual" and not success and second_guess


def wants_heading(target_changed: bool, best: MPCSolution) -> bool:
    """Whether the plan heading for the target is worth a start (the multi-start, once the queue is empty):
    after a change of the target, or while the kept solution failed or relaxed the terminal constraint."""
    return target_changed or not best.success or best.terminal_relaxed


def better(cand: MPCSolution, best: MPCSolution | None) -> bool:
    """Whether ``cand`` replaces the kept solution ``best``: the first one always, then a converged one when
    the kept one failed or when its NLP objective is lower by more than :data:`IMPROVEMENT_RTOL` (relative,
    plus the same absolute)."""
    if best is None:
        return True
    return cand.success and (not best.success or cand.nlp_objective < best.nlp_objective
                             - IMPROVEMENT_RTOL * (1.0 + abs(best.nlp_objective)))


def reached(sol: MPCSolution) -> bool:
    """Whether a solution converged and meets the terminal equality (to :data:`TERMINAL_TOL`)."""
    return sol.success and sol.terminal_violation <= TERMINAL_TOL


def parallel_batch(queue: list[Attempt], head: Attempt | None) -> list[Attempt]:
    """The attempts of the queue (and the heading start ``head``) that the cold solver solves: known in
    advance and independent, so that :class:`~tcu_lib.control.starts.ParallelStarts` may solve them at once
    (worth it for two or more)."""
    return [a for a in (*queue, *(() if head is None else (head,))) if a.role == COLD]


@dataclass
class Tally:
    """The attempts of one solve so far: the kept solution (:func:`better`), the solver iterations, the starts
    tried and those that reached the target (:func:`reached`), in order.

    Attributes
    ----------
    best : MPCSolution or None
        The kept solution (None before the first attempt).
    iterations, n_solves : int
        Solver iterations and solves over all attempts.
    tried, reached_by : list of str
        Labels of the attempts made, and of those whose solution met the terminal equality.
    """

    best: MPCSolution | None = None
    iterations: int = 0
    n_solves: int = 0
    tried: list[str] = field(default_factory=list)
    reached_by: list[str] = field(default_factory=list)

    def add(self, sol: MPCSolution) -> None:
        """Count the solution of one attempt (its ``start`` the attempt's label)."""
        self.n_solves += 1
        self.iterations += sol.iterations
        self.tried.append(sol.start)
        if reached(sol):
            self.reached_by.append(sol.start)
        if better(sol, self.best):
            self.best = sol

    def result(self) -> MPCSolution:
        """The kept solution with the totals of the solve (``iterations``, ``n_solves``, ``starts``,
        ``reached_by``)."""
        best = self.best
        if best is None:
            raise ValueError("Tally.result: no attempt was made (the first one always runs)")
        best.iterations, best.n_solves = self.iterations, self.n_solves
        best.starts, best.reached_by = tuple(self.tried), tuple(self.reached_by)
        return best
