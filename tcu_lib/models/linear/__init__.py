"""The linear model of the paper, eq. (4), identified by maximum likelihood (Section III-B).

* :mod:`~tcu_lib.models.linear.model`: :class:`LinearModel` (matrices, filterpy Kalman filter, simulation,
  CasADi export, model file);
* :mod:`~tcu_lib.models.linear.likelihood`: the time-varying Kalman recursion of the likelihood;
* :mod:`~tcu_lib.models.linear.fit`: :func:`fit_mle`.
"""

from .fit import FitError, fit_mle
from .likelihood import Innovations
from .model import KIND, LinearModel

__all__ = ["FitError", "Innovations", "KIND", "LinearModel", "fit_mle"]
