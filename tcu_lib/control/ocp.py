r"""The optimal control problem of eq. (16) as one CasADi NLP, built once per model, horizon and formulation.

.. math::  \min_{\bar u, \bar x} \sum_{i=0}^{N_p-1} l(g(\bar x_i), \bar u_i, r) \quad \text{s.t.} \quad
           \bar x_0 = x, \ \bar x_{i+1} = f(\bar x_i, \bar u_i), \ \bar u_i \in \mathcal U, \
           \bar x_{N_p} = x^{eq}

with the terminal equality softened into an exact l1 penalty (:mod:`tcu_lib.control.mpc` explains why).
The parameters :math:`p = (x, r, x^{eq}, \rho, w)` change from solve to solve. Formulations
(:data:`FORMULATIONS`), all the same problem:

* ``"multiple_shooting"`` (the paper's form): every state is a decision variable, with the dynamics as
  equality constraints (852 variables for the NNARX).
* ``"lifted"`` (default). NNARX: only the inputs and the predicted outputs are variables; each NNARX state
  is a *selection* of measured past data and variables (:mod:`tcu_lib.control.lifted`). Linear model: the
  states are eliminated (the condensed QP in the 60 inputs).
* ``"single_shooting"``: the states eliminated by the recursion, for either model.

A linear model with the heat-loss term has the affine :math:`f(x, u) = A x + B u + c`: every formulation
builds its constraints or its condensed prediction from f itself, so the constant enters each of them
(condensed: :math:`\bar x_i = A^i x + \sum_{j<i} A^{i-1-j} (B \bar u_j + c)`; still a QP). An input the model
marks as absent (``b_c = 0``) gets the upper bound 0 (:attr:`PredictionModel.u_max`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from .cost import stage_cost
from .equilibrium import Equilibrium
from .lifted import lifted_hessian, lifted_jacobian, lifted_x_index, lifted_z_index
from .prediction import PredictionModel

if TYPE_CHECKING:
    from .solution import MPCSolution

#: Formulations of eq. (16).
FORMULATIONS = ("lifted", "multiple_shooting", "single_shooting")
#: Derivatives of the lifted NNARX problem: hand-written in matrix form, or CasADi's automatic ones.
DERIVATIVES = ("hand", "casadi")


class Blocks:
    """Named blocks of a flat vector (decision variables or constraints): offsets, packing, unpacking."""

    def __init__(self):
        self.slices: dict[str, slice] = {}
        self.shapes: dict[str, tuple[int, int]] = {}
        self.n = 0

    def add(self, name: str, rows: int, cols: int = 1) -> None:
        self.slices[name] = slice(self.n, self.n + rows * cols)
        self.shapes[name] = (rows, cols)
        self.n += rows * cols

    def get(self, v: np.ndarray, name: str) -> np.ndarray:
        """Block ``name`` of the flat vector ``v`` as a (rows, cols) array (CasADi's column-major order)."""
        return np.reshape(v[self.slices[name]], self.shapes[name], order="F")

    def put(self, v: np.ndarray, name: str, value) -> None:
        v[self.slices[name]] = np.reshape(np.asarray(value, dtype=float), self.shapes[name]).ravel(order="F")


def _shift_index(blocks: Blocks, names: Sequence[str], keep_first: bool = False) -> np.ndarray:
    """Gather indices that move each of the blocks ``names`` of a flat vector one column to the left (column
    j takes column j + 1; the last column keeps its own values; with ``keep_first`` the first column stays
    too and the shift starts at the second); every other entry stays in place."""
    idx = np.arange(blocks.n)
    for name in names:
        rows, cols = blocks.shapes[name]
        o = blocks.slices[name].start
        start = o + rows * (1 if keep_first else 0)
        idx[start:o + rows * (cols - 1)] = idx[start + rows:o + rows * cols]
    return idx


class OCP:
    r"""One NLP of eq. (16), built once; parameters p = [x (nx), r, x_eq (nx), rho, w] (w: stage-cost factor).

    Decision blocks: ``U`` (2, Np) always; ``Y`` (1, Np) = :math:`\bar y_1..\bar y_{N_p}` (lifted NNARX) or
    ``X`` (nx, Np+1) (multiple shooting) or nothing (single shooting / condensed); the terminal slacks ``sp``,
    ``sm`` (one per *softened* entry of :math:`\bar x_{N_p}`). Constraint blocks: ``dyn`` (the model) and
    ``term`` (:math:`\bar x_{N_p} - x^{eq} = s^+ - s^-` on the softened entries, ``= 0`` on the others).

    Softened entries: all of the linear model's state; the *output* entries of the NNARX state. The input
    entries of the NNARX terminal state are the last N planned inputs, and :math:`u^{eq} \in \mathcal U`, so
    they can always be met: they stay hard (in the lifted form as bounds :math:`\bar u_i = u^{eq}` for
    :math:`i \ge N_p - N`, which IPOPT removes from the problem).
    """

    def __init__(self, m: PredictionModel, Np: int, lam: float, formulation: str, derivatives: str = "hand"):
        self.m, self.Np, self.lam, self.formulation = m, Np, lam, formulation
        nx, nu = m.nx, m.nu
        self.soft = m.soft_entries  # indices of the softened entries of x_Np
        ns = len(self.soft)
        self.np_ = 2 * nx + 3
        p = ca.SX.sym("p", self.np_)
        x0, r, x_eq, rho, w_cost = p[0:nx], p[nx], p[nx + 1:2 * nx + 1], p[2 * nx + 1], p[2 * nx + 2]
        self.lifted = formulation == "lifted" and m.kind == "nnarx"
        V = Blocks()
        V.add("U", nu, Np)
        if self.lifted:
            V.add("Y", 1, Np)
        elif formulation == "multiple_shooting":
            V.add("X", nx, Np + 1)
        V.add("sp", ns)
        V.add("sm", ns)
        self.V = V
        w = ca.SX.sym("w", V.n)
        blk = {name: ca.reshape(w[s], *V.shapes[name]) for name, s in V.slices.items()}
        U, sp, sm = blk["U"], blk["sp"], blk["sm"]

        if self.lifted:
            # z_i = [x_i; u_i] as indices into [w; p]: x_i = [y_{i-N+1}; u_{i-N}; ...; y_i; u_{i-1}] (eq. 7)
            # is a selection of measured past data (in p, from x) and decision variables (Y, U)
            self.z_index = lifted_z_index(m.N, Np, V, V.n)
            wp = ca.vertcat(w, p)
            y_path = [x0[nx - 3]] + [blk["Y"][i] for i in range(Np)]  # y_0 (measured) .. y_Np
            # y_{i+1} = eta(x_i, u_i), i = 0..Np-1  (eq. 6; the shift part of eq. 8 is the selection above)
            dyn = ca.vertcat(*[blk["Y"][i] - m.eta(wp[idx[:nx]], wp[idx[nx:]]) for i, idx in
                               enumerate(self.z_index)])
            x_N = wp[lifted_x_index(m.N, Np, V, V.n)]
            # input entries of x_Np: bounds (see bounds()); output entries: rows with slacks
            term = x_N[self.soft] - x_eq[self.soft] - sp + sm
        else:
            if formulation == "multiple_shooting":
                X = blk["X"]
                # x_0 = x (16b); x_{i+1} = f(x_i, u_i) (16c)
                dyn = ca.vertcat(X[:, 0] - x0, *[X[:, i + 1] - m.f(X[:, i], U[:, i]) for i in range(Np)])
                xs = [X[:, i] for i in range(Np + 1)]
            else:  # single shooting / condensed: x_{i+1} = f(x_i, u_i) substituted
                xs = [x0]
                for i in range(Np):
                    xs.append(m.f(xs[-1], U[:, i]))
                dyn = ca.SX(0, 1)
            y_path = [m.g(xi) for xi in xs]
            x_N = xs[-1]
            E = np.zeros((nx, ns))
            E[self.soft, np.arange(ns)] = 1.0
            # (16e), softened entries: x_Np - x_eq = s+ - s-
            term = x_N - x_eq - ca.DM(E) @ (sp - sm)
        G = Blocks()
        # dyn as (rows, stages): one output per stage (lifted), [x_0 - x, x_{i+1} - f] (multiple shooting)
        G.add("dyn", *((1, Np) if self.lifted else (nx, Np + 1) if formulation == "multiple_shooting"
                       else (0, 0)))
        G.add("term", term.numel())
        self.G = G
        # (16a): sum_{i=0}^{Np-1} l(g(x_i), u_i, r), eq. (14)
        stage = sum(stage_cost(y_path[i], U[:, i], r, lam) for i in range(Np))
        penalty = rho * (ca.sum1(sp) + ca.sum1(sm))
        self.nlp = {"x": w, "p": p, "f": w_cost * stage + penalty, "g": ca.vertcat(dyn, term)}
        # evaluation of a solution: outputs y_0..y_Np, terminal state, both cost parts
        self.evaluate = ca.Function("ocp_evaluate", [w, p], [ca.vertcat(*y_path), x_N, stage, penalty],
                                    ["w", "p"], ["y", "x_N", "stage", "penalty"])
        # open-loop rollout x_1..x_Np under a given input sequence (for consistent initial guesses)
        self.rollout = m.f.mapaccum("rollout", Np)
        self.outputs = m.g.map(Np)
        # hand-written derivatives of the lifted NNARX problem (matrix form; the tests compare them with
        # CasADi's own derivatives of self.nlp); derivatives="casadi" keeps CasADi's
        self.options: dict = {}
        #: Optional compiled rollout (x0, U) -> y_1..y_Np of the lifted NNARX (set by MPC(solver="compiled"))
        self.fast_outputs: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None
        if self.lifted and derivatives == "hand":
            self.options = {"jac_g": lifted_jacobian(m, self), "hess_lag": lifted_hessian(m, self)}
        # gather indices of :meth:`shift` (each block one column to the left, its last column kept)
        stages = [n for n in ("U", "Y", "X") if n in V.slices]
        self._shift_w, self._shift_lam_x = _shift_index(V, stages), _shift_index(V, ["U"])
        # the model rows: with states as variables, dyn = [x_0 - x, x_1 - f(x_0, u_0), ...] keeps its first
        self._shift_lam_g = _shift_index(G, ["dyn"], keep_first="X" in V.slices)

    # -- vectors for nlpsol ---------------------------------------------------------------------------------
    def param(self, x0, r, x_eq, rho, w_cost) -> np.ndarray:
        return np.concatenate([x0, [r], x_eq, [rho, w_cost]])

    def bounds(self, hard: bool, eq: Equilibrium, u_max: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the decision variables: (16d) for the inputs (upper bounds ``u_max``, default the
        model's :attr:`PredictionModel.u_max`; an offset-free NNARX plans its heater's effective duty, whose
        top is lower when the heater is weaker than learnt), the terminal inputs fixed at :math:`u^{eq}`
        (lifted NNARX), the slacks at 0 (hard) or above it (soft)."""
        V = self.V
        lbx = np.full(V.n, -np.inf)
        ubx = np.full(V.n, np.inf)
        top = self.m.u_max if u_max is None else np.minimum(self.m.u_max, u_max)
        # (16d): u in [0, 1]^2; an absent input (u_max = 0) in [0, 0]
        lo, hi = np.zeros((2, self.Np)), np.repeat(top[:, None], self.Np, axis=1)
        if self.lifted:
            # input entries of x_Np = x_eq: the last N inputs equal u_eq (bounds lb = ub)
            lo[:, self.Np - self.m.N:] = hi[:, self.Np - self.m.N:] = eq.u[:, None]
        lbx[V.slices["U"]], ubx[V.slices["U"]] = lo.ravel(order="F"), hi.ravel(order="F")
        for s in ("sp", "sm"):
            lbx[V.slices[s]] = 0.0
            ubx[V.slices[s]] = 0.0 if hard else np.inf  # hard: slacks fixed to 0, eq. (16e) exactly
        return lbx, ubx

    def predict_outputs(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Outputs y_1 .. y_Np of the model's rollout from x0 under the plan U (Np, 2)."""
        if self.fast_outputs is not None:
            return self.fast_outputs(x0, U)
        return np.array(self.outputs(self.rollout(x0, np.asarray(U, dtype=float).T))).ravel()

    def guess(self, x0: np.ndarray, U: np.ndarray, eq: Equilibrium, hard: bool,
              u_max: np.ndarray | None = None) -> np.ndarray:
        """Primal guess from an input plan U (Np, 2), clipped into the input bounds (``u_max`` as for
        :meth:`bounds`): the model's rollout from x0 fills the states/outputs."""
        top = self.m.u_max if u_max is None else np.minimum(self.m.u_max, u_max)
        U = np.clip(np.asarray(U, dtype=float), 0.0, top).copy()
        if self.lifted:
            U[self.Np - self.m.N:] = eq.u  # the fixed terminal inputs
        if self.lifted and self.fast_outputs is not None:
            Y = self.fast_outputs(x0, U)
            w = np.zeros(self.V.n)
            self.V.put(w, "U", U.T)
            self.V.put(w, "Y", Y[None, :])
            if not hard:  # output entries of x_Np: y_{Np-N+1} .. y_Np
                d = Y[self.Np - self.m.N:] - eq.x[self.soft]
                self.V.put(w, "sp", np.maximum(d, 0.0))
                self.V.put(w, "sm", np.maximum(-d, 0.0))
            return w
        X = np.array(self.rollout(x0, U.T))  # (nx, Np): x_1 .. x_Np
        w = np.zeros(self.V.n)
        self.V.put(w, "U", U.T)
        if "Y" in self.V.slices:
            self.V.put(w, "Y", np.array(self.outputs(X)))
        if "X" in self.V.slices:
            self.V.put(w, "X", np.column_stack([x0, X]))
        if not hard:
            d = (X[:, -1] - eq.x)[self.soft]
            self.V.put(w, "sp", np.maximum(d, 0.0))
            self.V.put(w, "sm", np.maximum(-d, 0.0))
        return w

    def shift(self, prev: MPCSolution, x0: np.ndarray, eq: Equilibrium) -> tuple[np.ndarray, ...]:
        """The previous solution shifted by one step with the equilibrium appended (primal, multipliers)."""
        V = self.V
        if prev.w is None or prev.lam_x is None or prev.lam_g is None:
            raise ValueError("OCP.shift: the previous solution holds no primal-dual point")
        # every stage one step earlier (one gather per vector: blocks are column-major, one column per stage);
        # the multipliers' last stage repeats, the plan's last stage is the equilibrium
        w, lam_x, lam_g = prev.w[self._shift_w], prev.lam_x[self._shift_lam_x], prev.lam_g[self._shift_lam_g]
        w[V.slices["U"]][-2:] = eq.u
        if "Y" in V.slices:
            w[V.slices["Y"]][-1] = eq.y
        if "X" in V.slices:
            X = w[V.slices["X"]]
            X[-len(eq.x):] = eq.x
            X[:len(x0)] = x0  # so that x_0 = x (16b) holds at the guess
        return w, lam_x, lam_g
