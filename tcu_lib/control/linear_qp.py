r"""A compiled interior-point QP solver for the linear MPC (eq. 16 with eq. 4): ``MPC(qp_solver="compiled")``.

With the linear model :math:`f(x, u) = A x + B u + c` the condensed problem of :mod:`tcu_lib.control.ocp` is
a convex QP in the 60 planned inputs and the 4 terminal slacks, whose Hessian never changes. The QP solvers
reached through CasADi's ``conic`` interface pay a set-up of their matrices at every call (about 0.3 ms with
qpOASES, :mod:`tcu_lib.control.qp`), more than the solve itself. This module solves the same QP with a
primal-dual interior-point method written for its structure, in C (``csrc/linear_qp.c``, built and cached by
:func:`tcu_lib.control.compiled.build` like the NNARX solver).

Method:

* **States eliminated by simulation.** Every iterate simulates :math:`\bar x_{i+1} = A \bar x_i + B \bar u_i
  + c` from the inputs (eq. 4), so the dynamics always hold and only the two terminal rows
  :math:`\bar x_{N_p} - x^{eq} = s^+ - s^-` (eq. 16e, softened) remain as constraints; the gradient in the
  inputs comes from the adjoint recursion.
* **Newton step by a Riccati recursion.** The Newton matrix in the inputs is :math:`H + \Sigma`, where
  :math:`H = 2 w M^\top M` is the tracking term's Hessian (:math:`M = \partial \bar y / \partial \bar u`) and
  :math:`\Sigma` the diagonal of the bound barriers. Solving with it is an unconstrained linear-quadratic
  problem along the horizon, which a Riccati recursion does in :math:`O(N_p)` operations on 2 x 2 blocks.
  The terminal rows enter by their 2 x 2 Schur complement :math:`\Phi (H + \Sigma)^{-1} \Phi^\top + G^{-1}`
  (:math:`\Phi = \partial \bar x_{N_p} / \partial \bar u`, :math:`G^{-1}` from the slacks' barriers; 0 for
  the hard terminal equality).
* **Mehrotra's predictor-corrector** on the complementarity pairs (bounds of the inputs and the slacks),
  one step length for primal and dual variables (fraction to the boundary 0.995). Fixed inputs (an absent
  cooler's ``u_max = 0``) are held at their bound and left out.
* **Stopping test**: the dual residual below ``tol`` times a scale of the objective's gradient at the start
  (the largest of 1, :math:`w \lambda`, :math:`\rho` when the terminal is soft, and
  :math:`2 w |\bar y_i - r|`), the terminal rows below ``tol`` times :math:`\max(1, \|x^{eq}\|_1)`, and
  the duality gap (the sum of the complementarity products) below ``tol`` times :math:`\max(1, |f|)`.
  Near :math:`f = 0` (the feasibility problem with a reachable target) the objective is therefore accurate
  to about ``tol`` times :math:`\rho` only: a slack of a few 1e-9 K may remain.

The solver starts cold at every tick (a convex QP has one optimum; the guess's inputs are pushed into their
box by a tenth of its width). A solve that does not converge is reported as a failure, and
:class:`~tcu_lib.control.mpc.MPC` solves the same problem again with IPOPT, as for the NNARX's compiled
solver. The QP has degenerate directions (inputs at their bounds, an input cost that is linear): like IPOPT,
an interior-point method ends in the interior of the optimal face, so both return nearly the same plan
(``tests/test_linear_qp.py`` compares them from several states).
"""

from __future__ import annotations

import ctypes
import time
from pathlib import Path
from typing import Any

import numpy as np

from . import compiled
from .ocp import OCP

SOURCE = Path(__file__).with_name("csrc") / "linear_qp.c"
#: Status of the C solver -> the MPC's status string (IPOPT's names where the meaning is the same).
STATUS = {0: "Solve_Succeeded", 1: "Maximum_Iterations_Exceeded", 2: "Invalid_Number_Detected",
          4: "ip_factorization_failed"}
#: Iteration limit of one solve (the closed loop of benchmarks/bench_mpc.py takes 8-16).
MAX_ITER = 100

_lib: Any = None


def _all_zero(v: Any) -> bool:
    """Whether a bound of the terminal rows is 0 (a float, as the MPC passes it, without numpy's ~10 us)."""
    return v == 0.0 if isinstance(v, float | int) else not np.any(np.asarray(v))


def load() -> Any:
    """The compiled library (built on first use), with the argument types of its functions."""
    global _lib
    if _lib is None:
        lib = ctypes.CDLL(str(compiled.build(source=SOURCE)))
        i, d, p = ctypes.c_int, ctypes.c_double, ctypes.c_void_p
        lib.lqp_create.restype = p
        lib.lqp_create.argtypes = [i, p, p, p, p, d]
        lib.lqp_free.restype = None
        lib.lqp_free.argtypes = [p]
        lib.lqp_solve.restype = i
        lib.lqp_solve.argtypes = [p, p]
        lib.lqp_buffer_size.restype = i
        lib.lqp_buffer_size.argtypes = [i]
        lib.lqp_offsets.restype = i
        lib.lqp_offsets.argtypes = [i, p]
        _lib = lib
    return _lib


