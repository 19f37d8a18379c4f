"""The result of one solve of eq. (16): :class:`MPCSolution`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .equilibrium import Equilibrium
from .ipopt import STATUS_CODES

#: The terminal equality counts as satisfied when max |x_Np - x_eq| is at most this [K, or input units].
TERMINAL_TOL = 1e-6


@dataclass
class MPCSolution:
    r"""Result of one solve of eq. (16) (:meth:`MPC.solve`).

    Attributes
    ----------
    u0 : ndarray (2,)
        First input :math:`\bar u_0` (eq. 17), in [0, 1]^2; NaN when the solve failed.
    u_plan : ndarray (Np, 2)
        :math:`\bar u_0 .. \bar u_{N_p-1}`.
    y_plan : ndarray (Np + 1,)
        Predicted outputs :math:`\bar y_0 = g(x), \bar y_1, .., \bar y_{N_p} = g(\bar x_{N_p})` [degC]:
        ``y_plan[0]`` is the output of the current state, ``y_plan[-1]`` the terminal one.
    x_terminal : ndarray (nx,)
        :math:`\bar x_{N_p}`.
    objective : float
        The cost of eq. (16), :math:`\sum_{i<N_p} l(\bar y_i, \bar u_i, r)` [K^2], without the penalty.
    penalty : float
        :math:`\rho \sum (s^+ + s^-)` (0 for a hard solve; 0 up to round-off when the terminal equality
        holds).
    status : str
        IPOPT's return status, or one of this module's checks (keys of :data:`STATUS_CODES`).
    success : bool
        IPOPT succeeded and every returned number is finite.
    iterations : int
        IPOPT iterations, summed over the solves of this call.
    solve_time : float
        Wall time of the :meth:`MPC.solve` call [s] (initial guess, IPOPT, checks).
    terminal_violation : float
        :math:`\max |\bar x_{N_p} - x^{eq}|` of the returned plan.
    terminal_relaxed : bool
        The terminal equality does not hold (violation > :data:`TERMINAL_TOL`): the soft constraint acted.
    terminal : str
        "soft" or "hard".
    r : float
        The reference of this solve [degC].
    x0 : ndarray (nx,)
        The state it started from.
    equilibrium : Equilibrium or None
        The target (``x``, ``u``, ``y``, ``reachable``); also as ``x_eq``, ``u_eq``, ``y_eq``.
    lam_terminal : float
        Largest magnitude of the multipliers of the softened terminal equalities (compare with rho).
    start : str
        Initial guess of the kept solution: "cold", "shifted", "shifted+dual" or "given".
    n_solves : int
        IPOPT calls made (2 when a second guess was tried, 0 when the checks stopped the solve).
    cost_weight : float
        Factor of the stage cost in this solve (1, except in feasibility checks).
    starts : tuple of str
        Every initial guess IPOPT was started from in this call, in order.
    reached_by : tuple of str
        The starts whose solution met the terminal equality (violation <= :data:`TERMINAL_TOL`).
    setpoint : float
        The reference the caller tracks, when it differs from ``r``: an offset-free MPC solves for
        :math:`r - \hat d` and its setpoint is r (:meth:`MPC.step`); NaN otherwise. The next solve treats the
        target as unchanged while the setpoint is.
    """

    u0: np.ndarray
    u_plan: np.ndarray
    y_plan: np.ndarray
    x_terminal: np.ndarray
    objective: float
    penalty: float
    status: str
    success: bool
    iterations: int
    solve_time: float
    terminal_violation: float
    terminal_relaxed: bool
    terminal: str
    r: float
    x0: np.ndarray
    equilibrium: Equilibrium | None
    lam_terminal: float = math.nan
    start: str = "cold"
    n_solves: int = 1
    cost_weight: float = 1.0
    starts: tuple[str, ...] = ()
    reached_by: tuple[str, ...] = ()
    setpoint: float = math.nan
    w: np.ndarray | None = field(default=None, repr=False)  # primal solution (for the warm start)
    lam_x: np.ndarray | None = field(default=None, repr=False)
    lam_g: np.ndarray | None = field(default=None, repr=False)

    @property
    def x_eq(self) -> np.ndarray | None:
        return None if self.equilibrium is None else self.equilibrium.x

    @property
    def u_eq(self) -> np.ndarray | None:
        return None if self.equilibrium is None else self.equilibrium.u

    @property
    def y_eq(self) -> float:
        return math.nan if self.equilibrium is None else self.equilibrium.y

    @property
    def nlp_objective(self) -> float:
        """What IPOPT minimised: cost_weight * objective + penalty."""
        return self.cost_weight * self.objective + self.penalty

    @property
    def defect(self) -> bool:
        """The kept plan misses the target (terminal constraint relaxed) although another start of the same
        solve reached it: a local minimum was kept; :class:`~tcu_lib.control.MPC` logs it."""
        return bool(self.terminal_relaxed and self.reached_by)

    @property
    def status_code(self) -> int:
        """:data:`STATUS_CODES` of :attr:`status`."""
        return STATUS_CODES.get(self.status, STATUS_CODES["unknown"])
