r"""Exact first and second derivatives of the lifted NNARX problem, written in matrix form.

In the lifted formulation of eq. (16) (:mod:`tcu_lib.control.ocp`) the NNARX state :math:`\bar x_i` of
eq. (7) is a window of measured past data and decision variables, so the shift part of eq. (8) is
bookkeeping: :func:`lifted_x_index` and :func:`lifted_z_index` give each stage's arguments as indices into
:math:`[w; p]`. The constraints :math:`\bar y_{i+1} - \eta(\bar x_i, \bar u_i)` of all stages share one
first layer, so their Jacobian and the Hessian of the Lagrangian are a few dense products and a constant
sparse map (:func:`lifted_jacobian`, :func:`lifted_hessian`). They replace CasADi's automatic derivatives of
the same problem (``MPC(derivatives="hand")``, the default; ``"casadi"`` keeps CasADi's); the tests check
that both agree, and ``benchmarks/bench_mpc.py`` times both.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from .prediction import PredictionModel

if TYPE_CHECKING:
    from .ocp import OCP, Blocks


def lifted_x_index(N: int, i: int, V: Blocks, n: int) -> list[int]:
    """Indices into [w; p] of the lifted NNARX state x_i (p starts with the measured state x, eq. 7).

    Sequence position mp = i + j (block j of x_i) holds y_{mp-N+1} and u_{mp-N}: measured (block mp of x) for
    mp < N, else the decision variables Y[mp-N] and U[:, mp-N].
    """
    Y0, U0 = V.slices["Y"].start, V.slices["U"].start
    idx = []
    for j in range(N):
        mp = i + j
        if mp < N:
            idx += [n + 3 * mp, n + 3 * mp + 1, n + 3 * mp + 2]
        else:
            idx += [Y0 + mp - N, U0 + 2 * (mp - N), U0 + 2 * (mp - N) + 1]
    return idx


def lifted_z_index(N: int, Np: int, V: Blocks, n: int) -> list[list[int]]:
    """Indices into [w; p] of z_i = [x_i; u_i], i = 0..Np-1, the arguments of eta in stage i."""
    U0 = V.slices["U"].start
    return [lifted_x_index(N, i, V, n) + [U0 + 2 * i, U0 + 2 * i + 1] for i in range(Np)]


def _first_layer(m: PredictionModel, ocp: OCP) -> tuple:
    """Symbols and the first layer of every stage at once: a_i = A z_i + c (10 x Np), h = tanh(a).

    A = [U_1 / x_scale, W_1 / u_scale] and c = b_1 - U_1 x_bias / x_scale - W_1 u_bias / u_scale carry the
    min-max scaling, so that z is in plant units (eq. 10 as :meth:`NNARX.to_casadi` builds it).
    """
    wts = m.weights()
    A, c = wts.first_layer()
    w, p = ca.MX.sym("x", ocp.V.n), ca.MX.sym("p", ocp.np_)
    Zm = ca.reshape(ca.vertcat(w, p)[[k for idx in ocp.z_index for k in idx]], A.shape[1], ocp.Np)
    h = ca.tanh(ca.mtimes(ca.DM(A), Zm) + ca.repmat(ca.DM(c), 1, ocp.Np))
    return w, p, A, wts.U0, wts.y_scale, h


def _sparse_mx(rows: list[int], cols: list[int], values: ca.MX, shape: tuple[int, int]) -> ca.MX:
    """An MX sparse matrix with nonzeros ``values[k]`` at ``(rows[k], cols[k])`` (no duplicates)."""
    sp = ca.Sparsity.triplet(shape[0], shape[1], rows, cols)
    # the pattern stores its nonzeros column by column: find which triplet lands in each slot
    order = np.array(ca.DM.triplet(rows, cols, ca.DM(np.arange(len(rows)) + 1.0), *shape).nonzeros())
    return ca.MX(sp, values[(order.astype(int) - 1).tolist()])


def lifted_jacobian(m: PredictionModel, ocp: OCP) -> ca.Function:
    r"""Constraints of the lifted NNARX problem and their Jacobian, written with matrix operations.

    :math:`\partial (y_{i+1} - \eta(z_i)) / \partial z_i = -y_s (U_0 \odot (1 - \tanh^2 a_i)) A` (eqs. 9-10)
    for all stages in one product; the other entries (1 for :math:`y_{i+1}`, the terminal rows) are constant.
    """
    V, G, Np, n, nx = ocp.V, ocp.G, ocp.Np, ocp.V.n, m.nx
    w, p, A, U0, ys, h = _first_layer(m, ocp)
    wts = m.weights()
    b0, yb = wts.b0, wts.y_bias
    Y = w[V.slices["Y"]]
    y_hat = yb + ys * (ca.mtimes(ca.DM(U0.reshape(1, -1)), h).T + b0)  # eta, one per stage
    x_N = ca.vertcat(w, p)[lifted_x_index(m.N, Np, V, n)]
    x_eq = p[nx + 1:2 * nx + 1]
    g = ca.vertcat(Y - y_hat, x_N[ocp.soft] - x_eq[ocp.soft] - w[V.slices["sp"]] + w[V.slices["sm"]])
    # d eta_i / d z_i, all stages: (nz x Np)
    dz = ca.mtimes(ca.DM(A.T), (1.0 - h * h) * ca.repmat(ca.DM(U0.reshape(-1, 1)), 1, Np)) * ys
    rows, cols, src = [], [], []  # src >= 0: entry of vec(-dz); -1: constant +1; -2: constant -1
    Yi = V.slices["Y"].start
    for i, idx in enumerate(ocp.z_index):
        rows.append(i)
        cols.append(Yi + i)
        src.append(-1)
        for q, k in enumerate(idx):
            if k < n:
                rows.append(i)
                cols.append(k)
                src.append(i * A.shape[1] + q)
    x_N_index = lifted_x_index(m.N, Np, V, n)
    for j, e in enumerate(ocp.soft):
        row = G.slices["term"].start + j
        rows += [row, row, row]
        cols += [x_N_index[e], V.slices["sp"].start + j, V.slices["sm"].start + j]
        src += [-1, -2, -1]
    vals = ca.vertcat(-ca.vec(dz), ca.DM([1.0, -1.0]))
    nd = A.shape[1] * Np
    pick = [s if s >= 0 else (nd if s == -1 else nd + 1) for s in src]
    J = _sparse_mx(rows, cols, vals[pick], (G.n, n))
    return ca.Function("jac_g", [w, p], [g, J], ["x", "p"], ["g", "jac_g_x"])


def lifted_hessian(m: PredictionModel, ocp: OCP) -> ca.Function:
    r"""Exact Hessian of the Lagrangian of the lifted NNARX problem, written with matrix operations.

    With :math:`a_i = A z_i + c` and :math:`\eta(z) = y_b + y_s (U_0 \tanh(a) + b_0)` (eqs. 9-10),

    .. math::  \nabla^2_z \eta(z_i) = y_s A^\top \mathrm{diag}\big(U_0^\top \odot \tanh''(a_i)\big) A,
               \qquad \tanh'' = -2 \tanh (1 - \tanh^2)

    so the Hessian of :math:`\sigma f + \sum_i \lambda_i (y_{i+1} - \eta(z_i)) + \dots` is
    :math:`2 \sigma w` on :math:`y_1..y_{N_p-1}` minus :math:`\lambda_i \nabla^2 \eta(z_i)` added at the
    variables in :math:`z_i`. Entry (p, q) of a stage block is :math:`\sum_j A_{jp} A_{jq} c_{ij}`: one dense
    product K C (K: 351 x 10 constant, C: 10 x N_p) for all stages, then a constant sparse map that adds the
    overlapping blocks. CasADi's own (SX, entry by entry) Hessian of the same problem takes about 5x longer
    per evaluation; the tests check that both agree.
    """
    V, G, Np, n = ocp.V, ocp.G, ocp.Np, ocp.V.n
    w, p, A, U0, ys, h = _first_layer(m, ocp)
    nz, nh = A.shape[1], A.shape[0]
    pairs = [(a, b) for b in range(nz) for a in range(b + 1)]
    K = np.array([[A[j, a] * A[j, b] for j in range(nh)] for a, b in pairs])
    Y0 = V.slices["Y"].start
    slot: dict[tuple[int, int], int] = {}
    rows, cols = [], []
    for i, idx in enumerate(ocp.z_index):
        for k, (a, b) in enumerate(pairs):
            if idx[a] < n and idx[b] < n:  # both decision variables (else a parameter: no Hessian entry)
                key = (min(idx[a], idx[b]), max(idx[a], idx[b]))
                rows.append(slot.setdefault(key, len(slot)))
                cols.append(i * len(pairs) + k)
    ydiag_keys = [(Y0 + i - 1, Y0 + i - 1) for i in range(1, Np)]  # (y_i - r)^2, i = 1..Np-1
    for key in ydiag_keys:
        slot.setdefault(key, len(slot))
    scatter = ca.DM(ca.Sparsity.triplet(len(slot), Np * len(pairs), rows, cols), 1.0)
    ydiag = np.zeros(len(slot))
    ydiag[[slot[k] for k in ydiag_keys]] = 1.0
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", G.n)
    lam_dyn = lam_g[G.slices["dyn"]]
    # c_ij = -lambda_i y_s U0_j tanh''(a_ij)
    C = (-2.0 * h * (1.0 - h * h)) * ca.repmat(ca.DM(U0.reshape(-1, 1)), 1, Np) * ca.repmat(
        (-ys * lam_dyn).T, nh, 1)
    vals = ca.mtimes(scatter, ca.vec(ca.mtimes(ca.DM(K), C))) + ca.DM(ydiag) * (2.0 * lam_f * p[ocp.np_ - 1])
    keys = list(slot)
    H = _sparse_mx([k[0] for k in keys], [k[1] for k in keys], vals, (n, n))
    return ca.Function("hess_lag", [w, p, lam_f, lam_g], [H], ["x", "p", "lam:f", "lam:g"],
                       ["hess:gamma:x:x"])
