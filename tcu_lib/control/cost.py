r"""The stage cost of the economic MPC, eq. (14): tracking plus energy.

.. math::  l(y, u, r) = (y - r)^2 + \lambda \, (u^{heat} + u^{cool}), \qquad \lambda = 50

It is the objective of the equilibrium (eq. 15) and of the OCP (eq. 16), and, split into its two parts and
averaged over a closed-loop log, the costs of Table 1 (:func:`tcu_lib.study.metrics.costs`).
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np

from ..settings import LAMBDA


def stage_cost(y: Any, u: Any, r: Any, lam: float = LAMBDA) -> Any:
    r"""Stage cost of eq. (14), :math:`l(y, u, r) = (y - r)^2 + \lambda (u^{heat} + u^{cool})`.

    Works on floats, numpy arrays (``u`` with last dimension 2, broadcast against ``y``) and CasADi
    expressions (``u`` a 2-vector).

    >>> float(stage_cost(51.0, [0.1, 0.0], 50.0))  # 1 K^2 of tracking + 50 * 0.1 of energy
    6.0
    """
    if isinstance(u, ca.SX | ca.MX | ca.DM):
        sym: Any = u  # one CasADi type; the stubs cannot express the mix of SX, MX and DM operands
        return (y - r) ** 2 + lam * (sym[0] + sym[1])
    if type(y) is float and type(r) is float and np.ndim(u) == 1:
        # one stage on Python floats (the MPC's check of the model, once per tick): numpy's value of a scalar
        # to the bit (both square with the C library's pow), an overflow inf as in numpy, and no numpy calls
        e = y - r
        try:
            sq = e ** 2
        except OverflowError:
            sq = math.inf
        return sq + lam * (float(u[0]) + float(u[1]))
    u = np.asarray(u, dtype=float)
    return (np.asarray(y, dtype=float) - r) ** 2 + lam * (u[..., 0] + u[..., 1])
