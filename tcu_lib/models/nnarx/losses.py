r"""The training criterion of the NNARX, eq. (13), in its two readings, and the stability penalty.

* :func:`one_step_loss`: eq. (13) as written, one-step (teacher-forced) prediction error: every state is
  built from measured data.
* :func:`free_run_loss`: simulation error: only the first state is measured; then the model's own
  predictions fill the output part of the state. This is what the MPC relies on over its horizon.

Both discount the first :math:`N_w` predictions (the washout). The free run has a hand-written
backpropagation through time (:class:`_FreeRun`, checked against autograd in the tests): a paper-sized epoch
takes about 9 ms against 31 ms for the same recurrence recorded by autograd (``benchmarks/bench_nnarx.py``).
Both loops over time take the views of all steps from one ``unbind`` each: indexing a tensor from Python
costs more than a step's arithmetic on these sizes (84 x 10 activations).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .model import NNARX
from .sampling import Subsequences

#: The two readings of eq. (13).
LOSS_MODES = ("free_run", "one_step")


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
    # the views of every step made at once (a Python-level index costs more than the step's arithmetic):
    # window j is Yfull[:, j:j+N] flattened to (S, N n_y), a strided view of the same memory
    windows = Yfull.view(S, (N + P) * n_y).unfold(1, N * n_y, n_y).unbind(1)
    drives, hs, outs = drive.unbind(0), Hs.unbind(0), Yfull.unbind(1)
    for j in range(P):
        h = hs[j]
        # eq. (10): eta_1 = tanh(W_1 u_k + U_1 x_k + b_1) = tanh(drive_k + W_y Y_k)
        torch.addmm(drives[j], windows[j], W_yT, out=h)
        h.tanh_()
        # eq. (9): y_{k+1} = U_0 eta_1 + b_0, fed back into the next windows
        torch.addmm(b0, h, U0T, out=outs[N + j])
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
        # gradient w.r.t. Yfull[:, i] via the later windows, laid out like Yfull so that the window of step j
        # is a (S, N n_y) view that the product dPre_j W_y adds into as it is
        buf = torch.zeros(S, N + P, n_y, dtype=Hs.dtype)
        buf_windows = buf.view(S, (N + P) * n_y).unfold(1, N * n_y, n_y).unbind(1)
        buf_rows = buf.unbind(1)
        dPre = torch.empty_like(Hs)
        GY = torch.empty(P, S, n_y, dtype=Hs.dtype)
        gs, gys, ds, dps = G.unbind(0), GY.unbind(0), D.unbind(0), dPre.unbind(0)
        for j in range(P - 1, -1, -1):
            gy = torch.add(gs[j], buf_rows[N + j], out=gys[j])
            torch.mul(gy @ U0, ds[j], out=dps[j])
            buf_windows[j].add_(dps[j] @ W_y)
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
    ``GeneralizedPieceWiseRegularizer``; defaults are its example values, see ``docs/nnarx.md``).

    .. math::  \rho(\nu) = \omega^- (\nu + \epsilon) + \frac{\omega^+ - \omega^-}{s}
               \Big(\log\big(1 + e^{s(\nu + \epsilon)}\big) - \log 2\Big)

    slope :math:`\omega^+` for :math:`\nu > -\epsilon`, :math:`\omega^-` well below (it keeps pushing
    :math:`\nu` down gently).
    """
    v = nu + clearance
    return omega_minus * v + (omega_plus - omega_minus) / steepness * (
        torch.nn.functional.softplus(steepness * v) - math.log(2.0))
