"""Economic MPC of the TCU (paper Section IV, eqs. 14-18) for the linear model and the NNARX.

* :mod:`~tcu_lib.control.cost`: the stage cost, eq. (14);
* :mod:`~tcu_lib.control.prediction`: the two models behind one interface (f, g, eta, weights);
* :mod:`~tcu_lib.control.equilibrium`: the economic equilibrium, eq. (15);
* :mod:`~tcu_lib.control.ocp`: the OCP of eq. (16) and its formulations; :mod:`~tcu_lib.control.lifted`:
  exact derivatives of the lifted NNARX problem;
* :mod:`~tcu_lib.control.estimators`: the state of each model (Kalman filter, NNARX history), and the
  disturbance model of the offset-free MPC;
* :mod:`~tcu_lib.control.mpc`: the controller with its warm start and fallbacks (eqs. 17-18);
  :mod:`~tcu_lib.control.mpc_settings`: its settings, validated in one place;
  :mod:`~tcu_lib.control.attempts`: which starts a solve tries, and which result it keeps;
  :mod:`~tcu_lib.control.solution`: one solve's result; :mod:`~tcu_lib.control.ipopt`: solver options;
  :mod:`~tcu_lib.control.qp`: the linear MPC's QP on CasADi's QP solvers;
* compiled solvers (C, built on first use): :mod:`~tcu_lib.control.compiled` for the lifted NNARX problem,
  :mod:`~tcu_lib.control.linear_qp` for the linear MPC's QP;
* :mod:`~tcu_lib.control.feasibility`: the largest step the terminal equality allows.
"""

from .cost import stage_cost
from .equilibrium import REACH_TOL, Equilibrium, EquilibriumSolver, Unreachable, equilibrium
from .estimators import DisturbanceModel, HistoryEstimator, KalmanEstimator
from .feasibility import FeasibleStep, largest_feasible_step, step_feasibility, trap_scan
from .ipopt import STATUS_CODES
from .mpc import INPUT_SNAP, MPC, RHO, SAFE_INPUT, snap_inputs
from .mpc_settings import MPCSettings
from .ocp import DERIVATIVES, FORMULATIONS
from .solution import TERMINAL_TOL, MPCSolution

__all__ = ["DERIVATIVES", "FORMULATIONS", "INPUT_SNAP", "MPC", "REACH_TOL", "RHO", "SAFE_INPUT",
           "STATUS_CODES", "TERMINAL_TOL", "DisturbanceModel", "Equilibrium", "EquilibriumSolver",
           "FeasibleStep",
           "HistoryEstimator", "KalmanEstimator", "MPCSettings", "MPCSolution", "Unreachable", "equilibrium",
           "largest_feasible_step", "snap_inputs", "stage_cost", "step_feasibility", "trap_scan"]
