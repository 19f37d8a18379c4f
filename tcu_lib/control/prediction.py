"""The prediction model of the MPC: what eqs. (15)-(16) need from either identified model.

Both controllers share one code path; only f and g differ, as in the paper. :class:`PredictionModel` wraps a
:class:`~tcu_lib.models.linear.LinearModel` or an :class:`~tcu_lib.models.nnarx.NNARX` and gives the MPC
CasADi functions f, g (and the NNARX's eta), the sizes, the structure of a steady state and, for the
NNARX, its weights as named float64 arrays (:class:`NNARXWeights`, used by the lifted derivatives).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import casadi as ca
import numpy as np
import torch

from ..models.linear import LinearModel
from ..models.nnarx import NNARX
from ..settings import MODEL_PERIOD_S
from .fastcall import BufferedFunction


class NNARXWeights(NamedTuple):
    """Weights and scaling of a one-output NNARX as float64 numpy (eqs. 9-10; scaled = (v - bias) / scale)."""

    W1: np.ndarray  #: input weights of the hidden layer (hidden, n_u)
    U1: np.ndarray  #: state weights of the hidden layer (hidden, nx)
    b1: np.ndarray  #: hidden bias (hidden,)
    U0: np.ndarray  #: output weights, flattened (hidden,)
    b0: float  #: output bias
    x_bias: np.ndarray  #: state scaling (nx,)
    x_scale: np.ndarray
    u_bias: np.ndarray  #: input scaling (n_u,)
    u_scale: np.ndarray
    y_bias: float  #: output scaling
    y_scale: float

    def first_layer(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, c) of the hidden layer in plant units, :math:`a = A z + c` for :math:`z = [x; u]` (eq. 9 with
        the min-max scaling of eq. 10 folded in): A = [U_1 / x_scale, W_1 / u_scale],
        c = b_1 - U_1 x_bias / x_scale - W_1 u_bias / u_scale."""
        A = np.hstack([self.U1 / self.x_scale, self.W1 / self.u_scale])
        c = self.b1 - self.U1 @ (self.x_bias / self.x_scale) - self.W1 @ (self.u_bias / self.u_scale)
        return A, c


