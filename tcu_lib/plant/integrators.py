"""The two integrators of the simulated TCU: exact discretization (water) and RK4 (any fluid).

``"exact"`` (fluids with constant properties): with flows, valve state and disturbances held over a
substep, the model is affine-linear in the temperatures; its zero-order-hold discretization over the substep
``h`` is computed once per parameter set (matrix exponential, cached) and the substeps of one second are
composed into one matrix product. ``"rk4"`` (any fluid; required for oil, whose density and heat capacity
depend on temperature): classic fourth-order Runge-Kutta on the nonlinear model at step ``h``; it also
serves as the independent baseline of the exact route in the tests and in ``benchmarks/bench_plant.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.linalg

from .balances import _layout, cooler_conductance
from .params import TCUParams, _c, _Hv, _rho

# ---- integrators ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _ExactDisc:
    """Cached discretization of the affine-linear (constant-property) model over one sample ``dt``.

    State ``x`` (length n = N + 3): ``[T_w, T_fluid[0..N-1], S_feed, S_ret]``; inputs held over the sample
    ``w = [P_el, P_pump, T_amb]``; cooling powers ``Q_j`` per substep j = 0..m-1 (m = dt/h). With
    ``xw = [x, w]`` and the loss energy appended as row n:

    * ``[x(dt); E_loss] = M @ xw + G @ Q``
    * trapezoidal substep means of the return temperature: ``T_ret_bar = Rb @ xw + L @ Q``
      (``L`` is lower-triangular: the cooling of substep j reaches the return sensor only later, and in
      practice only after a full loop, so ``L`` is ~0; it is kept so the composition is exact).
    * valve opening averaged over substep j: ``s_bar_j = u + (s0 - u) a_j``; at the end ``u + (s0 - u) e1``.
    """

    n: int
    M: np.ndarray
    G: np.ndarray
    Rb: np.ndarray
    L: np.ndarray
    a: np.ndarray
    e1: float
    C_nodes: np.ndarray   # heat capacity of each state (0 for the massless sensors) [J/K]
    C_f: float


def _linear_model(p: TCUParams) -> tuple[np.ndarray, ...]:
    """Continuous-time affine model for constant fluid properties (evaluated at T_rho_ref / 0 degC).

    dx/dt = A x + B w + g Q, loss power = ell @ x + ell_w @ w; returns (A, B, g, ell, ell_w, C_nodes).
    """
    lay = _layout(p)
    N = lay.N
    n = N + 3
    rho, c = _rho(p, 0.0), _c(p, 0.0)   # constant for this route (beta_f == c_f1 == 0)
    C_f = rho * lay.q_si * c
    C = np.concatenate([[p.C_w], lay.V * rho * c + lay.Cm])
    A = np.zeros((n, n))
    B = np.zeros((n, 3))
    g = np.zeros(n)
    # (B1) element: C_w dT_w/dt = P_el - hA_w (T_w - T_h)
    A[0, 0], A[0, 1] = -p.hA_w / C[0], p.hA_w / C[0]
    B[0, 0] = 1.0 / C[0]
    # fluid nodes: C_i dT_i/dt = C_f (T_up - T_i) - UA_i (T_i - T_amb) + sources
    for i in range(N):
        k = 1 + i
        up = 1 + (i - 1) % N   # node 0 (tank) is fed by the cooler, node N-1
        A[k, k] -= (C_f + lay.UA[i]) / C[k]
        A[k, up] += C_f / C[k]
        B[k, 2] = lay.UA[i] / C[k]
    # tank: + hA_w (T_w - T_h) + P_pump
    A[1, 1] -= p.hA_w / C[1]
    A[1, 0] += p.hA_w / C[1]
    B[1, 1] = 1.0 / C[1]
    # cooler: - Q
    g[N] = -1.0 / C[N]
    # (B4) sensors: tau_s dT_s/dt = T - T_s, feed at the tank outlet, return at the last return cell
    for k, src in ((N + 1, 1), (N + 2, 1 + lay.i_ret)):
        A[k, k], A[k, src] = -1.0 / p.tau_s, 1.0 / p.tau_s
    ell = np.concatenate([[0.0], lay.UA, [0.0, 0.0]])
    ell_w = np.array([0.0, 0.0, -float(np.sum(lay.UA))])
    C_nodes = np.concatenate([C, [0.0, 0.0]])
    return A, B, g, ell, ell_w, C_nodes


@lru_cache(maxsize=16)
def _exact_disc(p: TCUParams) -> _ExactDisc:
    """Build (once per parameter set) the per-sample matrices of :class:`_ExactDisc`."""
    A, B, g, ell, ell_w, C_nodes = _linear_model(p)
    n = A.shape[0]
    m = p.n_sub
    # Augmented system z = [x, E_loss] with inputs v = [P_el, P_pump, T_amb, Q]; its ZOH discretization
    # over h is the upper blocks of expm([[F, H], [0, 0]] h) (C. Van Loan, IEEE TAC 23(3), 1978).
    F = np.zeros((n + 1, n + 1))
    F[:n, :n] = A
    F[n, :n] = ell
    H = np.zeros((n + 1, 4))
    H[:n, :3] = B
    H[:n, 3] = g
    H[n, :3] = ell_w
    big = np.zeros((n + 5, n + 5))
    big[: n + 1, : n + 1] = F
    big[: n + 1, n + 1:] = H
    E = scipy.linalg.expm(big * p.h)
    Phi, Gam = E[: n + 1, : n + 1], E[: n + 1, n + 1:]
    Gw, Gq = Gam[:, :3], Gam[:, 3]
    # Compose the m substeps. Loss energy starts at 0 each sample, so only the x-columns of Phi matter.
    powers = [np.eye(n + 1)]
    for _ in range(m):
        powers.append(Phi @ powers[-1])
    Phi_m = powers[m]
    Gw_m = sum(powers[j] @ Gw for j in range(m))
    G = np.column_stack([powers[m - 1 - j] @ Gq for j in range(m)])
    M = np.hstack([Phi_m[:, :n], Gw_m])
    # Return temperature at the substep boundaries j = 0..m (Q-free part and Q-response part).
    i_ret = 1 + _layout(p).i_ret
    R = np.zeros((m + 1, n + 3))
    RQ = np.zeros((m + 1, m))
    for j in range(m + 1):
        R[j, :n] = powers[j][i_ret, :n]
        R[j, n:] = sum(powers[j - 1 - i][i_ret] @ Gw for i in range(j)) if j else 0.0
        for i in range(j):
            RQ[j, i] = powers[j - 1 - i][i_ret] @ Gq
    Rb = 0.5 * (R[:-1] + R[1:])
    L = 0.5 * (RQ[:-1] + RQ[1:])
    # valve: s(t) = u + (s0 - u) exp(-t / tau_v); mean over [jh, (j+1)h] is u + (s0 - u) a_j
    if p.tau_v > 0.0:
        r = math.exp(-p.h / p.tau_v)
        a = r ** np.arange(m) * (1.0 - r) * p.tau_v / p.h
        e1 = math.exp(-p.dt / p.tau_v)
    else:
        a, e1 = np.zeros(m), 0.0
    rho, c = _rho(p, 0.0), _c(p, 0.0)
    for arr in (M, G, Rb, L, a, C_nodes):
        arr.setflags(write=False)
    return _ExactDisc(n=n, M=M, G=G, Rb=Rb, L=L, a=a, e1=e1, C_nodes=C_nodes, C_f=rho * _layout(p).q_si * c)


class _ExactStepper:
    """Exact-discretization integrator (constant fluid properties); see :class:`_ExactDisc`."""

    def __init__(self, p: TCUParams, T0: float) -> None:
        self.p = p
        self.d = _exact_disc(p)
        self.N = _layout(p).N
        n = self.d.n
        self.xw = np.empty(n + 3)        # [x, P_el, P_pump, T_amb]
        self.xw[:n] = T0
        self.xw[n + 1] = p.P_pump
        self.s = 0.0                     # valve opening in [0, 1]
        self._eye = np.eye(p.n_sub)
        self._zeros = np.zeros(p.n_sub)
        # The cooling of a substep changes the return temperature of the same second only through the
        # whole loop, so |diag(k) L| is far below machine epsilon for any realistic circuit (~1e-30 for the
        # defaults). As k = s eps C_min <= C_f, the bound C_f max|L| row-sum < 1e-17 means the linear solve
        # below would return its right-hand side exactly; skip it then.
        self._coupled = self.d.C_f * float(np.abs(self.d.L).sum(axis=1).max()) >= 1e-17

    @property
    def x(self) -> np.ndarray:
        return self.xw[: self.d.n]

    def heat_content(self) -> float:
        return float(self.d.C_nodes @ self.xw[: self.d.n])

    def advance(self, P_el: float, u_c: int, T_amb: float, T_cw: float, q_cw: float) -> tuple[float, float]:
        """Advance one sample; returns (cooling energy, loss energy) over it [J]."""
        d, xw, n = self.d, self.xw, self.d.n
        xw[n] = P_el
        xw[n + 2] = T_amb
        ds0 = self.s - u_c
        s_bar = u_c + ds0 * d.a
        self.s = u_c + ds0 * d.e1
        K = cooler_conductance(self.p, d.C_f, q_cw)
        if K == 0.0 or not s_bar.any():
            Q = self._zeros
        else:
            k = K * s_bar
            # Q_j = k_j (T_ret_bar_j - T_cw), T_ret_bar = Rb xw + L Q -> (I - diag(k) L) Q = k (Rb xw - T_cw)
            Q = k * (d.Rb @ xw - T_cw)
            if self._coupled:
                Q = np.linalg.solve(self._eye - k[:, None] * d.L, Q)
        z = d.M @ xw + d.G @ Q
        xw[:n] = z[:n]
        return self.p.h * float(Q.sum()), float(z[n])


class _RK4Stepper:
    """Classic RK4 on the nonlinear model (T-dependent properties), step h.

    State ``y = [T_w, T_fluid[0..N-1], S_feed, S_ret, s, E_loss, E_cool]``; the two energy integrals are
    reset at the start of each sample and integrated with the same stages as the temperatures.
    """

    def __init__(self, p: TCUParams, T0: float) -> None:
        self.p = p
        lay = _layout(p)
        self.lay = lay
        self.N = lay.N
        N = lay.N
        self.y = np.zeros(N + 6)
        self.y[: N + 3] = T0
        self._flux = np.empty(N)

    @property
    def x(self) -> np.ndarray:
        return self.y[: self.N + 3]

    @property
    def s(self) -> float:
        return float(self.y[self.N + 3])

    def heat_content(self) -> float:
        p, lay, N = self.p, self.lay, self.N
        Tf = self.y[1: N + 1]
        return float(p.C_w * self.y[0] + np.sum(lay.V * _Hv(p, Tf) + lay.Cm * Tf))

    def _rhs(self, y: np.ndarray, P_el: float, u_c: float, T_amb: float, T_cw: float,
             q_cw: float) -> np.ndarray:
        """Time derivative of y (see the class docstring) for inputs held over the sample."""
        p, lay, N = self.p, self.lay, self.N
        T_w = y[0]
        Tf = y[1: N + 1]
        rho = p.rho_f * (1.0 - p.beta_f * (Tf - p.T_rho_ref))
        c = p.c_f0 + p.c_f1 * Tf
        C = lay.V * rho * c + lay.Cm
        m_dot = rho[-1] * lay.q_si                       # pump inlet = cooler outlet
        hf = (p.c_f0 + 0.5 * p.c_f1 * Tf) * Tf
        flux = self._flux
        flux[0] = hf[-1] - hf[0]                         # tank fed by the cooler
        np.subtract(hf[:-1], hf[1:], out=flux[1:])
        loss = lay.UA * (Tf - T_amb)
        q_w = p.hA_w * (T_w - Tf[0])
        K = cooler_conductance(p, m_dot * c[-1], q_cw)
        Q = y[N + 3] * K * (Tf[lay.i_ret] - T_cw)
        net = m_dot * flux - loss
        net[0] += q_w + p.P_pump
        net[-1] -= Q
        dy = np.empty_like(y)
        dy[0] = (P_el - q_w) / p.C_w
        dy[1: N + 1] = net / C
        dy[N + 1] = (Tf[0] - y[N + 1]) / p.tau_s
        dy[N + 2] = (Tf[lay.i_ret] - y[N + 2]) / p.tau_s
        dy[N + 3] = (u_c - y[N + 3]) / p.tau_v if p.tau_v > 0.0 else 0.0
        dy[N + 4] = loss.sum()
        dy[N + 5] = Q
        return dy

    def advance(self, P_el: float, u_c: int, T_amb: float, T_cw: float, q_cw: float) -> tuple[float, float]:
        """Advance one sample; returns (cooling energy, loss energy) over it [J]."""
        N, h, y = self.N, self.p.h, self.y
        y[N + 4] = y[N + 5] = 0.0
        if self.p.tau_v == 0.0:
            y[N + 3] = u_c
        args = (P_el, u_c, T_amb, T_cw, q_cw)
        for _ in range(self.p.n_sub):
            k1 = self._rhs(y, *args)
            k2 = self._rhs(y + 0.5 * h * k1, *args)
            k3 = self._rhs(y + 0.5 * h * k2, *args)
            k4 = self._rhs(y + h * k3, *args)
            y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        self.y = y
        return float(y[N + 5]), float(y[N + 4])
