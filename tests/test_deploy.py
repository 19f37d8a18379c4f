"""The deployed linear model (tcu_lib.models.linear.deploy): its structure chosen by the likelihood-ratio
test on the identification data, its noise model by ALS.

On 1 s PI logs of the simulated water unit (notebook 01's random steps); the ALS part itself is tested in
test_als.py.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from tcu_lib.data import dataset, resample
from tcu_lib.data.dataset import collect
from tcu_lib.loop.references import Steps
from tcu_lib.models.linear import LinearModel, fit_mle
from tcu_lib.models.linear.als import deployed_noise_model
from tcu_lib.models.linear.deploy import deployed_linear_model


@pytest.fixture(scope="module")
def identification() -> tuple[LinearModel, list[pd.DataFrame]]:
    """Two 40-minute PI logs of the water unit with notebook 01's random steps, and eq. (4) fitted on them."""
    refs, _ = dataset.identification_references(0, 2, 2400, 1800, 30.0, 80.0, 120.0, 600.0)
    logs = collect("water", refs, [1, 2], Kp=0.4, Ki=0.002)
    with pytest.warns(UserWarning, match="on the edge"):  # noise variances at their limit, as in the study
        paper = fit_mle([resample(log) for log in logs])
    return paper, logs


@pytest.mark.slow
def test_the_deployed_model_takes_the_loss_term_the_test_asks_for(identification):
    """The simulated unit loses heat, and the likelihood-ratio test rejects eq. (4) without the term
    (measured: statistic 78, p = 6e-18): the deployed model has it, with the ALS noise model of those
    dynamics; at a level below that p the same data keep the paper's dynamics, with exactly
    :func:`deployed_noise_model`'s noise model; ``structure="paper"`` skips the test."""
    paper, logs = identification
    chosen = deployed_linear_model(paper, logs)
    assert chosen.structure == "loss" and chosen.test is not None and chosen.test.p_value < 1e-10
    assert chosen.model.T_loss is not None and chosen.model.ell > 0
    assert chosen.model.fit_info["structure"] == chosen.reason
    assert "with the heat-loss term: likelihood ratio" in chosen.reason
    # the same fixed point from another first filter (the paper's noise model): to its tolerance, 1e-6
    again, noise = deployed_noise_model(dataclasses.replace(chosen.model, Q=paper.Q, R=paper.R), logs)
    np.testing.assert_allclose(np.diag(again.Q), np.diag(chosen.model.Q), rtol=1e-5)
    assert noise.q1 == pytest.approx(chosen.noise.q1, rel=1e-5) and again.R == chosen.model.R
    strict = deployed_linear_model(paper, logs, level=chosen.test.p_value / 2)
    plain, plain_noise = deployed_noise_model(paper, logs)
    assert strict.structure == "paper" and "without the heat-loss term" in strict.reason
    assert strict.model.T_loss is None and (strict.model.Q == plain.Q).all() and strict.model.R == plain.R
    assert strict.noise.q1 == plain_noise.q1
    skipped = deployed_linear_model(paper, logs, structure="paper")
    assert skipped.test is None and skipped.structure == "paper" and (skipped.model.Q == plain.Q).all()
    forced = deployed_linear_model(paper, logs, structure="loss", with_loss=chosen.model)
    assert forced.structure == "loss" and forced.test is None and forced.model.ell == chosen.model.ell
    fitted = deployed_linear_model(paper, logs, structure="loss")  # the loss model fitted here: the same fit
    assert fitted.structure == "loss" and fitted.test is None and fitted.model.ell == chosen.model.ell


@pytest.mark.slow
def test_a_test_that_cannot_be_made_keeps_the_papers_dynamics(identification):
    """A loss model fitted on other data (here: on the first log alone) is not a maximum on these: the
    likelihood-ratio test refuses the pair, and the deployed model keeps eq. (4) and says why."""
    paper, logs = identification
    other = fit_mle([resample(logs[0])], loss=True, initial=paper)
    chosen = deployed_linear_model(paper, logs, with_loss=other)
    assert chosen.structure == "paper" and chosen.test is None and chosen.model.T_loss is None
    assert chosen.reason.startswith("eq. (4): the likelihood-ratio test cannot be made (")


def test_the_deployed_model_without_a_loss_fit(identification):
    """Ten minutes with one 5 K step cannot identify the loss model (measured: the Hessian of -log L is
    indefinite, a FitError): the test cannot choose it, so the paper's dynamics are kept and the reason says
    why; ``structure="loss"`` refuses. Bad choices are refused by name."""
    paper, _ = identification
    short = collect("water", [Steps((0.0, 300.0), (50.0, 55.0), 600.0)], [5], Kp=0.4, Ki=0.002)
    chosen = deployed_linear_model(paper, short, settle_s=60.0)
    assert chosen.structure == "paper" and chosen.test is None
    assert chosen.reason.startswith("eq. (4): the loss model could not be fitted")
    with pytest.raises(ValueError, match=r"deployed_linear_model: the loss model cannot be fitted \("):
        deployed_linear_model(paper, short, structure="loss", settle_s=60.0)
    with pytest.raises(ValueError, match=r"structure must be one of \('paper', 'loss', 'test'\), got 'LR'"):
        deployed_linear_model(paper, short, structure="LR")
    with pytest.raises(ValueError, match=r"level must be in \(0, 1\), got 1.5"):
        deployed_linear_model(paper, short, level=1.5)
    with pytest.raises(ValueError, match="with_loss must be a fit with the heat-loss term"):
        deployed_linear_model(paper, short, with_loss=paper)
    with pytest.raises(ValueError, match="paper must be the fit of eq. \\(4\\) without the loss term"):
        deployed_linear_model(dataclasses.replace(paper, ell=0.01, T_loss=50.0), short)
