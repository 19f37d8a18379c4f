"""The NNARX model of the paper (Sections III-C and III-D, eqs. 6-13).

* :mod:`~tcu_lib.models.nnarx.statespace`: the state of eq. (7) and the fixed matrices of eq. (8);
* :mod:`~tcu_lib.models.nnarx.model`: :class:`NNARX`, the network of eqs. (9)-(10) in torch (float64), its
  state-space step and its native CasADi export;
* :mod:`~tcu_lib.models.nnarx.sampling`: the random training subsequences (TBPTT);
* :mod:`~tcu_lib.models.nnarx.losses`: eq. (13), one-step and free run, and the stability penalty;
* :mod:`~tcu_lib.models.nnarx.training`: :func:`train` and its :class:`TrainSettings`;
* :mod:`~tcu_lib.models.nnarx.serialization`: the JSON model file.
"""

from .losses import LOSS_MODES, free_run_loss, loss, one_step_loss, stability_penalty
from .model import NNARX
from .sampling import Subsequences, sample_subsequences
from .serialization import KIND
from .statespace import state_from_history, state_space_matrices
from .training import TrainResult, TrainSettings, train

__all__ = ["KIND", "LOSS_MODES", "NNARX", "Subsequences", "TrainResult", "TrainSettings", "free_run_loss",
           "loss", "one_step_loss", "sample_subsequences", "stability_penalty", "state_from_history",
           "state_space_matrices", "train"]
