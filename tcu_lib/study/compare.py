r"""Open-loop prediction of the two models from the same starting points (paper Fig. 7).

From row :math:`k` of a resampled experiment each model predicts :math:`\hat y_{k+1}, \dots, \hat y_{k+N_T}`
with the measured inputs :math:`u_k, \dots, u_{k+N_T-1}` and no further measurement:

* the linear model starts from its Kalman estimate :math:`\hat x_{k|k}` (the filterpy filter of
  :meth:`tcu_lib.models.linear.LinearModel.kalman_filter` run over rows :math:`0..k`), which is the state the
  linear MPC starts from, and runs eq. (4) noise-free, :math:`x_{j+1} = A x_j + B u_j + c` with the affine
  term :math:`c` of a model with the heat loss (:meth:`~tcu_lib.models.linear.LinearModel.rollout`, all
  windows at once);
* the NNARX starts from its measured state :math:`x_k` (eq. 7: the last :math:`N` outputs up to
  :math:`y_k` and inputs up to :math:`u_{k-1}`), which is the state the NN-MPC starts from.

Both therefore use exactly the measurements up to :math:`y_k`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import torch

from ..models.linear import LinearModel
from ..models.nnarx import NNARX


def filtered_states(model: LinearModel, df: pd.DataFrame) -> np.ndarray:
    """Kalman estimates :math:`\\hat x_{k|k}` for every row of ``df``, shape (len(df), 2).

    filterpy's own batch filter with ``update_first=True``: at row k it updates with :math:`y_k`, records
    :math:`\\hat x_{k|k}`, then predicts with :math:`u_k` (the timing of the likelihood and of the MPC).
    """
    y = df["T_feed"].to_numpy(dtype=float)
    u = df[["u_heat", "u_cool"]].to_numpy(dtype=float)
    kf = model.kalman_filter(y[0])
    means, _, _, _ = kf.batch_filter(y, us=list(u), update_first=True)
    return np.asarray(means, dtype=float)[:, :, 0]


def columns(model, df: pd.DataFrame) -> tuple[str, list[str]]:
    """The output column and the input columns ``model`` reads from ``df``: an NNARX its own
    ``output_names`` / ``input_names`` (a unit's logs may name them otherwise), eq. (4) ``T_feed`` and
    ``u_heat, u_cool``.

    Raises
    ------
    ValueError
        ``df`` lacks one of them (the message names the columns and the model's names).
    """
    if isinstance(model, NNARX):
        y, u = model.output_names[0], list(model.input_names)
    else:
        y, u = "T_feed", ["u_heat", "u_cool"]
    missing = [c for c in [y, *u] if c not in df]
    if missing:
        raise ValueError(f"open-loop comparison: the experiment lacks column(s) {missing} that the "
                         f"{type(model).__name__} reads (output {y!r}, inputs {u})")
    return y, u


def window_starts(models, df: pd.DataFrame, horizon: int) -> np.ndarray:
    """The start rows from which every model of ``models`` predicts a full window of ``horizon`` steps:
    from the largest NNARX history N on (the linear model needs none), to ``len(df) - horizon - 1``; so
    that two models are compared on the same windows."""
    first = max([getattr(m, "N", 0) for m in models] + [0])
    return np.arange(first, len(df) - horizon)


def open_loop_predictions(model, df: pd.DataFrame, horizon: int,
                          starts=None) -> tuple[np.ndarray, np.ndarray]:
    """Predictions :math:`\\hat y_{k+1..k+h}` of ``model`` from each start row ``k``.

    Parameters
    ----------
    model : LinearModel or NNARX
    df : DataFrame
        Resampled experiment (columns t, T_feed, u_heat, u_cool).
    horizon : int
        Prediction steps :math:`N_T`.
    starts : sequence of int, optional
        Start rows; default every row from which a full window fits (and, for the NNARX, that has N past
        rows), the same for both model types when the NNARX's N is used.

    Returns
    -------
    starts : ndarray (W,)
    y_hat : ndarray (W, horizon)
    """
    n = len(df)
    if not isinstance(horizon, int | np.integer) or not 1 <= horizon < n:
        raise ValueError(f"open_loop_predictions: horizon must be an integer in [1, {n - 1}], "
                         f"got {horizon!r}")
    N = getattr(model, "N", 8)
    starts = np.arange(N, n - horizon) if starts is None else np.asarray(starts, dtype=int)
    if starts.size == 0 or starts.min() < 0 or starts.max() + horizon > n - 1:
        raise ValueError(f"open_loop_predictions: start rows must lie in [0, {n - 1 - horizon}] (a full "
                         f"window of {horizon} measured steps must follow)")
    u = df[columns(model, df)[1]].to_numpy(dtype=float)
    idx = starts[:, None] + np.arange(horizon)[None, :]  # (W, h) rows of u_k .. u_{k+h-1}
    if isinstance(model, LinearModel):
        # x_{k+1} = A x_k + B u_k + c from x_{k|k} (eq. 4, with the heat-loss term if the model has it)
        x = model.rollout(filtered_states(model, df)[starts], u[idx])  # (W, h + 1, 2)
        # y = C x
        return starts, x[:, 1:, 1].copy()
    if isinstance(model, NNARX):
        if starts.min() < model.N:
            raise ValueError(f"open_loop_predictions: the NNARX needs {model.N} past rows; first start "
                             f"{starts.min()}")
        x0 = torch.stack([model.initial_state(df, int(k)) for k in starts])
        with torch.no_grad():
            y_hat = model.simulate(x0, torch.as_tensor(u[idx])).numpy()[..., 0]
        return starts, y_hat
    raise TypeError(f"open_loop_predictions: model must be a LinearModel or an NNARX, got {type(model)}")


def open_loop_errors(model, df: pd.DataFrame, horizon: int, starts=None) -> tuple[np.ndarray, np.ndarray]:
    """Errors :math:`y_{k+j} - \\hat y_{k+j}` of :func:`open_loop_predictions`, shape (W, horizon)."""
    starts, y_hat = open_loop_predictions(model, df, horizon, starts)
    y = df[columns(model, df)[0]].to_numpy(dtype=float)
    idx = starts[:, None] + 1 + np.arange(horizon)[None, :]
    return starts, y[idx] - y_hat
