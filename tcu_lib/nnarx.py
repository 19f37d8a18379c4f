r"""Neural NARX (NNARX) model of the TCU, Section III-C/D of the paper (eqs. 6-11).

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
  background.md §3.3). Because the scaling is the same for every lag, the state map (8) is the same in
  either set of units; the model unscales :math:`\eta` before it enters (8).
* Time. One step is :data:`DT` = 6 s. Row :math:`k` of a resampled experiment (columns ``t``, ``T_feed``,
  ``u_heat``, ``u_cool``) holds :math:`y_k` and the input :math:`u_k` applied after it, so
  :meth:`NNARX.initial_state` builds :math:`x_k` from rows :math:`k-N..k` and the first input to apply is
  row :math:`k`'s.
* Precision. Float64 throughout (weights, scaling, CasADi export).

Training (:func:`train`) follows Section III-D: :math:`N_t = 84` random subsequences of :math:`N_s = 133`
steps from the training experiments, :math:`N_v = 32` from a separate validation experiment, the MSE of
eq. (13) after a washout, full batch per epoch, stop when the validation criterion is below ``tol`` = 1e-4
(in scaled output units) or after ``max_epochs``; the best checkpoint by validation loss is kept. Both
readings of eq. (13) are implemented (see :func:`one_step_loss` and :func:`free_run_loss`); the default is
the free run (simulation error), the reason is given in :func:`train`.

Cost and determinism. The free-run loss has a hand-written backpropagation through time (:class:`_FreeRun`,
checked against autograd in the tests); a paper-sized epoch takes about 7 ms against 22 ms for the same
recurrence recorded by autograd, so 1500 epochs take about 20 s on one core (benchmarks/bench_nnarx.py).
:func:`train` runs with a fixed number of torch threads (default 1) and deterministic algorithms, draws the
subsequences from ``np.random.default_rng(seed)`` and initialises the weights from a torch Generator seeded
with ``seed``: the same seed gives bit-identical weights on the same machine and library versions.

File format (:meth:`NNARX.save`): one JSON file holding architecture, scaling, weights (float64 written with
``repr`` precision, which round-trips exactly), a SHA-256 of the weights, training settings, seed and data
hashes. Reasons: one file is written atomically (a weights file plus a separate metadata file can disagree
after a crash); no pickle is executed on load; the 281 numbers are readable from MATLAB or any other tool;
the bytes are identical for identical models, so the file can be hashed and diffed.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from torch import nn
from tqdm import tqdm

from . import __version__, io, paths

#: Sampling period of the model [s]: identification data resampled to tau_t = 6 s (Section III-A), the MPC
#: period tau_s = 6 s (Section V).
DT = 6.0
#: Output and input columns of a resampled experiment (tcu_lib.data.resample), in the model's order.
OUTPUT_COLUMNS = ("T_feed",)
INPUT_COLUMNS = ("u_heat", "u_cool")
#: ``kind`` field of the saved JSON and its format version.
KIND = "tcu_lib.nnarx.NNARX"
FORMAT_VERSION = 1
#: Lipschitz constant of tanh (used in the stability residual).
L_TANH = 1.0
#: Relative tolerance on the sampling period of an experiment's ``t`` column (timestamps are floats).
_DT_RTOL = 1e-6

LOSS_MODES = ("free_run", "one_step")


# ----------------------------------------------------------------------------------------------------------
# Fixed matrices of eq. (8) and the state of eq. (7)
# ----------------------------------------------------------------------------------------------------------
def state_space_matrices(N: int, n_y: int = 1, n_u: int = 2) -> tuple[np.ndarray, ...]:
    r"""The fixed 0/1 matrices :math:`A, B_u, B_x, C` of eq. (8) for the state ordering of eq. (7).

    .. math::

        A = S_N \otimes I_{n_y+n_u}, \quad
        B_u = e_N \otimes \begin{bmatrix} 0_{n_y \times n_u} \\ I_{n_u} \end{bmatrix}, \quad
        B_x = e_N \otimes \begin{bmatrix} I_{n_y} \\ 0_{n_u \times n_y} \end{bmatrix}, \quad
        C = e_N^\top \otimes \begin{bmatrix} I_{n_y} & 0_{n_y \times n_u} \end{bmatrix}

    :math:`S_N` has ones on the first superdiagonal (block shift :math:`z_{i,k+1} = z_{i+1,k}`) and
    :math:`e_N` is the N-th unit vector: the new last block is :math:`[\eta(x_k,u_k); u_k] = [y_{k+1}; u_k]`
    and :math:`C` reads :math:`y_k` from the last block.

    Parameters
    ----------
    N : int
        Number of past outputs in the state (>= 1).
    n_y, n_u : int
        Numbers of outputs and inputs (>= 1).

    Returns
    -------
    A : ndarray, shape (nx, nx)
    B_u : ndarray, shape (nx, n_u)
    B_x : ndarray, shape (nx, n_y)
    C : ndarray, shape (n_y, nx)
        With ``nx = N * (n_y + n_u)``, float64.
    """
    for name, v in (("N", N), ("n_y", n_y), ("n_u", n_u)):
        if not isinstance(v, int | np.integer) or isinstance(v, bool) or v < 1:
            raise ValueError(f"state_space_matrices: {name} must be an integer >= 1, got {v!r}")
    nz = n_y + n_u
    S_N = np.eye(N, k=1)
    e_N = np.zeros((N, 1))
    e_N[-1, 0] = 1.0
    A = np.kron(S_N, np.eye(nz))
    B_u = np.kron(e_N, np.vstack([np.zeros((n_y, n_u)), np.eye(n_u)]))
    B_x = np.kron(e_N, np.vstack([np.eye(n_y), np.zeros((n_u, n_y))]))
    C = np.kron(e_N.T, np.hstack([np.eye(n_y), np.zeros((n_y, n_u))]))
    return A, B_u, B_x, C


def state_from_history(y_past, u_past):
    r"""NNARX state :math:`x_k` of eq. (7) from measured past data (chronological order).

    Parameters
    ----------
    y_past : array or Tensor, shape (..., N) or (..., N, n_y)
        :math:`[y_{k-N+1}, \dots, y_k]` (oldest first, the last entry is the current measurement).
    u_past : array or Tensor, shape (..., N, n_u)
        :math:`[u_{k-N}, \dots, u_{k-1}]` (oldest first; the input :math:`u_k` is not part of the state).

    Returns
    -------
    x : same type as ``u_past``, shape (..., N * (n_y + n_u))
        :math:`[z_1; \dots; z_N]` with :math:`z_i = [y_{k-N+i}; u_{k-N-1+i}]`.
    """
    is_torch = isinstance(u_past, torch.Tensor) or isinstance(y_past, torch.Tensor)
    lib_cat = torch.cat if is_torch else np.concatenate
    if is_torch:
        y_past = torch.as_tensor(y_past, dtype=torch.float64)
        u_past = torch.as_tensor(u_past, dtype=torch.float64)
    else:
        y_past = np.asarray(y_past, dtype=float)
        u_past = np.asarray(u_past, dtype=float)
    if u_past.ndim < 2:
        raise ValueError("state_from_history: u_past must have shape (..., N, n_u), got "
                         f"{tuple(u_past.shape)}")
    if y_past.ndim == u_past.ndim - 1:  # (..., N): one output
        y_past = y_past[..., None]
    N = u_past.shape[-2]
    if y_past.shape[:-1] != u_past.shape[:-1]:
        raise ValueError(f"state_from_history: y_past has shape {tuple(y_past.shape)} and u_past "
                         f"{tuple(u_past.shape)}; expected the same leading shape (..., N={N})")
    # z_i = [y_{k-N+i}; u_{k-N-1+i}]  (eq. 7): row i-1 of both chronological arrays, output first
    z = lib_cat([y_past, u_past], -1)
    return z.reshape(*z.shape[:-2], N * z.shape[-1])


# ----------------------------------------------------------------------------------------------------------
# Experiments
# ----------------------------------------------------------------------------------------------------------
def _experiment_arrays(df, name: str, output_names: Sequence[str], input_names: Sequence[str],
                       dt: float = DT) -> tuple[np.ndarray, np.ndarray]:
    """Validate one resampled experiment; return (y (T, n_y), u (T, n_u)) as float64 arrays."""
    if not isinstance(df, pd.DataFrame):
        raise ValueError(f"{name}: expected a pandas DataFrame (a resampled experiment), got "
                         f"{type(df).__name__}")
    needed = ["t", *output_names, *input_names]
    missing = [c for c in needed if c not in df.columns]
    if missing:
        raise ValueError(f"{name}: missing column(s) {missing}; expected at least {needed}")
    arrays = {}
    for c in needed:
        try:
            a = df[c].to_numpy(dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: column {c!r} is not numeric") from None
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise ValueError(f"{name}: column {c!r} has a non-finite value at row {int(bad[0])} "
                             f"({bad.size} such rows)")
        arrays[c] = a
    t = arrays["t"]
    if t.size >= 2:
        steps = np.diff(t)
        bad = np.flatnonzero(np.abs(steps - dt) > _DT_RTOL * dt)
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"{name}: column 't' steps by {float(steps[i])!r} s between rows {i} and "
                             f"{i + 1}; expected a uniform period of {dt} s (resample the log first)")
    y = np.stack([arrays[c] for c in output_names], axis=1)
    u = np.stack([arrays[c] for c in input_names], axis=1)
    return y, u


def _as_experiment_list(obj, name: str) -> list:
    if isinstance(obj, pd.DataFrame):
        return [obj]
    if isinstance(obj, Sequence) and not isinstance(obj, str) and len(obj) > 0:
        return list(obj)
    raise ValueError(f"{name}: expected a DataFrame or a non-empty list of DataFrames, got "
                     f"{type(obj).__name__}")


def _array_sha256(*arrays: np.ndarray) -> str:
    """SHA-256 of float64 arrays (C order), identifying the data a model was trained on."""
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype="<f8").tobytes())
    return h.hexdigest()


@dataclass(frozen=True)
class Subsequences:
    """Fixed-length windows cut from experiments (the TBPTT subsequences of Section III-D), plant units.

    Attributes
    ----------
    y : Tensor, shape (S, L, n_y)
        Outputs [degC].
    u : Tensor, shape (S, L, n_u)
        Inputs in [0, 1]; row j of ``u`` is applied after the measurement in row j of ``y``.
    experiment, start : ndarray of int, shape (S,)
        Source experiment index and first row of each window.
    """

    y: torch.Tensor
    u: torch.Tensor
    experiment: np.ndarray
    start: np.ndarray

    def __len__(self) -> int:
        return int(self.y.shape[0])


def sample_subsequences(experiments: Sequence[tuple[np.ndarray, np.ndarray]], n: int, length: int,
                        rng: np.random.Generator) -> Subsequences:
    r"""Draw ``n`` windows of ``length`` rows from experiments given as (y, u) arrays.

    As in ``ssnet.data.tbptt`` (background.md §3.3), the experiment is drawn with probability proportional
    to its number of windows and the start uniformly, with replacement. One difference: ssnet weights by
    :math:`T - L` and draws starts in :math:`[0, T-L)`, which omits the last window; here the weight is the
    number of windows :math:`T - L + 1` and the start is uniform in :math:`\{0, \dots, T-L\}`, so every window
    of every experiment is equally likely.

    Parameters
    ----------
    experiments : list of (y (T, n_y), u (T, n_u)) arrays
    n : int
        Number of windows (>= 1).
    length : int
        Rows per window.
    rng : numpy.random.Generator
        Source of randomness (seeded by the caller).
    """
    if not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"sample_subsequences: n must be an integer >= 1, got {n!r}")
    if not isinstance(length, int | np.integer) or length < 2:
        raise ValueError(f"sample_subsequences: length must be an integer >= 2, got {length!r}")
    lengths = np.array([y.shape[0] for y, _ in experiments])
    windows = np.maximum(lengths - length + 1, 0)
    if windows.sum() == 0:
        raise ValueError(f"sample_subsequences: every experiment is shorter than length={length} rows "
                         f"(lengths {lengths.tolist()})")
    experiment = rng.choice(len(experiments), size=n, p=windows / windows.sum())
    start = rng.integers(0, windows[experiment])
    y = np.stack([experiments[e][0][s:s + length] for e, s in zip(experiment, start, strict=True)])
    u = np.stack([experiments[e][1][s:s + length] for e, s in zip(experiment, start, strict=True)])
    return Subsequences(torch.from_numpy(y), torch.from_numpy(u), experiment, start)


# ----------------------------------------------------------------------------------------------------------
# The model
# ----------------------------------------------------------------------------------------------------------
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

    def __init__(self, N: int = 8, hidden: int = 10, n_y: int = 1, n_u: int = 2, *,
                 output_names: Sequence[str] | None = None, input_names: Sequence[str] | None = None,
                 seed: int | None = None):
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
        self.dt = DT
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
    def fit_scaling(self, experiments, input_bounds: tuple | None = None) -> NNARX:
        """Fit min-max scaling of outputs and inputs on training experiments (DataFrames or (y, u) arrays).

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
        for i, e in enumerate(_as_experiment_list(experiments, name)):
            if isinstance(e, tuple):  # (y (T,) or (T, n_y), u (T, n_u)) arrays
                y, u = np.asarray(e[0], dtype=float), np.asarray(e[1], dtype=float)
                y = y.reshape(len(y), -1)
                if y.shape[1] != self.n_y or u.shape != (len(y), self.n_u) or not (
                        np.all(np.isfinite(y)) and np.all(np.isfinite(u))):
                    raise ValueError(f"{name}[{i}]: expected finite arrays y ({len(y)}, {self.n_y}) and u "
                                     f"({len(y)}, {self.n_u}), got shapes {y.shape} and {u.shape}")
                out.append((y, u))
            else:
                out.append(_experiment_arrays(e, f"{name}[{i}]", self.output_names, self.input_names,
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
        y, u = _experiment_arrays(df, "initial_state: df", self.output_names, self.input_names, self.dt)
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
        r"""ISS / delta-ISS residual of bonassi2021nnarx as implemented in ``ssnet`` (background.md §3.3).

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
    _WEIGHTS = ("W1", "U1", "b1", "U0", "b0")

    def _weight_shapes(self) -> dict:
        return {"W1": [self.hidden, self.n_u], "U1": [self.hidden, self.nx], "b1": [self.hidden],
                "U0": [self.n_y, self.hidden], "b0": [self.n_y]}

    @staticmethod
    def _weights_digest(weights: dict) -> str:
        return hashlib.sha256(json.dumps(weights, sort_keys=True, separators=(",", ":")).encode()).hexdigest()

    def save(self, path: str | Path, data_files: Sequence[str | Path] | None = None,
             training: dict | None = None) -> Path:
        """Write the model to one JSON file, atomically (:func:`tcu_lib.io.write_json`).

        Parameters
        ----------
        path : str or Path
            A ``.json`` file, or a folder (then ``<folder>/nnarx.json``). Relative paths are taken relative to
            the repository root (:func:`tcu_lib.paths.resolve`).
        data_files : list of paths, optional
            Data files the model was identified from; their SHA-256 is recorded.
        training : dict, optional
            Training settings and summary (e.g. :attr:`TrainResult.settings`); must be JSON-serialisable.

        Returns
        -------
        Path
            The file written.
        """
        target = _model_file(path)
        weights = {n: getattr(self, n).detach().to(torch.float64).tolist() for n in self._WEIGHTS}
        files = []
        for f in data_files or []:
            p = paths.resolve(f)
            try:
                shown = str(p.relative_to(paths.ROOT))
            except ValueError:
                shown = str(p)
            files.append({"path": shown, "sha256": io.sha256_file(p)})
        training = dict(training or {})
        doc = {
            "kind": KIND,
            "format_version": FORMAT_VERSION,
            "architecture": self.architecture(),
            "scaling": {"method": "minmax", "fitted": self.scaling_fitted,
                        **{n: getattr(self, n).tolist() for n in ("y_bias", "y_scale", "u_bias", "u_scale")}},
            "weights": weights,
            "weights_sha256": self._weights_digest(weights),
            "stability_residual": self.stability_residual(),
            "seed": training.get("seed", self.seed),
            "training": training,
            "data_files": files,
            "versions": {"tcu_lib": __version__, "torch": torch.__version__.split("+")[0]},
        }
        try:
            io.write_json(target, doc)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"NNARX.save: {target}: 'training' must be JSON-serialisable with finite "
                             f"numbers: {exc}") from None
        return target

    @classmethod
    def load(cls, path: str | Path, expected: dict | None = None) -> NNARX:
        """Read a model written by :meth:`save`, validating every field.

        Parameters
        ----------
        path : str or Path
            The ``.json`` file or its folder (``nnarx.json``).
        expected : dict, optional
            Architecture fields the caller requires (e.g. ``{"N": 8, "hidden": 10}``).

        Raises
        ------
        ValueError
            Naming the file and the field, for corrupt or truncated JSON, another kind or format version, an
            architecture that differs from ``expected``, weights of the wrong shape or non-finite values, a
            weights checksum that does not match, or invalid scaling.
        """
        target = _model_file(path)
        if not target.is_file():
            raise FileNotFoundError(f"NNARX.load: no model file {target}")
        try:
            doc = json.loads(target.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"NNARX.load: {target}: not valid JSON ({exc}); the file is corrupt or "
                             "truncated") from None

        def fail(fieldname, msg):
            raise ValueError(f"NNARX.load: {target}: field {fieldname!r} {msg}")

        if not isinstance(doc, dict):
            fail("<root>", f"must be a JSON object, got {type(doc).__name__}")
        if doc.get("kind") != KIND:
            fail("kind", f"is {doc.get('kind')!r}, expected {KIND!r} (not an NNARX model file)")
        if doc.get("format_version") != FORMAT_VERSION:
            fail("format_version", f"is {doc.get('format_version')!r}, expected {FORMAT_VERSION}")
        arch = doc.get("architecture")
        if not isinstance(arch, dict):
            fail("architecture", "is missing or not an object")
        for key in ("N", "hidden", "n_y", "n_u"):
            v = arch.get(key)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                fail(f"architecture.{key}", f"is {v!r}, expected an integer >= 1")
        if arch.get("M", 1) != 1 or arch.get("activation", "tanh") != "tanh":
            fail("architecture.M", f"/activation are {arch.get('M')!r}/{arch.get('activation')!r}; only M=1 "
                 "with tanh is supported")
        if arch.get("dt", DT) != DT:
            fail("architecture.dt", f"is {arch.get('dt')!r}, expected {DT}")
        for key, v in (expected or {}).items():
            if arch.get(key) != v:
                fail(f"architecture.{key}", f"is {arch.get(key)!r}, expected {v!r}")
        try:
            model = cls(arch["N"], arch["hidden"], arch["n_y"], arch["n_u"],
                        output_names=arch.get("output_names"), input_names=arch.get("input_names"))
        except ValueError as exc:
            fail("architecture", f"is inconsistent: {exc}")

        weights = doc.get("weights")
        if not isinstance(weights, dict):
            fail("weights", "is missing or not an object")
        shapes = model._weight_shapes()
        tensors = {}
        for name in cls._WEIGHTS:
            tensors[name] = _checked_array(weights.get(name), shapes[name], f"weights.{name}", fail)
        if doc.get("weights_sha256") != cls._weights_digest(weights):
            fail("weights_sha256", "does not match the weights (the file was edited or damaged)")

        scaling = doc.get("scaling")
        if not isinstance(scaling, dict):
            fail("scaling", "is missing or not an object")
        scale_arrays = {}
        for name in ("y_bias", "y_scale", "u_bias", "u_scale"):
            n = model.n_y if name.startswith("y") else model.n_u
            scale_arrays[name] = _checked_array(scaling.get(name), [n], f"scaling.{name}", fail)
            if name.endswith("scale") and not np.all(scale_arrays[name] > 0):
                fail(f"scaling.{name}", f"must be > 0, got {scale_arrays[name].tolist()}")
        with torch.no_grad():
            for name, a in {**tensors, **scale_arrays}.items():
                getattr(model, name).copy_(torch.from_numpy(a))
        model.scaling_fitted = bool(scaling.get("fitted", False))
        model.seed = doc.get("seed")
        return model


def _model_file(path: str | Path) -> Path:
    p = paths.resolve(path)
    return p if p.suffix == ".json" else p / "nnarx.json"


def _checked_array(value, shape: list[int], fieldname: str, fail) -> np.ndarray:
    """A JSON list as a float64 array of exactly ``shape`` with finite entries, else ``fail(field, msg)``."""
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        fail(fieldname, f"is not a numeric array of shape {shape} (ragged or truncated list?)")
    if value is None or list(a.shape) != shape:
        fail(fieldname, f"has shape {list(a.shape) if value is not None else None}, expected {shape} "
             "(other architecture or truncated weights)")
    if not np.all(np.isfinite(a)):
        fail(fieldname, "has non-finite entries")
    return a


# ----------------------------------------------------------------------------------------------------------
# Losses, eq. (13)
# ----------------------------------------------------------------------------------------------------------
def _split_U1(model: NNARX) -> tuple[torch.Tensor, torch.Tensor]:
    """First-layer weights on the output lags and on the input lags, both in chronological lag order.

    Returns ``W_y`` (hidden, N n_y) acting on :math:`[y_{k-N+1}; \\dots; y_k]` and ``W_u`` (hidden, (N+1) n_u)
    acting on :math:`[u_{k-N}; \\dots; u_{k-1}; u_k]` (the last block is :math:`W_1`). Then
    :math:`U_1 x_k + W_1 u_k = W_y Y_k + W_u U_k` exactly (a re-ordering of the same sum).
    """
    U1 = model.U1.reshape(model.hidden, model.N, model.n_y + model.n_u)
    W_y = U1[:, :, :model.n_y].reshape(model.hidden, model.N * model.n_y)
    W_u = torch.cat([U1[:, :, model.n_y:].reshape(model.hidden, model.N * model.n_u), model.W1], dim=1)
    return W_y, W_u


def _windows(v: torch.Tensor, size: int) -> torch.Tensor:
    """Sliding windows over the time axis: (S, L, n) -> (S, L - size + 1, size * n), oldest entry first."""
    w = v.unfold(1, size, 1)  # (S, L - size + 1, n, size)
    return w.transpose(-1, -2).reshape(v.shape[0], v.shape[1] - size + 1, size * v.shape[2])


def _one_step_scaled(model: NNARX, ys: torch.Tensor, us: torch.Tensor, washout: int) -> torch.Tensor:
    """Teacher-forced MSE in scaled units; ``ys`` (S, L, n_y), ``us`` (S, L, n_u) already scaled."""
    N, L = model.N, ys.shape[1]
    P = L - 1 - N  # predictions of y_{k+1} for k = N .. L-2
    W_y, W_u = _split_U1(model)
    # measured regressors: Y_k = [y_{k-N+1}..y_k] (window starting at row k-N+1), U_k = [u_{k-N}..u_k]
    Y = _windows(ys, N)[:, 1:1 + P]
    U = _windows(us, N + 1)[:, :P]
    # eqs. (9)-(10) with U_1 x_k + W_1 u_k = W_y Y_k + W_u U_k
    y_hat = torch.tanh(Y @ W_y.T + U @ W_u.T + model.b1) @ model.U0.T + model.b0
    i0 = washout - N
    # eq. (13): alpha * sum_i sum_{k >= N_w} (y_hat_{k+1} - y_{k+1})^2, alpha = 1 / number of terms
    return torch.mean((y_hat[:, i0:] - ys[:, N + 1 + i0:]) ** 2)


def _free_run_drive(model: NNARX, us: torch.Tensor, P: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Input part of the first layer for every step, and W_y.

    The input lags are measured in both modes, so their contribution :math:`W_u U_k + b_1` is computed for all
    k at once (time-major, shape (P, S, hidden), so that ``drive[j]`` is contiguous); only
    :math:`W_y Y_k` is recurrent.
    """
    W_y, W_u = _split_U1(model)
    drive = (_windows(us, model.N + 1)[:, :P] @ W_u.T + model.b1).transpose(0, 1).contiguous()
    return drive, W_y


def _free_run_forward(drive: torch.Tensor, Y0: torch.Tensor, W_y: torch.Tensor, U0: torch.Tensor,
                      b0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Recurrence of the free run on plain tensors (no autograd graph).

    ``Yfull`` (S, N + P, n_y) holds the measured :math:`y_1..y_N` followed by the predictions, so the window
    :math:`Y_k = [y_{k-N+1}; \dots; y_k]` of step j is the view ``Yfull[:, j:j+N]``; ``Hs`` (P, S, hidden) are
    the hidden activations (kept for the backward pass).
    """
    P, S, hidden = drive.shape
    N, n_y = Y0.shape[1], Y0.shape[2]
    Yfull = torch.empty(S, N + P, n_y, dtype=drive.dtype)
    Yfull[:, :N] = Y0
    Hs = torch.empty(P, S, hidden, dtype=drive.dtype)
    W_yT, U0T = W_y.T, U0.T
    for j in range(P):
        # eq. (10): eta_1 = tanh(W_1 u_k + U_1 x_k + b_1) = tanh(drive_k + W_y Y_k)
        torch.addmm(drive[j], Yfull[:, j:j + N].reshape(S, N * n_y), W_yT, out=Hs[j])
        torch.tanh_(Hs[j])
        # eq. (9): y_{k+1} = U_0 eta_1 + b_0, fed back into the next windows
        Yfull[:, N + j] = torch.addmm(b0, Hs[j], U0T)
    return Yfull, Hs


class _FreeRun(torch.autograd.Function):
    r"""Free-run recurrence with a hand-written backpropagation through time.

    Same values as :func:`_free_run_reference`; the gradients are the same sums (checked against autograd
    in ``tests/test_nnarx.py``) but computed with about five plain tensor operations per step instead of a
    recorded autograd graph, which makes a training epoch several times faster (benchmarks/bench_nnarx.py).

    Backward: :math:`\hat y_j` enters the windows of the N following steps. Going backwards in time, the
    gradient with respect to each window, :math:`\partial L/\partial Y_k = \delta_k W_y` with
    :math:`\delta_k = (g_k U_0) \odot (1 - h_k^2)`, is added into a buffer indexed like ``Yfull``; when step j
    is reached its output gradient :math:`g_j` = direct loss term + buffer entry is complete.
    """

    @staticmethod
    def forward(ctx, drive, Y0, W_y, U0, b0):
        Yfull, Hs = _free_run_forward(drive, Y0, W_y, U0, b0)
        ctx.save_for_backward(Yfull, Hs, W_y, U0)
        return Yfull[:, Y0.shape[1]:].clone()

    @staticmethod
    def backward(ctx, grad_y):
        Yfull, Hs, W_y, U0 = ctx.saved_tensors
        P, S, hidden = Hs.shape
        N, n_y = Yfull.shape[1] - P, Yfull.shape[2]
        G = grad_y.transpose(0, 1).contiguous()  # (P, S, n_y), direct loss gradients
        D = 1.0 - Hs * Hs  # tanh' = 1 - tanh^2
        buf = torch.zeros(N + P, S, n_y, dtype=Hs.dtype)  # gradient w.r.t. Yfull[:, i], via later windows
        dPre = torch.empty_like(Hs)
        GY = torch.empty(P, S, n_y, dtype=Hs.dtype)
        for j in range(P - 1, -1, -1):
            gy = torch.add(G[j], buf[N + j], out=GY[j])
            torch.mul(gy @ U0, D[j], out=dPre[j])
            buf[j:j + N] += (dPre[j] @ W_y).view(S, N, n_y).transpose(0, 1)
        windows = _windows(Yfull, N)[:, :P].transpose(0, 1).reshape(P * S, N * n_y)
        d_drive = dPre
        d_W_y = dPre.reshape(P * S, hidden).T @ windows
        d_U0 = GY.reshape(P * S, n_y).T @ Hs.reshape(P * S, hidden)
        d_b0 = GY.sum(dim=(0, 1))
        return d_drive, None, d_W_y, d_U0, d_b0


def _free_run_scaled(model: NNARX, ys: torch.Tensor, us: torch.Tensor, washout: int,
                     return_predictions: bool = False):
    """Free-run MSE in scaled units: x_N from measured rows, then the model's own outputs are fed back."""
    N, L = model.N, ys.shape[1]
    P = L - 1 - N  # predictions of y_{k+1} for k = N .. L-2
    drive, W_y = _free_run_drive(model, us, P)
    Y0 = ys[:, 1:N + 1]  # y_1 .. y_N measured: the output part of x_N
    if torch.is_grad_enabled():
        y_hat = _FreeRun.apply(drive, Y0, W_y, model.U0, model.b0)
    else:
        y_hat = _free_run_forward(drive, Y0, W_y, model.U0, model.b0)[0][:, N:]
    i0 = washout - N
    # eq. (13): alpha * sum_i sum_{k >= N_w} (y_hat_{k+1} - y_{k+1})^2, alpha = 1 / number of terms
    loss = torch.mean((y_hat[:, i0:] - ys[:, N + 1 + i0:]) ** 2)
    return (loss, y_hat) if return_predictions else loss


def _free_run_reference(model: NNARX, ys: torch.Tensor, us: torch.Tensor, washout: int,
                        return_predictions: bool = False):
    """Same as :func:`_free_run_scaled`, written plainly with autograd recording every step (the reference
    for the tests and the baseline of the benchmark)."""
    N, L = model.N, ys.shape[1]
    P = L - 1 - N
    drive, W_y = _free_run_drive(model, us, P)
    hist = list(ys[:, 1:N + 1].unbind(1))
    preds = []
    for j in range(P):
        Y = torch.cat(hist[-N:], dim=1)  # [y_{k-N+1}, ..., y_k], k = N + j, own predictions after the start
        # eqs. (9)-(10)
        y_next = torch.addmm(model.b0, torch.tanh(torch.addmm(drive[j], Y, W_y.T)), model.U0.T)
        hist.append(y_next)
        preds.append(y_next)
    y_hat = torch.stack(preds, dim=1)
    i0 = washout - N
    loss = torch.mean((y_hat[:, i0:] - ys[:, N + 1 + i0:]) ** 2)
    return (loss, y_hat) if return_predictions else loss


def _scaled(model: NNARX, sub: Subsequences) -> tuple[torch.Tensor, torch.Tensor]:
    dtype = model.W1.dtype
    ys = (sub.y.to(dtype) - model.y_bias) / model.y_scale
    us = (sub.u.to(dtype) - model.u_bias) / model.u_scale
    return ys, us


def _check_washout(model: NNARX, length: int, washout: int | None) -> int:
    washout = model.N if washout is None else washout
    if not isinstance(washout, int | np.integer) or not model.N <= washout <= length - 2:
        raise ValueError(f"washout must be an integer in [N={model.N}, seq_len-2={length - 2}] (the state "
                         f"needs N measured rows), got {washout!r}")
    return int(washout)


def one_step_loss(model: NNARX, sub: Subsequences, washout: int | None = None) -> torch.Tensor:
    r"""Eq. (13) read as one-step (teacher-forced) prediction error, in scaled output units.

    .. math::  \mathcal{L} = \alpha \sum_{i=1}^{N_t} \sum_{k=N_w}^{L-2}
               \big(\eta(x^{\{i\}}_k, u^{\{i\}}_k) - y^{\{i\}}_{k+1}\big)^2                     \qquad (13)

    with every :math:`x_k` built from *measured* data (eq. 7), rows :math:`k = 0..L-1` of each window,
    :math:`\alpha` = 1 / (number of terms), errors divided by ``y_scale``. (Eq. 11 pairs the prediction
    :math:`y_{k+1}` with :math:`y_k`; the intended target is the next measurement, :math:`y_{k+1}`.)
    ``washout`` :math:`N_w \ge N` (default N: the first state needs N rows of data).
    """
    washout = _check_washout(model, sub.y.shape[1], washout)
    return _one_step_scaled(model, *_scaled(model, sub), washout)


def free_run_loss(model: NNARX, sub: Subsequences, washout: int | None = None) -> torch.Tensor:
    r"""Eq. (13) read as simulation error: the same sum as :func:`one_step_loss`, but only :math:`x_N` is
    built from measured data; afterwards the model's own predictions fill the output part of the state
    (the input part is always measured). This is what the MPC uses over its horizon, and what ``ssnet``
    trains (there from a random initial state, hence its washout). Scaled output units.
    """
    washout = _check_washout(model, sub.y.shape[1], washout)
    return _free_run_scaled(model, *_scaled(model, sub), washout)


def loss(model: NNARX, sub: Subsequences, mode: str = "free_run", washout: int | None = None) -> torch.Tensor:
    """Eq. (13) in ``mode`` "free_run" or "one_step" (:func:`free_run_loss`, :func:`one_step_loss`)."""
    if mode == "free_run":
        return free_run_loss(model, sub, washout)
    if mode == "one_step":
        return one_step_loss(model, sub, washout)
    raise ValueError(f"loss: mode must be one of {LOSS_MODES}, got {mode!r}")


def stability_penalty(nu: torch.Tensor, clearance: float = 0.04, omega_plus: float = 8e-4,
                      omega_minus: float = 1e-7, steepness: float = 10.0) -> torch.Tensor:
    r"""Smooth piecewise-linear penalty on the stability residual (``ssnet``'s
    ``GeneralizedPieceWiseRegularizer``; defaults are its example values, background.md §3.3).

    .. math::  \rho(\nu) = \omega^- (\nu + \epsilon) + \frac{\omega^+ - \omega^-}{s}
               \Big(\log\big(1 + e^{s(\nu + \epsilon)}\big) - \log 2\Big)

    slope :math:`\omega^+` for :math:`\nu > -\epsilon`, :math:`\omega^-` well below (it keeps pushing
    :math:`\nu` down gently).
    """
    v = nu + clearance
    return omega_minus * v + (omega_plus - omega_minus) / steepness * (
        torch.nn.functional.softplus(steepness * v) - math.log(2.0))


# ----------------------------------------------------------------------------------------------------------
# Training
# ----------------------------------------------------------------------------------------------------------
@dataclass
class TrainResult:
    """Outcome of :func:`train`.

    Attributes
    ----------
    model : NNARX
        The model with the best checkpoint (lowest validation criterion) loaded.
    history : dict of lists
        Per epoch: ``epoch``; ``train_loss`` (eq. 13 in the training mode, before that epoch's update);
        ``objective`` (train_loss plus the stability penalty, if enabled); ``val_loss`` (the stopping
        criterion: validation eq. 13 in the training mode, after the update); ``val_one_step`` and
        ``val_free_run`` (both validation criteria, after the update); ``stability_residual``. All losses in
        scaled output units (multiply the square root by ``y_scale`` for degC RMSE).
    settings : dict
        Everything needed to repeat the run (JSON-ready; stored by :meth:`save`).
    best_epoch : int
    stopped : str
        "tolerance" (validation criterion below ``tol``) or "max_epochs".
    elapsed_s : float
        Wall time of the epoch loop [s] (not part of ``history``, which is deterministic).
    train_subsequences, val_subsequences : Subsequences
    """

    model: NNARX
    history: dict
    settings: dict
    best_epoch: int
    stopped: str
    elapsed_s: float
    train_subsequences: Subsequences
    val_subsequences: Subsequences
    summary: dict = field(default_factory=dict)

    def to_frame(self) -> pd.DataFrame:
        """History as a DataFrame (one row per epoch), with degC RMSE columns for one output."""
        df = pd.DataFrame(self.history)
        if self.model.n_y == 1:
            s = float(self.model.y_scale[0])
            for c in ("val_one_step", "val_free_run"):
                df[f"{c}_rmse_degC"] = np.sqrt(df[c]) * s
        return df

    def save(self, path: str | Path, data_files: Sequence[str | Path] | None = None) -> Path:
        """Save the model with the training settings and summary (:meth:`NNARX.save`)."""
        training = {**self.settings, "summary": self.summary}
        return self.model.save(path, data_files=data_files, training=training)


def _make_model(model_or_config, seed: int) -> NNARX:
    if isinstance(model_or_config, NNARX):
        return model_or_config
    if model_or_config is None:
        model_or_config = {}
    if not isinstance(model_or_config, dict):
        raise ValueError(f"train: model_or_config must be an NNARX or a dict of its arguments, got "
                         f"{type(model_or_config).__name__}")
    allowed = {"N", "hidden", "n_y", "n_u", "output_names", "input_names"}
    unknown = sorted(set(model_or_config) - allowed)
    if unknown:
        raise ValueError(f"train: model_or_config has unknown key(s) {unknown}; allowed {sorted(allowed)}")
    return NNARX(**model_or_config, seed=seed)


def train(model_or_config: NNARX | dict | None, train_experiments, val_experiment, *,
          loss_mode: str = "free_run", n_train: int = 84, n_val: int = 32, seq_len: int = 133,
          washout: int | None = None, max_epochs: int = 1500, tol: float = 1e-4, lr: float = 3e-3,
          optimizer: str = "adam", stability_regularizer: bool | dict = False, grad_clip: float | None = None,
          seed: int = 0, threads: int = 1, fit_scaling: bool | None = None,
          input_bounds: tuple | None = None, progress: bool = True) -> TrainResult:
    r"""Train an NNARX as in Section III-D: TBPTT subsequences, eq. (13), validation stop and checkpoint.

    Parameters
    ----------
    model_or_config : NNARX or dict or None
        A model to train in place (its weights are the initial guess), or the arguments of :class:`NNARX`
        (None = the paper's defaults), which is then initialised with ``seed``.
    train_experiments : DataFrame or list of DataFrames
        Resampled training experiments (columns ``t``, outputs, inputs; period 6 s).
    val_experiment : DataFrame or list of DataFrames
        The separate validation experiment.
    loss_mode : {"free_run", "one_step"}
        Reading of eq. (13) used for training *and* for the stopping criterion. Default "free_run": the
        model serves as a 30-step predictor in the MPC and is judged by 70-step open-loop predictions
        (Fig. 5), which is the simulation error; eq. (13)'s washout only makes sense for simulation; and the
        cited implementation (``ssnet``) trains in free run. "one_step" is the literal "one-step prediction".
    n_train, n_val, seq_len : int
        :math:`N_t` = 84, :math:`N_v` = 32, :math:`N_s` = 133 (rows per subsequence).
    washout : int, optional
        :math:`N_w`: predictions of :math:`y_{k+1}` count from :math:`k = N_w` on (row index within the
        subsequence). Default and minimum: N (the first state uses rows 0..N).
    max_epochs : int
        Upper limit on the epochs (the paper reports about 1500).
    tol : float
        Stop when the validation criterion (scaled output units) is below ``tol`` (paper: 1e-4).
    lr : float
        Learning rate. Default 3e-3 for Adam, chosen on the test system of benchmarks/bench_nnarx.py (1500
        epochs, free run): with 1e-2 the training loss oscillated (4.9e-4 at epoch 500, 1.0e-3 at 1000);
        1e-3 ended at a validation loss of 1.1e-3 against 7.7e-4 with 3e-3.
    optimizer : {"adam", "rmsprop"}
        Adam (default betas), or RMSprop with ssnet's settings (alpha 0.9, momentum 0.1, centered).
    stability_regularizer : bool or dict
        Add :func:`stability_penalty` of the residual (dict = its keyword arguments). Off by default (the
        paper does not say it enforced the condition). When on, only checkpoints with residual < 0 count.
    grad_clip : float, optional
        Clip the gradient norm to this value (off by default).
    seed : int
        Seeds the weight initialisation (dict config), the subsequence sampler (``np.random.default_rng``) and
        ``torch.manual_seed``.
    threads : int
        torch intra-op threads during training (restored afterwards). Default 1: the matrices are tiny, so a
        single thread is fastest, and a fixed count makes the floating-point reductions repeatable.
    fit_scaling : bool, optional
        Fit the scaling on the training experiments. Default: only if the model's scaling is not fitted yet.
    input_bounds : (lo, hi), optional
        Passed to :meth:`NNARX.fit_scaling` (scale the inputs by fixed bounds instead of the data range).
    progress : bool
        Show a tqdm bar over the epochs.

    Returns
    -------
    TrainResult
    """
    if loss_mode not in LOSS_MODES:
        raise ValueError(f"train: loss_mode must be one of {LOSS_MODES}, got {loss_mode!r}")
    if optimizer not in ("adam", "rmsprop"):
        raise ValueError(f"train: optimizer must be 'adam' or 'rmsprop', got {optimizer!r}")
    for name, v, lo in (("n_train", n_train, 1), ("n_val", n_val, 1), ("max_epochs", max_epochs, 1),
                        ("threads", threads, 1), ("seed", seed, 0)):
        if not isinstance(v, int | np.integer) or isinstance(v, bool) or v < lo:
            raise ValueError(f"train: {name} must be an integer >= {lo}, got {v!r}")
    for name, v in (("lr", lr), ("tol", tol)):
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ValueError(f"train: {name} must be a finite number > 0, got {v!r}")
    if grad_clip is not None and not (isinstance(grad_clip, int | float) and grad_clip > 0):
        raise ValueError(f"train: grad_clip must be None or > 0, got {grad_clip!r}")
    reg_kwargs = None
    if stability_regularizer is True:
        reg_kwargs = {}
    elif isinstance(stability_regularizer, dict):
        reg_kwargs = dict(stability_regularizer)
    elif stability_regularizer is not False:
        raise ValueError("train: stability_regularizer must be a bool or a dict, got "
                         f"{stability_regularizer!r}")

    model = _make_model(model_or_config, seed)
    if model.W1.dtype != torch.float64:
        raise ValueError(f"train: the model must be float64 (got {model.W1.dtype}); call model.double()")
    if not isinstance(seq_len, int | np.integer) or seq_len < model.N + 2:
        raise ValueError(f"train: seq_len must be an integer >= N + 2 = {model.N + 2}, got {seq_len!r}")
    washout = _check_washout(model, seq_len, washout)
    train_arrays = model._arrays(train_experiments, "train_experiments")
    val_arrays = model._arrays(val_experiment, "val_experiment")
    if fit_scaling or (fit_scaling is None and not model.scaling_fitted):
        model.fit_scaling(train_arrays, input_bounds=input_bounds)

    rng = np.random.default_rng(seed)
    sub_t = sample_subsequences(train_arrays, n_train, seq_len, rng)
    sub_v = sample_subsequences(val_arrays, n_val, seq_len, rng)
    settings = {
        "loss_mode": loss_mode, "n_train": int(n_train), "n_val": int(n_val), "seq_len": int(seq_len),
        "washout": washout, "max_epochs": int(max_epochs), "tol": float(tol), "lr": float(lr),
        "optimizer": optimizer, "stability_regularizer": reg_kwargs, "grad_clip": grad_clip,
        "seed": int(seed),
        "threads": int(threads), "scaling": "minmax on the training experiments" + (
            "" if input_bounds is None else f"; inputs by the bounds {np.asarray(input_bounds).tolist()}"),
        "train_data_sha256": [_array_sha256(y, u) for y, u in train_arrays],
        "val_data_sha256": [_array_sha256(y, u) for y, u in val_arrays],
        "train_windows": [[int(e), int(s)] for e, s in zip(sub_t.experiment, sub_t.start, strict=True)],
        "val_windows": [[int(e), int(s)] for e, s in zip(sub_v.experiment, sub_v.start, strict=True)],
        "torch": torch.__version__.split("+")[0],
    }

    prev_threads, prev_det = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(int(threads))
    torch.use_deterministic_algorithms(True)
    torch.manual_seed(seed)
    history = {k: [] for k in ("epoch", "train_loss", "objective", "val_loss", "val_one_step", "val_free_run",
                               "stability_residual")}
    best_val, best_epoch, best_state = math.inf, 0, None
    stopped = "max_epochs"
    train_fn = _free_run_scaled if loss_mode == "free_run" else _one_step_scaled
    t0 = time.perf_counter()
    try:
        with torch.no_grad():
            ys_t, us_t = _scaled(model, sub_t)
            ys_v, us_v = _scaled(model, sub_v)
        params = list(model.parameters())
        if optimizer == "adam":
            opt = torch.optim.Adam(params, lr=lr)
        else:
            opt = torch.optim.RMSprop(params, lr=lr, alpha=0.9, momentum=0.1, centered=True)
        bar = tqdm(range(1, max_epochs + 1), disable=not progress, desc="NNARX", unit="epoch")
        for epoch in bar:
            opt.zero_grad(set_to_none=True)
            mse = train_fn(model, ys_t, us_t, washout)  # eq. (13) on the N_t subsequences
            objective = mse
            if reg_kwargs is not None:
                objective = mse + stability_penalty(model._stability_residual_tensor(), **reg_kwargs)
            objective.backward()
            if grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(params, grad_clip)
            opt.step()
            with torch.no_grad():
                v1 = float(_one_step_scaled(model, ys_v, us_v, washout))
                vf = float(_free_run_scaled(model, ys_v, us_v, washout))
                nu = float(model._stability_residual_tensor())
            val = vf if loss_mode == "free_run" else v1
            for k, v in (("epoch", epoch), ("train_loss", mse.item()), ("objective", objective.item()),
                         ("val_loss", val), ("val_one_step", v1), ("val_free_run", vf),
                         ("stability_residual", nu)):
                history[k].append(v)
            if not math.isfinite(val):
                raise FloatingPointError(f"train: validation loss is {val} at epoch {epoch}; lower lr")
            eligible = reg_kwargs is None or nu < 0
            if eligible and val < best_val:
                best_val, best_epoch = val, epoch
                best_state = copy.deepcopy(model.state_dict())
            if progress and (epoch % 25 == 0 or epoch == 1):
                bar.set_postfix(train=f"{mse.item():.2e}", val=f"{val:.2e}", best=f"{best_val:.2e}")
            if eligible and val < tol:
                stopped = "tolerance"
                break
        bar.close()
    finally:
        torch.set_num_threads(prev_threads)
        torch.use_deterministic_algorithms(prev_det)
    elapsed = time.perf_counter() - t0
    if best_state is None:
        warnings.warn("train: no epoch had a negative stability residual; keeping the last weights",
                      stacklevel=2)
        best_epoch = history["epoch"][-1]
    else:
        model.load_state_dict(best_state)
    i = best_epoch - 1
    summary = {"best_epoch": best_epoch, "stopped": stopped, "epochs_run": len(history["epoch"]),
               "val_loss": history["val_loss"][i], "val_one_step": history["val_one_step"][i],
               "val_free_run": history["val_free_run"][i], "stability_residual": model.stability_residual()}
    return TrainResult(model, history, settings, best_epoch, stopped, elapsed, sub_t, sub_v, summary)


__all__ = ["DT", "INPUT_COLUMNS", "KIND", "NNARX", "OUTPUT_COLUMNS", "Subsequences", "TrainResult",
           "free_run_loss", "loss", "one_step_loss", "sample_subsequences", "stability_penalty",
           "state_from_history", "state_space_matrices", "train"]
