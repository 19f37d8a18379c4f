"""The linear model of the paper, eq. (4), identified by maximum likelihood (Section III-B).

* :mod:`~tcu_lib.models.linear.model`: :class:`LinearModel` (matrices, filterpy Kalman filter, simulation,
  CasADi export, model file);
* :mod:`~tcu_lib.models.linear.likelihood`: the time-varying Kalman recursion of the likelihood;
* :mod:`~tcu_lib.models.linear.fit`: :func:`fit_mle`; beyond the paper, the heat-loss term
  (``fit_mle(..., loss=True)``) and the choice of structure (:func:`compare_loss_term`,
  :func:`likelihood_ratio_test`; ``docs/linear_loss.md``);
* :mod:`~tcu_lib.models.linear.als`: noise covariances by autocovariance least squares;
* :mod:`~tcu_lib.models.linear.deploy`: the deployed linear MPC's model (structure by the test, noise by ALS).
"""

from .fit import FitError, LossComparison, compare_loss_term, fit_mle
from .likelihood import Innovations, LikelihoodRatioTest, likelihood_ratio_test
from .model import KIND, LinearModel

__all__ = ["FitError", "Innovations", "KIND", "LikelihoodRatioTest", "LinearModel", "LossComparison",
           "compare_loss_term", "fit_mle", "likelihood_ratio_test"]
