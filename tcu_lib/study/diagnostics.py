"""Residual diagnostics and prediction-error measures shared by the identification notebooks.

A correct noise model makes the normalized innovations :math:`\\varepsilon_k = e_k / \\sqrt{S_k}` a white,
unit-variance sequence (Kailath's innovations property). :func:`autocorrelation` and :func:`ljung_box` test
that; :func:`rmse` and :func:`rmse_by_step` score predictions.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy import stats


def autocorrelation(x, nlags: int) -> np.ndarray:
    """Sample autocorrelation :math:`\\hat\\rho_0 = 1, \\hat\\rho_1, \\dots, \\hat\\rho_{n_{lags}}`.

    .. math:: \\hat\\rho_\\ell = \\frac{\\sum_{k=\\ell}^{n-1} (x_k - \\bar x)(x_{k-\\ell} - \\bar x)}
                                     {\\sum_{k=0}^{n-1} (x_k - \\bar x)^2}

    (the biased estimator of Box and Jenkins, whose values lie in [-1, 1]).
    """
    x = np.asarray(x, dtype=float)
    if x.ndim != 1 or len(x) <= nlags or not np.all(np.isfinite(x)):
        raise ValueError(f"autocorrelation: need a finite 1-D sequence longer than nlags={nlags}")
    d = x - x.mean()
    denom = d @ d
    if denom == 0:
        raise ValueError("autocorrelation: the sequence is constant")
    return np.array([1.0] + [(d[lag:] @ d[:-lag]) / denom for lag in range(1, nlags + 1)])


def ljung_box(x, nlags: int = 20) -> tuple[float, float]:
    """Ljung-Box portmanteau test of whiteness.

    .. math:: Q = n (n + 2) \\sum_{\\ell=1}^{h} \\frac{\\hat\\rho_\\ell^2}{n - \\ell} \\sim \\chi^2_h

    Returns
    -------
    (Q, p_value)
        A small p-value (< 0.05) rejects whiteness.
    """
    x = np.asarray(x, dtype=float)
    n = len(x)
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
