"""The study's settings from the paper, defined once; every module imports them from here.

=====================  =======  ======  ==================================================================
name                   value    unit    where it comes from
=====================  =======  ======  ==================================================================
``PLANT_DT_S``         1        s       :math:`\\Delta t`: inputs held and outputs sampled (Section II)
``MODEL_PERIOD_S``     6        s       :math:`\\tau_t = \\tau_s`: identification data and MPC period
                                        (Sections III-A and V)
``LAMBDA``             50       K^2     :math:`\\lambda`, energy weight of the stage cost, eq. (14)
``HORIZON``            30       steps   :math:`N_p`, prediction horizon of eq. (16) (Section IV-D)
``BUDGET_S``           3        s       real-time budget of one MPC step: a slower solve is discarded
                                        and the input left unchanged (Section V)
``MPC_DELAY_S``        1        s       the study's choice: an MPC input acts from the modulator tick
                                        after its measurement (the paper does not say)
``COST_WINDOW_MIN``    (10, 56) min     :math:`[t_0, t_{end})` of the averaged costs of Table 1
=====================  =======  ======  ==================================================================
"""

from __future__ import annotations

#: Plant and modulator period Delta t [s] (paper Section II).
PLANT_DT_S = 1.0
#: Period of the identification data and of the MPC, tau_t = tau_s [s] (paper Sections III-A and V).
MODEL_PERIOD_S = 6.0
#: Energy weight lambda of the stage cost, eq. (14) [K^2 per unit input] (paper: 50).
LAMBDA = 50.0
#: Prediction horizon N_p of eq. (16) [steps of MODEL_PERIOD_S] (paper: 30).
HORIZON = 30
#: Real-time budget of one MPC step [s] (paper Section V: the input is left unchanged after 3 s).
BUDGET_S = 3.0
#: Delay between an MPC's measurement and its input taking effect [s]: the next modulator tick.
MPC_DELAY_S = 1
#: Averaging window of the Table 1 costs [min] (paper Section V: t0 = 10 min, t_end = 56 min).
COST_WINDOW_MIN = (10.0, 56.0)
#: Input applied when no better fallback exists (the MPC's last resort, the monitor's safe reaction):
#: heater and cooling valve off.
SAFE_INPUT = (0.0, 0.0)
