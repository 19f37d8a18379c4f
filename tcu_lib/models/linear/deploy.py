r"""The linear model of the deployed linear MPC: its structure chosen on the identification data, its noise
model by ALS (beyond the paper).

The paper's linear MPC uses eq. (4) with the maximum-likelihood noise model (Section III-B). An engineer
deploying a linear MPC on the unit would take both from the identification data without looking at a
closed-loop cost: the dynamics with or without the heat-loss term of ``docs/linear_loss.md``, as the
likelihood-ratio test decides (:func:`~tcu_lib.models.linear.likelihood_ratio_test`), and the noise
covariances by autocovariance least squares on the settled holds
(:func:`~tcu_lib.models.linear.als.deployed_noise_model`). :func:`deployed_linear_model` does both; notebook
02 writes its result to ``linear_deployed.json``, the model of the row "Linear MPC, deployed".
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import pandas as pd

from ...data.resampling import resample
from .als import N_LAGS, ALSResult, deployed_noise_model
from .fit import FitError, fit_mle
from .likelihood import LikelihoodRatioTest, likelihood_ratio_test
from .model import LinearModel

#: Choices of the deployed model's structure: the paper's eq. (4), eq. (4) with the heat-loss term, or the
#: likelihood-ratio test on the identification data decides (at :data:`STRUCTURE_LEVEL`).
STRUCTURES = ("paper", "loss", "test")
#: Level of that test.
STRUCTURE_LEVEL = 0.05


@dataclass(frozen=True)
class DeployedModel:
    """Outcome of :func:`deployed_linear_model`.

    Attributes
    ----------
    model : LinearModel
        The chosen dynamics with the ALS noise model: the model of the deployed linear MPC.
    noise : ALSResult
        The ALS fit on the settled holds, or on the whole logs of open-loop experiments without a reference
        (:func:`~tcu_lib.models.linear.als.deployed_noise_model`).
    structure : str
        ``"paper"`` or ``"loss"``: the dynamics used.
    test : LikelihoodRatioTest or None
        The test of the loss term (None for ``structure`` "paper" or "loss", and where the loss model could
        not be fitted or the test not be made).
    reason : str
        Why this structure, in words (also in ``model.fit_info["structure"]``).
    """

    model: LinearModel
    noise: ALSResult
    structure: str
    test: LikelihoodRatioTest | None
    reason: str


def deployed_linear_model(paper: LinearModel, logs: Sequence[pd.DataFrame], *, structure: str = "test",
                          with_loss: LinearModel | None = None, settle_s: float = 180.0,
                          log_period_s: float = 1.0, n_lags: int = N_LAGS, center: bool = True,
                          level: float = STRUCTURE_LEVEL) -> DeployedModel:
    r"""The deployed linear MPC's model: its dynamics chosen on the identification data, its noise model by
    ALS (:func:`~tcu_lib.models.linear.als.deployed_noise_model`). Nothing here looks at a closed-loop cost.

    The dynamics are the maximum-likelihood fit ``paper`` (eq. 4) or the same fit with the heat-loss term
    :math:`-\ell (x^1 - T_{loss})` (``fit_mle(..., loss=True)``, ``docs/linear_loss.md``), as
    ``structure`` says: ``"test"`` (the default) takes the loss term where the likelihood-ratio test rejects
    :math:`\ell = 0` at ``level`` (:func:`~tcu_lib.models.linear.likelihood_ratio_test`). On the simulated
    units the test rejects it by far (the study's data: p = 9e-52), also on a unit simulated without any heat
    loss (p = 3e-11, two 40-minute logs): the term then stands for the model's other steady errors at an
    operating point (the cooling gain that depends on temperature), which the filter would otherwise see as
    a drift.

    Why the deployed model should have the term when the data ask for it: without losses every temperature
    is a steady state of eq. (4) at zero input, and the model can lower :math:`x^1` only with the cooler, so
    in a hold the MPC answers each upward deviation of its estimate with cooling and pays for it with heat
    afterwards (:mod:`tcu_lib.study.noise`). With the term the model has a steady duty inside the heater's
    (or the cooler's) range, and the MPC corrects deviations of either sign with that one actuator. The term
    does not make the model right in the holds: its fitted line of losses is steeper than the unit's
    (``docs/linear_loss.md``), and on the study's data the holds' mean innovations
    (:func:`~tcu_lib.models.linear.als.hold_innovations`)
    are larger with it (up to 0.24 K, against 0.12 K without), which the centring of ALS keeps out of the
    noise model and which the MPC pays in tracking, not in energy.

    Parameters
    ----------
    paper : LinearModel
        The maximum-likelihood fit of eq. (4) without the loss term on the resampled ``logs``.
    logs : list of DataFrame
        The identification logs (1 s, with the reference ``r``; or all without it, open-loop experiments,
        whose noise model ALS then takes on the whole logs), as for
        :func:`~tcu_lib.models.linear.als.deployed_noise_model`.
    structure : {"test", "paper", "loss"}
        Which dynamics (see above).
    with_loss : LinearModel, optional
        The loss model, fitted already on the same data (``fit_mle(..., loss=True, initial=paper)``);
        fitted here when needed and not given.
    settle_s, n_lags, center
        Passed to :func:`~tcu_lib.models.linear.als.deployed_noise_model`.
    log_period_s : float
        Sampling period of ``logs`` [s] (for the resampling of the loss fit).
    level : float
        Level of the likelihood-ratio test (``structure="test"``).

    Returns
    -------
    DeployedModel

    Raises
    ------
    ValueError
        An unknown ``structure`` or ``level``; a ``paper`` with the loss term or a ``with_loss`` without it;
        ``structure="loss"`` where the loss model cannot be fitted
        (:class:`~tcu_lib.models.linear.FitError` in the message); errors of
        :func:`~tcu_lib.models.linear.als.deployed_noise_model`.
    """
    if structure not in STRUCTURES:
        raise ValueError(f"deployed_linear_model: structure must be one of {STRUCTURES}, got {structure!r}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"deployed_linear_model: level must be in (0, 1), got {level!r}")
    if paper.T_loss is not None:
        raise ValueError("deployed_linear_model: paper must be the fit of eq. (4) without the loss term")
    test = None
    if structure == "paper":
        base, reason = paper, "eq. (4) as in the paper (structure = 'paper')"
    else:
        train = [resample(log, period_s=paper.dt, log_period_s=log_period_s) for log in logs]
        if with_loss is None:
            try:
                with warnings.catch_warnings():  # ell on its edge (no loss in the data): the test says so
                    warnings.filterwarnings("ignore", message="fit_mle: (ell|T_loss)")
                    with_loss = fit_mle(train, burn_in=paper.burn_in, dt=paper.dt, P0=paper.P0, loss=True,
                                        initial=paper)
            except FitError as exc:
                if structure == "loss":
                    raise ValueError(f"deployed_linear_model: the loss model cannot be fitted ({exc})"
                                     ) from exc
                with_loss, reason = None, f"eq. (4): the loss model could not be fitted ({exc})"
        if with_loss is not None and with_loss.T_loss is None:
            raise ValueError("deployed_linear_model: with_loss must be a fit with the heat-loss term "
                             "(fit_mle(..., loss=True))")
        if with_loss is None:
            base = paper
        elif structure == "loss":
            base, reason = with_loss, "eq. (4) with the heat-loss term (structure = 'loss')"
        else:
            try:
                test = likelihood_ratio_test(paper, with_loss, train)
            except ValueError as exc:  # the two fits are not comparable maxima on these data
                base, reason = paper, f"eq. (4): the likelihood-ratio test cannot be made ({exc})"
            else:
                take = test.rejects(level)
                base = with_loss if take else paper
                reason = (f"eq. (4) {'with' if take else 'without'} the heat-loss term: likelihood ratio "
                          f"{test.statistic:.1f}, p = {test.p_value:.2g} "
                          f"({'<' if take else '>='} {level:g})")
    model, noise = deployed_noise_model(base, logs, settle_s=settle_s, n_lags=n_lags, center=center)
    info = dict(model.fit_info or {})
    info["structure"] = reason
    model = dataclasses.replace(model, fit_info=info)
    return DeployedModel(model, noise, "paper" if base.T_loss is None else "loss", test, reason)
