"""Residual diagnostics and prediction-error measures shared by the identification notebooks.

A correct noise model makes the normalized innovations :math:`\\varepsilon_k = e_k / \\sqrt{S_k}` a white,
unit-variance sequence (Kailath's innovations property). :func:`autocorrelation` and :func:`ljung_box` test
that (:func:`filter_whiteness` for a linear model's filter on one experiment, whole and in its settled
holds); :func:`rmse` and :func:`rmse_by_step` score predictions.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy import stats

from ..models.linear.als import settled_holds


def _segments(x) -> list[np.ndarray]:
    """``x`` as a list of 1-D float arrays: one sequence, or a list/tuple of sequences (pieces of data)."""
    parts = x if isinstance(x, (list, tuple)) and len(x) and np.ndim(x[0]) == 1 else [x]
    out = [np.asarray(p, dtype=float) for p in parts]
    if any(p.ndim != 1 or not np.all(np.isfinite(p)) for p in out):
        raise ValueError("autocorrelation: need finite 1-D sequences")
    return out


def autocorrelation(x, nlags: int) -> np.ndarray:
    r"""Sample autocorrelation :math:`\hat\rho_0 = 1, \hat\rho_1, \dots, \hat\rho_{n_{lags}}`.

    .. math:: \hat\rho_\ell = \frac{\sum_{k=\ell}^{n-1} (x_k - \bar x)(x_{k-\ell} - \bar x)}
                                     {\sum_{k=0}^{n-1} (x_k - \bar x)^2}

    (the biased estimator of Box and Jenkins, whose values lie in [-1, 1]). ``x`` may also be a list of
    sequences (e.g. the innovations of several settled holds): then the products pair samples within one
    sequence only, :math:`\bar x` and the sums run over all of them.
    """
    parts = _segments(x)
    n = sum(len(p) for p in parts)
    if n <= nlags:
        raise ValueError(f"autocorrelation: need a sequence longer than nlags={nlags} (all pieces together)")
    mean = sum(float(p.sum()) for p in parts) / n
    d = [p - mean for p in parts]
    denom = sum(float(q @ q) for q in d)
    if denom == 0:
        raise ValueError("autocorrelation: the sequence is constant")
    return np.array([1.0] + [sum(float(q[lag:] @ q[:-lag]) for q in d if len(q) > lag) / denom
                             for lag in range(1, nlags + 1)])


def ljung_box(x, nlags: int = 20) -> tuple[float, float]:
    r"""Ljung-Box portmanteau test of whiteness (``x`` one sequence or a list of them, as in
    :func:`autocorrelation`; :math:`n` counts all samples).

    .. math:: Q = n (n + 2) \sum_{\ell=1}^{h} \frac{\hat\rho_\ell^2}{n - \ell} \sim \chi^2_h

    Returns
    -------
    (Q, p_value)
        A small p-value (< 0.05) rejects whiteness.
    """
    n = sum(len(p) for p in _segments(x))
    rho = autocorrelation(x, nlags)[1:]
    Q = n * (n + 2) * np.sum(rho**2 / (n - np.arange(1, nlags + 1)))
    return float(Q), float(stats.chi2.sf(Q, nlags))


def rmse(y_true, y_pred) -> float:
    """Root-mean-square error, ignoring pairs where either value is NaN."""
    a, b = np.asarray(y_true, dtype=float), np.asarray(y_pred, dtype=float)
    ok = np.isfinite(a) & np.isfinite(b)
    if not ok.any():
        raise ValueError("rmse: no finite pairs")
    return float(np.sqrt(np.mean((a[ok] - b[ok]) ** 2)))


def rmse_by_step(errors: np.ndarray) -> pd.DataFrame:
    """RMSE per prediction step from an array of errors of shape (windows, steps)."""
    e = np.asarray(errors, dtype=float)
    return pd.DataFrame({"step": np.arange(1, e.shape[1] + 1), "rmse": np.sqrt(np.nanmean(e**2, axis=0))})


def filter_whiteness(model, experiment: pd.DataFrame, burn_in: int, n_lags: int, hold_lags: int = 10,
                     settle_s: float = 180.0) -> dict:
    """Whiteness of a linear model's normalized innovations :math:`e_k/\\sqrt{S_k}` on one resampled
    experiment, as a whole and in its settled holds (:func:`tcu_lib.models.linear.als.settled_holds`).

    Returns
    -------
    dict
        ``std whole``, ``Ljung-Box p whole`` (``n_lags`` lags); ``holds`` (their number), ``std holds``,
        ``Ljung-Box p holds`` (``hold_lags`` lags, pooled within holds) and ``rho holds`` (the pooled
        autocorrelation, lags 0..hold_lags); the hold entries are NaN (``rho holds`` None) when the experiment
        has no settled hold long enough.
    """
    whole = model.innovations(experiment, burn_in=burn_in)[0]
    eps = (whole.e / np.sqrt(whole.S))[whole.counted]
    out = {"std whole": float(eps.std(ddof=1)), "Ljung-Box p whole": ljung_box(eps, n_lags)[1]}
    holds = [h for h in settled_holds(experiment, settle_s) if len(h) > burn_in + hold_lags]
    out["holds"] = len(holds)
    if not holds:
        return {**out, "std holds": np.nan, "Ljung-Box p holds": np.nan, "rho holds": None}
    eps_h = [(i.e / np.sqrt(i.S))[i.counted] for i in model.innovations(holds, burn_in=burn_in)]
    return {**out, "std holds": float(np.concatenate(eps_h).std(ddof=1)),
            "Ljung-Box p holds": ljung_box(eps_h, hold_lags)[1],
            "rho holds": autocorrelation(eps_h, hold_lags)}
