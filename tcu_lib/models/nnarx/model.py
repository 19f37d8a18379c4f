r"""The NNARX model of the TCU, Section III-C of the paper (eqs. 6-10): the network and its state-space form.

The model predicts the next feed temperature from the last :math:`N` outputs and the last :math:`N+1` inputs,

.. math::  y_{k+1} = \eta(y_k, \dots, y_{k-N+1}, u_k, \dots, u_{k-N}; \Phi)                    \qquad (6)

With the state blocks :math:`z_{i,k} = [y_{k-N+i};\ u_{k-N-1+i}]`, :math:`i = 1..N` (eq. 7), and
:math:`x_k = [z_{1,k}; \dots; z_{N,k}] \in \mathbb{R}^{N(n_y+n_u)}` the model is the state-space system

.. math::  x_{k+1} = A x_k + B_u u_k + B_x \eta(x_k, u_k), \qquad y_k = C x_k                   \qquad (8)

with fixed 0/1 matrices (:func:`state_space_matrices`). The regression function is a one-layer (:math:`M = 1`)
feed-forward network with tanh activation,

.. math::  \eta(x_k, u_k) = U_0\, \tanh(W_1 u_k + U_1 x_k + b_1) + b_0                        \qquad (9, 10)

Conventions
-----------
* Units. Every public method (:meth:`NNARX.step`, :meth:`NNARX.eta`, :meth:`NNARX.output`,
  :meth:`NNARX.to_casadi`) works in plant units: :math:`y` = T_feed [degC], :math:`u = [u_{heat}, u_{cool}]`
  in [0, 1], :math:`x` made of those. The network weights act on *scaled* signals: each channel is mapped
  by :math:`s = (v - \text{bias}) / \text{scale}` with min-max scaling fitted on the training data
  (bias = midpoint, scale = half range, so the training data lie in [-1, 1]; the scaler of ``ssnet``,
  see ``docs/nnarx.md``). Because the scaling is the same for every lag, the state map (8) is the same in
  either set of units; the model unscales :math:`\eta` before it enters (8).
* Time. One step is :data:`~tcu_lib.settings.MODEL_PERIOD_S` = 6 s. Row :math:`k` of a resampled experiment
  (columns ``t``, ``T_feed``, ``u_heat``, ``u_cool``) holds :math:`y_k` and the input :math:`u_k` applied
  after it, so :meth:`NNARX.initial_state` builds :math:`x_k` from rows :math:`k-N..k` and the first input to
  apply is row :math:`k`'s.
* Precision. Float64 throughout (weights, scaling, CasADi export).

Training is in :mod:`~tcu_lib.models.nnarx.training` (losses in :mod:`~tcu_lib.models.nnarx.losses`), the
file format in :mod:`~tcu_lib.models.nnarx.serialization`.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from torch import nn

from ...data.experiments import INPUT_COLUMNS, OUTPUT_COLUMNS, as_experiment_list, experiment_arrays
from ...settings import MODEL_PERIOD_S
from . import serialization
from .statespace import state_from_history, state_space_matrices

#: Lipschitz constant of tanh (used in the stability residual).
L_TANH = 1.0


class NNARX(nn.Module):
    r"""NNARX model of eqs. (6)-(10): state :math:`x \in \mathbb{R}^{N(n_y+n_u)}`, one tanh layer.

    Parameters
    ----------
    N : int
        Number of past outputs (and past inputs) in the state; paper: 8.
    hidden : int
        Neurons of the single hidden layer (M = 1); paper: 10.
    n_y, n_u : int
        Numbers of outputs (1: T_feed) and inputs (2: u_heat, u_cool).
    output_names, input_names : sequence of str, optional
        Experiment columns of the outputs and inputs (default :data:`OUTPUT_COLUMNS`, :data:`INPUT_COLUMNS`).
    seed : int, optional
        Seed of the weight initialisation (a private ``torch.Generator``); None uses torch's global RNG.
    dt : float, default 6.0
        Sampling period of the model [s] (the paper's 6 s; the data must be resampled to it, and an MPC with
        this model runs every ``dt`` seconds).

    Attributes
    ----------
    W1 : Parameter, shape (hidden, n_u)
        Input weights :math:`W_1` of eq. (10).
    U1 : Parameter, shape (hidden, nx)
        State weights :math:`U_1` of eq. (10).
    b1 : Parameter, shape (hidden,)
    U0 : Parameter, shape (n_y, hidden)
        Output weights :math:`U_0` of eq. (9).
    b0 : Parameter, shape (n_y,)
    y_bias, y_scale, u_bias, u_scale : buffers
        Scaling of outputs and inputs (scaled = (value - bias) / scale).

    Notes
    -----
    Initialisation as ``torch.nn.Linear``: every weight and bias uniform in
    :math:`\pm 1/\sqrt{\text{fan-in}}` (fan-in :math:`n_x + n_u` for layer 1, ``hidden`` for the output).
    """

    # buffers (register_buffer): declared for the type checker
    y_bias: torch.Tensor
    y_scale: torch.Tensor
    u_bias: torch.Tensor
    u_scale: torch.Tensor
    A: torch.Tensor
    B_u: torch.Tensor
    B_x: torch.Tensor
    C: torch.Tensor

    def __init__(self, N: int = 8, hidden: int = 10, n_y: int = 1, n_u: int = 2, *,
                 output_names: Sequence[str] | None = None, input_names: Sequence[str] | None = None,
                 seed: int | None = None, dt: float = MODEL_PERIOD_S):
        super().__init__()
        for name, v in (("N", N), ("hidden", hidden), ("n_y", n_y), ("n_u", n_u)):
            if not isinstance(v, int | np.integer) or isinstance(v, bool) or v < 1:
                raise ValueError(f"NNARX: {name} must be an integer >= 1, got {v!r}")
        self.N, self.hidden, self.n_y, self.n_u = int(N), int(hidden), int(n_y), int(n_u)
        if output_names is None:
            output_names = OUTPUT_COLUMNS if n_y == 1 else tuple(f"y{i}" for i in range(n_y))
        if input_names is None:
            input_names = INPUT_COLUMNS if n_u == 2 else tuple(f"u{i}" for i in range(n_u))
        self.output_names, self.input_names = tuple(output_names), tuple(input_names)
        if len(self.output_names) != n_y or len(self.input_names) != n_u:
            raise ValueError(f"NNARX: output_names {self.output_names} / input_names {self.input_names} must "
                             f"have n_y={n_y} / n_u={n_u} entries")
        self.seed = seed
        if not (isinstance(dt, int | float) and not isinstance(dt, bool) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"NNARX: dt must be a sampling period > 0 s, got {dt!r}")
        self.dt = float(dt)
        #: Inputs that are zero in all training data (a heater-only unit's ``u_cool``), set by
        #: :meth:`fit_scaling`: the network never saw them act, so the MPC keeps them at 0 (:attr:`u_max`).
        self.absent_inputs: tuple[str, ...] = ()
        nx = self.nx
        f64 = torch.float64
        gen = torch.Generator().manual_seed(int(seed)) if seed is not None else None

        def uniform(shape, fan_in):
            bound = 1.0 / math.sqrt(fan_in)
            return nn.Parameter((torch.rand(shape, generator=gen, dtype=f64) * 2.0 - 1.0) * bound)

        self.W1 = uniform((self.hidden, n_u), nx + n_u)
        self.U1 = uniform((self.hidden, nx), nx + n_u)
        self.b1 = uniform((self.hidden,), nx + n_u)
        self.U0 = uniform((n_y, self.hidden), self.hidden)
        self.b0 = uniform((n_y,), self.hidden)
        # identity scaling until fit_scaling() is called
        self.register_buffer("y_bias", torch.zeros(n_y, dtype=f64))
        self.register_buffer("y_scale", torch.ones(n_y, dtype=f64))
        self.register_buffer("u_bias", torch.zeros(n_u, dtype=f64))
        self.register_buffer("u_scale", torch.ones(n_u, dtype=f64))
        self.scaling_fitted = False
        A, B_u, B_x, C = state_space_matrices(self.N, n_y, n_u)
        for name, M in (("A", A), ("B_u", B_u), ("B_x", B_x), ("C", C)):
            self.register_buffer(name, torch.from_numpy(M), persistent=False)

    # ---- sizes and configuration ---------------------------------------------------------------------------
    @property
    def nx(self) -> int:
        """State dimension :math:`N (n_y + n_u)` (24 for the paper's model)."""
        return self.N * (self.n_y + self.n_u)

    def architecture(self) -> dict:
        """Architecture as a JSON-ready dict (what :meth:`load` checks)."""
        return {"N": self.N, "hidden": self.hidden, "n_y": self.n_y, "n_u": self.n_u, "M": 1,
                "activation": "tanh", "dt": self.dt, "output_names": list(self.output_names),
                "input_names": list(self.input_names)}

    def extra_repr(self) -> str:
        return f"N={self.N}, hidden={self.hidden}, n_y={self.n_y}, n_u={self.n_u}, nx={self.nx}, dt={self.dt}"

    # ---- scaling -------------------------------------------------------------------------------------------
    @property
    def u_max(self) -> np.ndarray:
        """Upper bounds of the inputs for the MPC: 1, or 0 for an absent input (:attr:`absent_inputs`)."""
        return np.array([0.0 if n in self.absent_inputs else 1.0 for n in self.input_names])

    def fit_scaling(self, experiments, input_bounds: tuple | None = None) -> NNARX:
        """Fit min-max scaling of outputs and inputs on training experiments (DataFrames or (y, u) arrays).

        An input that is zero in every row is recorded as absent (:attr:`absent_inputs`).

        bias = (max + min) / 2, scale = (max - min) / 2 per channel, over all rows of all experiments. A
        channel that is constant in the data gets scale 1 (with a warning): the network cannot learn its
        effect from these data anyway.

        Parameters
        ----------
        experiments : DataFrame, list of DataFrames, or list of (y, u) arrays
        input_bounds : (lo, hi), optional
            Scale the inputs by these bounds instead of the data range (scalars or one value per input),
            e.g. ``(0.0, 1.0)`` so that the whole MPC input range maps to [-1, 1] (as the ``ssnet`` example
            does with its input limits). Default: the data range, like the outputs.
        """
        arrays = self._arrays(experiments, "experiments")
        y = np.concatenate([a[0] for a in arrays])
        u = np.concatenate([a[1] for a in arrays])
        self.absent_inputs = tuple(n for j, n in enumerate(self.input_names) if np.all(u[:, j] == 0.0))
        if input_bounds is not None:
            try:
                lo, hi = (np.broadcast_to(np.asarray(b, dtype=float), (self.n_u,)) for b in input_bounds)
            except (TypeError, ValueError):
                raise ValueError(f"NNARX.fit_scaling: input_bounds must be (lo, hi) with scalars or "
                                 f"{self.n_u} values each, got {input_bounds!r}") from None
            if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
                raise ValueError(f"NNARX.fit_scaling: input_bounds must be finite with hi > lo, got "
                                 f"{input_bounds!r}")
            u = np.vstack([lo, hi])  # the scaling below then maps [lo, hi] to [-1, 1]
        for (bias, scale), v, names in (((self.y_bias, self.y_scale), y, self.output_names),
                                        ((self.u_bias, self.u_scale), u, self.input_names)):
            lo, hi = v.min(axis=0), v.max(axis=0)
            half = (hi - lo) / 2.0
            for j, name in enumerate(names):
                if not half[j] > 0:
                    warnings.warn(f"NNARX.fit_scaling: column {name!r} is constant ({lo[j]!r}) in the "
                                  "training data; using scale 1", stacklevel=2)
                    half[j] = 1.0
            with torch.no_grad():
                bias.copy_(torch.from_numpy((hi + lo) / 2.0))
                scale.copy_(torch.from_numpy(half))
        self.scaling_fitted = True
        return self

    def _arrays(self, experiments, name: str) -> list[tuple[np.ndarray, np.ndarray]]:
        out = []
        for i, e in enumerate(as_experiment_list(experiments, name)):
            if isinstance(e, tuple):  # (y (T,) or (T, n_y), u (T, n_u)) arrays
                y, u = np.asarray(e[0], dtype=float), np.asarray(e[1], dtype=float)
                y = y.reshape(len(y), -1)
                if y.shape[1] != self.n_y or u.shape != (len(y), self.n_u) or not (
                        np.all(np.isfinite(y)) and np.all(np.isfinite(u))):
                    raise ValueError(f"{name}[{i}]: expected finite arrays y ({len(y)}, {self.n_y}) and u "
                                     f"({len(y)}, {self.n_u}), got shapes {y.shape} and {u.shape}")
                out.append((y, u))
            else:
                out.append(experiment_arrays(e, f"{name}[{i}]", self.output_names, self.input_names,
                                             self.dt))
        return out

    @property
    def x_bias(self) -> torch.Tensor:
        """Scaling bias of the state: ``[y_bias, u_bias]`` repeated for the N blocks of eq. (7)."""
        return torch.cat([self.y_bias, self.u_bias]).repeat(self.N)

    @property
    def x_scale(self) -> torch.Tensor:
        """Scaling factor of the state, same block structure as :attr:`x_bias`."""
        return torch.cat([self.y_scale, self.u_scale]).repeat(self.N)

    # ---- the model equations -------------------------------------------------------------------------------
    def _tensor(self, v, width: int, name: str) -> torch.Tensor:
        if isinstance(v, np.ndarray) and not v.flags.writeable:
            v = v.copy()  # e.g. a read-only view from DataFrame.to_numpy(); torch wants writable memory
        t = torch.as_tensor(v, dtype=self.W1.dtype)
        if t.ndim == 0 or t.shape[-1] != width:
            raise ValueError(f"NNARX: {name} must have last dimension {width}, got shape {tuple(t.shape)}")
        return t

    def _eta_scaled(self, xs: torch.Tensor, us: torch.Tensor) -> torch.Tensor:
        # eq. (10), l = M = 1: eta_1 = tanh(W_1 u + U_1 x + b_1)
        h = torch.tanh(us @ self.W1.T + xs @ self.U1.T + self.b1)
        # eq. (9): eta = U_0 eta_1 + b_0
        return h @ self.U0.T + self.b0

    def eta(self, x, u) -> torch.Tensor:
        r"""Regression function :math:`\eta(x_k, u_k) = y_{k+1}` of eqs. (6), (9), (10), plant units.

        Parameters
        ----------
        x : array or Tensor, shape (..., nx)
            State :math:`x_k` (degC and [0, 1] entries, ordering of eq. 7).
        u : array or Tensor, shape (..., n_u)
            Input :math:`u_k`. Leading dimensions broadcast against those of ``x``.

        Returns
        -------
        Tensor, shape (..., n_y)
            Predicted :math:`y_{k+1}` [degC].
        """
        x = self._tensor(x, self.nx, "x")
        u = self._tensor(u, self.n_u, "u")
        ys = self._eta_scaled((x - self.x_bias) / self.x_scale, (u - self.u_bias) / self.u_scale)
        return self.y_bias + self.y_scale * ys

    def output(self, x) -> torch.Tensor:
        r"""Output map :math:`g(x_k) = C x_k = y_k` of eq. (8); shape (..., n_y)."""
        x = self._tensor(x, self.nx, "x")
        return x @ self.C.T

    def step(self, x, u) -> torch.Tensor:
        r"""State update :math:`f(x_k, u_k)` of eq. (8), plant units, batched over leading dimensions.

        .. math::  x_{k+1} = A x_k + B_u u_k + B_x \eta(x_k, u_k)

        Parameters
        ----------
        x : array or Tensor, shape (..., nx)
        u : array or Tensor, shape (..., n_u)

        Returns
        -------
        Tensor, shape (..., nx)
            :math:`x_{k+1}`.
        """
        x = self._tensor(x, self.nx, "x")
        u = self._tensor(u, self.n_u, "u")
        # x_{k+1} = A x_k + B_u u_k + B_x eta(x_k, u_k)   (eq. 8)
        return x @ self.A.T + u @ self.B_u.T + self.eta(x, u) @ self.B_x.T

    def forward(self, x, u) -> torch.Tensor:
        """Same as :meth:`step` (the module's forward pass is the state-space map)."""
        return self.step(x, u)

    def regression(self, y_lags, u_lags) -> torch.Tensor:
        r"""Eq. (6) with the lagged data as arguments, newest first; does not use the matrices of eq. (8).

        Parameters
        ----------
        y_lags : array or Tensor, shape (..., N, n_y)
            :math:`[y_k, y_{k-1}, \dots, y_{k-N+1}]`.
        u_lags : array or Tensor, shape (..., N+1, n_u)
            :math:`[u_k, u_{k-1}, \dots, u_{k-N}]`.

        Returns
        -------
        Tensor, shape (..., n_y)
            :math:`y_{k+1}`.
        """
        y_lags = self._tensor(y_lags, self.n_y, "y_lags")
        u_lags = self._tensor(u_lags, self.n_u, "u_lags")
        N = self.N
        if y_lags.shape[-2] != N or u_lags.shape[-2] != N + 1:
            raise ValueError(f"NNARX.regression: expected y_lags (..., {N}, {self.n_y}) and u_lags "
                             f"(..., {N + 1}, {self.n_u}), got {tuple(y_lags.shape)} and "
                             f"{tuple(u_lags.shape)}")
        # z_i = [y_{k-N+i}; u_{k-N-1+i}] (eq. 7); with newest-first lags y_{k-j} = y_lags[j]
        z = [torch.cat([y_lags[..., N - i, :], u_lags[..., N + 1 - i, :]], -1) for i in range(1, N + 1)]
        return self.eta(torch.cat(z, -1), u_lags[..., 0, :])

    def simulate(self, x0, u_seq, return_states: bool = False):
        r"""Free-run (open-loop) simulation with :meth:`step`: :math:`y_{k+1}, \dots, y_{k+K}`.

        Parameters
        ----------
        x0 : array or Tensor, shape (..., nx)
            Initial state :math:`x_k`.
        u_seq : array or Tensor, shape (..., K, n_u)
            Inputs :math:`u_k, \dots, u_{k+K-1}`.
        return_states : bool
            Also return the states :math:`x_{k+1}, \dots, x_{k+K}`.

        Returns
        -------
        y : Tensor, shape (..., K, n_y)
        x : Tensor, shape (..., K, nx), only if ``return_states``
        """
        x = self._tensor(x0, self.nx, "x0")
        u_seq = self._tensor(u_seq, self.n_u, "u_seq")
        if u_seq.ndim < 2:
            raise ValueError(f"NNARX.simulate: u_seq must have shape (..., K, {self.n_u}), got "
                             f"{tuple(u_seq.shape)}")
        ys, xs = [], []
        for j in range(u_seq.shape[-2]):
            x = self.step(x, u_seq[..., j, :])
            xs.append(x)
            ys.append(self.output(x))
        y = torch.stack(ys, -2)
        return (y, torch.stack(xs, -2)) if return_states else y

    # ---- data helpers --------------------------------------------------------------------------------------
    def initial_state(self, df: pd.DataFrame, k: int) -> torch.Tensor:
        r"""State :math:`x_k` from a resampled experiment: outputs of rows :math:`k-N+1..k`, inputs of rows
        :math:`k-N..k-1` (eq. 7). The next input to apply is row ``k``'s :math:`u_k`.

        Parameters
        ----------
        df : DataFrame
            Resampled experiment (columns ``t``, outputs, inputs; period :attr:`dt`).
        k : int
            Current row, ``N <= k < len(df)``.
        """
        y, u = experiment_arrays(df, "initial_state: df", self.output_names, self.input_names, self.dt)
        if not isinstance(k, int | np.integer) or not self.N <= k < len(y):
            raise ValueError(f"NNARX.initial_state: k must be an integer in [{self.N}, {len(y) - 1}] (N past "
                             f"rows are needed), got {k!r}")
        return torch.as_tensor(state_from_history(y[k - self.N + 1:k + 1], u[k - self.N:k]))

    def predict(self, df: pd.DataFrame, k: int, horizon: int) -> np.ndarray:
        r"""Open-loop prediction from row ``k`` of an experiment, as in Fig. 5 of the paper.

        Returns :math:`\hat y_{k+1}, \dots, \hat y_{k+h}` (shape (h,) for one output, else (h, n_y)) from the
        measured state :math:`x_k` and the measured inputs of rows :math:`k..k+h-1`.
        """
        if not isinstance(horizon, int | np.integer) or horizon < 1 or k + horizon > len(df):
            raise ValueError(f"NNARX.predict: horizon must be an integer >= 1 with k + horizon <= len(df) = "
                             f"{len(df)}, got k={k!r}, horizon={horizon!r}")
        x0 = self.initial_state(df, k)
        u = df[list(self.input_names)].to_numpy(dtype=float)[k:k + horizon]
        with torch.no_grad():
            y = self.simulate(x0, u).numpy()
        return y[:, 0] if self.n_y == 1 else y

    # ---- stability -----------------------------------------------------------------------------------------
    def _stability_residual_tensor(self) -> torch.Tensor:
        # nu = ||U_0||_2 ||U_1||_2 - 1 / (L_sigma sqrt(N))   (bonassi2021nnarx as in ssnet; M = 1)
        norm = lambda M: torch.linalg.matrix_norm(M, ord=2)
        return norm(self.U0) * norm(self.U1) - 1.0 / (L_TANH * math.sqrt(self.N))

    def stability_residual(self) -> float:
        r"""ISS / delta-ISS residual of Bonassi et al. (2021) as implemented in ``ssnet`` (``docs/nnarx.md``).

        .. math::  \nu = \|U_0\|_2 \, \|U_1\|_2 - \frac{1}{L_{\tanh} \sqrt{N}}

        with spectral norms of the weights acting on *scaled* signals; :math:`U_1` is the state part of the
        first-layer weights (:math:`W_1` excluded). :math:`\nu < 0` is the sufficient condition.
        """
        with torch.no_grad():
            return float(self._stability_residual_tensor())

    # ---- CasADi export -------------------------------------------------------------------------------------
    def to_casadi(self) -> dict:
        r"""CasADi Functions of the model, built from the weights with CasADi SX operations only.

        Returns
        -------
        dict
            ``"eta"``: (x, u) -> y_next (eq. 6), ``"f"``: (x, u) -> x_next (eq. 8), ``"g"``: x -> y (eq. 8),
            all in plant units (same as :meth:`step`).
        """
        import casadi as ca

        dm = lambda t: ca.DM(t.detach().to(torch.float64).cpu().numpy())
        W1, U1, b1, U0, b0 = (dm(p) for p in (self.W1, self.U1, self.b1, self.U0, self.b0))
        x_bias, x_scale = dm(self.x_bias), dm(self.x_scale)
        u_bias, u_scale = dm(self.u_bias), dm(self.u_scale)
        y_bias, y_scale = dm(self.y_bias), dm(self.y_scale)
        # sparse 0/1 matrices: the expression graph holds only the shifts
        A, B_u, B_x, C = (ca.sparsify(dm(M)) for M in (self.A, self.B_u, self.B_x, self.C))

        x = ca.SX.sym("x", self.nx)
        u = ca.SX.sym("u", self.n_u)
        xs = (x - x_bias) / x_scale
        us = (u - u_bias) / u_scale
        # eq. (10): eta_1 = tanh(W_1 u + U_1 x + b_1); eq. (9): eta = U_0 eta_1 + b_0 (scaled), then unscale
        h = ca.tanh(W1 @ us + U1 @ xs + b1)
        y_next = y_bias + y_scale * (U0 @ h + b0)
        # x_{k+1} = A x_k + B_u u_k + B_x eta(x_k, u_k)   (eq. 8)
        x_next = A @ x + B_u @ u + B_x @ y_next
        return {
            "eta": ca.Function("eta", [x, u], [y_next], ["x", "u"], ["y_next"]),
            "f": ca.Function("f", [x, u], [x_next], ["x", "u"], ["x_next"]),
            "g": ca.Function("g", [x], [C @ x], ["x"], ["y"]),
        }

    # ---- save / load ---------------------------------------------------------------------------------------
    # ---- save / load (tcu_lib.models.nnarx.serialization) ------------------------------------------------
    def save(self, path: str | Path, data_files: Sequence[str | Path] | None = None,
             training: dict | None = None) -> Path:
        """Write the model to one JSON file, atomically (:func:`tcu_lib.models.nnarx.serialization.save`)."""
        return serialization.save(self, path, data_files=data_files, training=training)

    @classmethod
    def load(cls, path: str | Path, expected: dict | None = None) -> NNARX:
        """Read and validate a model file (:func:`~tcu_lib.models.nnarx.serialization.load`).

        Raises ``ValueError`` naming the file and the field when the file is missing or unusable.
        """
        return serialization.load(path, expected, cls=cls)