class Layout(compiled.BufferLayout):
    """Offsets of the one buffer ``lqp_solve`` reads and writes (the order of ``csrc/linear_qp.c``;
    :meth:`c_offsets` gives the C side's, which :class:`CompiledQP` compares with these)."""

    def __init__(self, Np: int):
        # p: the MPC's parameters as they come, [x (2), r, x_eq (2), rho, w]; the outputs U .. xN in one piece
        super().__init__([("p", 7), ("soft", 1), ("ulb", 2 * Np), ("uub", 2 * Np), ("U", 2 * Np), ("sp", 2),
                          ("sm", 2), ("lamx", 2 * Np + 4), ("nu", 2), ("y", Np + 1), ("xN", 2), ("opts", 3),
                          ("info", 7)])

    def offsets(self) -> list[int]:
        """The start of each field in order, then the buffer's length."""
        return [sl.start for sl in self.slices.values()] + [self.n]

    @staticmethod
    def c_offsets(Np: int) -> list[int]:
        """The same list as the compiled solver computes it (``lqp_offsets``)."""
        out = np.zeros(32, dtype=np.intc)
        count = load().lqp_offsets(Np, out.ctypes.data)
        return out[:count].tolist()


class CompiledQP:
    r"""The linear MPC's QP of ``ocp`` on the compiled interior-point solver, called like CasADi's ``nlpsol``
    of ``ocp.nlp``: ``solver(x0=, p=, lbx=, ubx=[, lbg=, ubg=])`` returns a dict with ``x``, ``f``,
    ``lam_x``, ``lam_g`` and, so that the MPC need not evaluate the plan again, ``U`` (Np x 2), ``y``
    (:math:`\bar y_0..\bar y_{N_p}`), ``x_N``, ``stage`` and ``penalty`` (:attr:`OCP.evaluate`'s outputs);
    :meth:`stats` gives ``return_status``, ``iter_count``, ``success`` and ``t_wall_total``.

    Parameters
    ----------
    ocp : OCP
        The linear model's problem in a condensed formulation (``"lifted"`` or ``"single_shooting"``).
    tol : float
        Tolerance of the stopping test (module notes).
    max_iter : int
        Iteration limit (:data:`MAX_ITER`; the MPC's ``max_iter`` is IPOPT's and does not apply here).
    verbose : bool
        Print one line per iteration to stderr.
    """

    def __init__(self, ocp: OCP, tol: float = 1e-8, max_iter: int = MAX_ITER, verbose: bool = False):
        if ocp.m.kind != "linear" or "X" in ocp.V.slices:
            raise ValueError(f"CompiledQP: only the linear model's condensed problem (formulation 'lifted' "
                             f"or 'single_shooting') has a compiled QP solver, got {ocp.m.kind} / "
                             f"{ocp.formulation!r}")
        if not (isinstance(max_iter, int | np.integer) and not isinstance(max_iter, bool) and max_iter >= 1):
            raise ValueError(f"CompiledQP: max_iter must be an integer >= 1, got {max_iter!r}")
        if not (isinstance(tol, float | int) and not isinstance(tol, bool) and 0.0 < tol < np.inf):
            raise ValueError(f"CompiledQP: tol must be a positive number, got {tol!r}")
        self.ocp = ocp
        model = ocp.m.model
        A, B, c, C = (np.ascontiguousarray(v, dtype=float).ravel() for v in (model.A, model.B, model.c,
                                                                              model.C))
        self._lib = load()
        self._handle = self._lib.lqp_create(ocp.Np, A.ctypes.data, B.ctypes.data, c.ctypes.data,
                                            C.ctypes.data, float(ocp.lam))
        if not self._handle:
            raise MemoryError("CompiledQP: lqp_create returned NULL")
        self.layout = Layout(ocp.Np)
        if self.layout.offsets() != Layout.c_offsets(ocp.Np):  # the C side reads the same offsets
            raise RuntimeError(f"CompiledQP: Layout's offsets {self.layout.offsets()} are not those of "
                               f"csrc/linear_qp.c, {Layout.c_offsets(ocp.Np)}")
        self._buf = np.zeros(self.layout.n)
        self._v = {name: self._buf[sl] for name, sl in self.layout.slices.items()}  # views into the buffer
        self._v["opts"][:] = [float(tol), float(int(max_iter)), 1.0 if verbose else 0.0]
        self.opts = self._v["opts"]  # (tol, max_iter, verbose) as the C side reads them
        self._ptr = self._buf.ctypes.data
        V = ocp.V
        self._su, self._ssp, self._ssm = V.slices["U"], V.slices["sp"], V.slices["sm"]
        self._nu = 2 * ocp.Np
        # the outputs U, sp, sm, lamx, nu, y, xN: one piece of the buffer, and each one's place in it
        sl = self.layout.slices
        self._out = slice(sl["U"].start, sl["xN"].stop)
        at = lambda a, b: slice(sl[a].start - self._out.start, sl[b].stop - self._out.start)  # noqa: E731
        self._out_slices = {"w": at("U", "sm"), "lamx": at("lamx", "lamx"), "nu": at("nu", "nu"),
                            "y": at("y", "y"), "xN": at("xN", "xN")}
        # the buffer holds U, sp, sm and their bound multipliers in the NLP's order of w
        if not (self._su.start == 0 and self._ssp.start == self._su.stop and self._ssm.start == self._ssp.stop
                and self._ssm.stop == V.n == 2 * ocp.Np + 4 and ocp.G.n == 2):
            raise RuntimeError("CompiledQP: the NLP's variables are not [U, sp, sm] with two terminal rows")
        self._stats: dict = {}
        #: the last bounds checked and their terminal kind: a new pair of arrays is checked again, arrays
        #: changed in place are not (the MPC never changes them; OCP.bounds makes new ones per target)
        self._checked: tuple | None = None
        self._soft = True

    def __del__(self):
        handle, lib = getattr(self, "_handle", None), getattr(self, "_lib", None)
        if handle and lib is not None:
            lib.lqp_free(handle)
            self._handle = None

    def __call__(self, *, x0, p, lbx, ubx, lbg=0.0, ubg=0.0) -> dict:
        t0 = time.perf_counter()
        v, su = self._v, self._su
        if self._checked is None or self._checked[0] is not lbx or self._checked[1] is not ubx:
            self._soft = self._check_bounds(lbx, ubx)  # once per pair of arrays (the MPC's, per target)
            self._checked = (lbx, ubx)
        if not (_all_zero(lbg) and _all_zero(ubg)):
            raise ValueError(f"CompiledQP: the terminal rows are equalities (lbg = ubg = 0), got lbg "
                             f"{lbg!r}, ubg {ubg!r}")
        lbx, ubx = np.asarray(lbx, dtype=float).ravel(), np.asarray(ubx, dtype=float).ravel()
        lo, hi, soft = lbx[su], ubx[su], self._soft
        v["p"][:] = np.asarray(p, dtype=float).ravel()
        v["soft"][0] = 1.0 if soft else 0.0
        v["ulb"][:], v["uub"][:], v["U"][:] = lo, hi, np.asarray(x0, dtype=float).ravel()[su]
        code = self._lib.lqp_solve(self._handle, self._ptr)
        info = v["info"].tolist()
        out = self._buf[self._out].copy()  # one copy of the outputs; the arrays below are views of it
        o = self._out_slices
        self._stats = {"return_status": STATUS.get(int(code), "unknown"), "success": code == 0,
                       "iter_count": int(info[1]), "mu": info[2], "dual_inf": info[3], "primal_inf": info[4],
                       "t_wall_total": time.perf_counter() - t0}
        w = out[o["w"]]
        return {"x": w, "f": info[0], "lam_x": out[o["lamx"]], "lam_g": out[o["nu"]],
                "U": w[:self._nu].reshape(-1, 2), "y": out[o["y"]], "x_N": out[o["xN"]], "stage": info[5],
                "penalty": info[6]}

    def _check_bounds(self, lbx, ubx) -> bool:
        """Whether the terminal is soft, after checking that the bounds are what the C side solves: finite
        input bounds with lbx <= ubx, slacks >= 0 either free above (soft) or fixed at 0 (hard); anything
        else raises instead of being ignored (:meth:`OCP.bounds` gives the allowed kinds)."""
        lbx, ubx = np.asarray(lbx, dtype=float).ravel(), np.asarray(ubx, dtype=float).ravel()
        s_lo, s_hi = lbx[self._nu:].tolist(), ubx[self._nu:].tolist()
        soft = s_hi == [np.inf] * 4
        if s_lo != [0.0] * 4 or not (soft or s_hi == [0.0] * 4):
            raise ValueError(f"CompiledQP: the slacks' bounds must be [0, inf) (soft terminal) or [0, 0] "
                             f"(hard), got lbx {s_lo}, ubx {s_hi}")
        lo, hi = lbx[self._su], ubx[self._su]
        if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (lo <= hi).all()):
            raise ValueError("CompiledQP: the input bounds must be finite with lbx <= ubx")
        return soft

    def stats(self) -> dict:
        """Statistics of the last call (IPOPT's keys where they exist)."""
        return dict(self._stats)