class PredictionModel:
    """What the MPC needs from a model: CasADi f, g (and eta), sizes, steady-state structure, weights.

    Parameters
    ----------
    model : LinearModel or NNARX
        With ``dt`` equal to the MPC period (6 s); an NNARX with one output and two inputs.

    Attributes
    ----------
    kind : {"linear", "nnarx"}
    f, g, eta : casadi.Function
        :math:`x_{k+1} = f(x_k, u_k)`, :math:`y_k = g(x_k)`, and for the NNARX
        :math:`y_{k+1} = \\eta(x_k, u_k)`.
    nx, nu : int
        State and input sizes.
    N : int
        The NNARX's window length (0 for the linear model, which has no window).
    soft_entries : list of int
        Entries of the terminal state the soft terminal constraint may relax: the whole state of eq. (4);
        the outputs :math:`y_{k-N+1..k}` of eq. (7) (its input entries can always be met).
    default_r_range : (float, float)
        References the model can be trusted with: the NNARX's training output range (its scaling; outside it
        the network extrapolates), unbounded for the linear model.
    u_max : ndarray (2,)
        Upper bounds of (u_heat, u_cool) in eqs. (15)-(16): 1, or 0 for an input the model marks as absent
        (a unit without cooling valve: ``b_c = 0`` of :attr:`LinearModel.u_max`, or an input the NNARX never
        saw act, :attr:`NNARX.u_max`). A linear model with
        the heat loss needs nothing else here: its f is affine, :math:`f(x, u) = A x + B u + c`.
    """

    def __init__(self, model: Any) -> None:
        if isinstance(model, LinearModel):
            self.kind = "linear"
        elif isinstance(model, NNARX):
            self.kind = "nnarx"
            if model.n_y != 1 or model.n_u != 2:
                raise ValueError(f"MPC: the NNARX must have n_y = 1 (T_feed) and n_u = 2 (u_heat, u_cool), "
                                 f"got n_y={model.n_y}, n_u={model.n_u}")
        else:
            raise ValueError(f"MPC: model must be a tcu_lib.models.linear.LinearModel or a "
                             f"tcu_lib.models.nnarx.NNARX, got {type(model).__name__}")
        dt = float(model.dt)
        if not (math.isfinite(dt) and dt >= 1.0 and dt.is_integer()):
            raise ValueError(f"MPC: model.dt is the controller period, a whole number of seconds >= 1 (the "
                             f"plant and the modulator tick every second; the paper's {MODEL_PERIOD_S:g} s), "
                             f"got {model.dt!r}")
        self.model = model
        fns = model.to_casadi()
        self.f, self.g, self.eta = fns["f"], fns["g"], fns.get("eta")
        # f and g on numpy arrays without CasADi's per-call conversions (one buffer each: a PredictionModel
        # is not for several threads at once, and cannot be deep-copied; tcu_lib.control.fastcall)
        self._f_np, self._g_np = BufferedFunction(self.f), BufferedFunction(self.g)
        xs, us = ca.SX.sym("x", int(model.nx)), ca.SX.sym("u", 2)
        self._fy_np = BufferedFunction(ca.Function("f_and_g", [xs, us], [self.f(xs, us), self.g(xs)],
                                                   ["x", "u"], ["x_next", "y"]))
        self._eta_np = BufferedFunction(self.eta) if self.eta is not None else None
        self.nx, self.nu = int(model.nx), 2
        self.N: int = model.N if isinstance(model, NNARX) else 0
        self.soft_entries = list(range(self.nx)) if self.kind == "linear" else list(range(0, self.nx, 3))
        self.default_r_range = (-math.inf, math.inf)
        self.u_max = np.asarray(model.u_max, dtype=float)  # 0 for an input the model holds absent
        if self.kind == "nnarx" and model.scaling_fitted:
            w = self.weights()
            self.default_r_range = (w.y_bias - w.y_scale, w.y_bias + w.y_scale)

    def weights(self) -> NNARXWeights:
        """The NNARX's weights and scaling (:class:`NNARXWeights`)."""
        mdl = self.model
        if not isinstance(mdl, NNARX):
            raise ValueError("PredictionModel.weights: only an NNARX has network weights")
        a = lambda t: t.detach().to(dtype=torch.float64).cpu().numpy().copy()
        return NNARXWeights(W1=a(mdl.W1), U1=a(mdl.U1), b1=a(mdl.b1), U0=a(mdl.U0).ravel(),
                            b0=float(a(mdl.b0)[0]), x_bias=a(mdl.x_bias), x_scale=a(mdl.x_scale),
                            u_bias=a(mdl.u_bias), u_scale=a(mdl.u_scale), y_bias=float(a(mdl.y_bias)[0]),
                            y_scale=float(a(mdl.y_scale)[0]))

    def x_of(self, y: float, u: Any) -> np.ndarray:
        """State of the steady state with output y and input u (eq. 4: [y, y]; eq. 7: [y; u] N times)."""
        if self.kind == "linear":
            return np.array([y, y], dtype=float)
        return np.tile(np.concatenate([[y], np.asarray(u, dtype=float)]), self.N)

    def f_of(self, x: Any, u: Any) -> np.ndarray:
        """Next state f(x, u) (nx,), evaluated on numpy arrays."""
        return self._f_np(x, u)[0]

    def y_of(self, x: Any) -> float:
        """Output g(x)."""
        return float(self._g_np(x)[0][0])

    def f_and_y(self, x: Any, u: Any) -> tuple[np.ndarray, float]:
        """(f(x, u), g(x)) in one call (the MPC's check of the model at the current state)."""
        f, y = self._fy_np(x, u)
        return f, float(y[0])

    def steady_residual(self, y: float, u: Any) -> float:
        """eta([y; u; ...; y; u], u) - y: zero iff y is a steady output for the input u (NNARX)."""
        if self._eta_np is None:
            raise ValueError("PredictionModel.steady_residual: only an NNARX has eta (eq. 6)")
        return float(self._eta_np(self.x_of(y, u), u)[0][0]) - y


def as_prediction_model(model: Any) -> PredictionModel:
    """``model`` wrapped in a :class:`PredictionModel` (or itself if it already is one)."""
    return model if isinstance(model, PredictionModel) else PredictionModel(model)
