r"""Initial guesses of the OCP of eq. (16) beyond the warm start: plans that head for the target.

For the NNARX the OCP is nonconvex. After a change of the target, IPOPT started from the shifted plan (which
aims at the old target) or from :math:`u = u^{eq}` over the horizon can converge to a point where the input
stays at zero: the network's response to small inputs need not be monotonic, and the soft terminal
constraint then reports success with a terminal violation of several kelvin (a *trap*). A guess that drives
the output toward the target at the actuator limit starts IPOPT on the other side of that hump.
:func:`toward_target` builds it from the model's own rollout: full heat (or full cooling) until the
predicted output reaches the target, then the equilibrium input.
"""

from __future__ import annotations

import numpy as np

from .equilibrium import Equilibrium
from .ocp import OCP
from .prediction import PredictionModel

#: Full heating and full cooling, (u_heat, u_cool).
FULL_HEAT = np.array([1.0, 0.0])
FULL_COOL = np.array([0.0, 1.0])


def toward_target(ocp: OCP, m: PredictionModel, x: np.ndarray, eq: Equilibrium) -> np.ndarray:
    """Input plan (Np, 2): full power toward :math:`y^{eq}` until the model's rollout from ``x`` reaches it,
    then :math:`u^{eq}` (full heating when the target lies above the current output, else full cooling).

    Examples
    --------
    >>> from tcu_lib.control import MPC
    >>> from tcu_lib.models.linear import LinearModel
    >>> mpc = MPC(LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01), horizon=10)
    >>> U = toward_target(mpc.ocp, mpc.m, np.array([40.0, 40.0]), mpc.equilibrium(42.0))
    >>> U[:, 0].tolist()  # heat until the predicted feed temperature passes 42 degC, then u_eq = 0
    [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0]

    By hand: :math:`x^1` climbs 0.7 K per step, :math:`y` follows with :math:`y_{k+1} = y_k + 0.4 (x^1_k -
    y_k)`: :math:`y_1 .. y_6` = 40, 40.28, 40.73, 41.28, 41.89, 42.53, so six steps of full heat reach 42.
    """
    Np = ocp.Np
    up = eq.y >= m.y_of(x)
    # full power toward the target, within the model's input bounds (an absent cooler stays at 0)
    U = np.tile(np.minimum(FULL_HEAT if up else FULL_COOL, m.u_max), (Np, 1))
    # y_1 .. y_Np of the model under full power
    y = ocp.predict_outputs(x, U)
    reached = np.flatnonzero((y - eq.y) >= 0) if up else np.flatnonzero((y - eq.y) <= 0)
    k = int(reached[0]) + 1 if reached.size else Np  # u_0 .. u_{k-1} at full power bring y_k to the target
    U[k:] = eq.u
    return U
