"""Training subsequences of the NNARX: fixed-length windows cut at random from the experiments (TBPTT).

Truncated back-propagation through time (paper Section III-D) trains on :math:`N_t` random windows of
:math:`N_s` rows; ``docs/nnarx.md`` (section on sampling) explains the draw and how it differs from the
cited implementation.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch


def _array_sha256(*arrays: np.ndarray) -> str:
    """SHA-256 of float64 arrays (C order), identifying the data a model was trained on."""
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype="<f8").tobytes())
    return h.hexdigest()


@dataclass(frozen=True)
class Subsequences:
    """Fixed-length windows cut from experiments (the TBPTT subsequences of Section III-D), plant units.

    Attributes
    ----------
    y : Tensor, shape (S, L, n_y)
        Outputs [degC].
    u : Tensor, shape (S, L, n_u)
        Inputs in [0, 1]; row j of ``u`` is applied after the measurement in row j of ``y``.
    experiment, start : ndarray of int, shape (S,)
        Source experiment index and first row of each window.
    """

    y: torch.Tensor
    u: torch.Tensor
    experiment: np.ndarray
    start: np.ndarray

    def __len__(self) -> int:
        return int(self.y.shape[0])


def sample_subsequences(experiments: Sequence[tuple[np.ndarray, np.ndarray]], n: int, length: int,
                        rng: np.random.Generator) -> Subsequences:
    r"""Draw ``n`` windows of ``length`` rows from experiments given as (y, u) arrays.

    As in ``ssnet.data.tbptt`` (``docs/nnarx.md``), the experiment is drawn with probability proportional
    to its number of windows and the start uniformly, with replacement. One difference: ssnet weights by
    :math:`T - L` and draws starts in :math:`[0, T-L)`, which omits the last window; here the weight is the
    number of windows :math:`T - L + 1` and the start is uniform in :math:`\{0, \dots, T-L\}`, so every window
    of every experiment is equally likely.

    Parameters
    ----------
    experiments : list of (y (T, n_y), u (T, n_u)) arrays
    n : int
        Number of windows (>= 1).
    length : int
        Rows per window.
    rng : numpy.random.Generator
        Source of randomness (seeded by the caller).
    """
    if not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"sample_subsequences: n must be an integer >= 1, got {n!r}")
    if not isinstance(length, int | np.integer) or length < 2:
        raise ValueError(f"sample_subsequences: length must be an integer >= 2, got {length!r}")
    lengths = np.array([y.shape[0] for y, _ in experiments])
    windows = np.maximum(lengths - length + 1, 0)
    if windows.sum() == 0:
        raise ValueError(f"sample_subsequences: every experiment is shorter than length={length} rows "
                         f"(lengths {lengths.tolist()})")
    experiment = rng.choice(len(experiments), size=n, p=windows / windows.sum())
    start = rng.integers(0, windows[experiment])
    y = np.stack([experiments[e][0][s:s + length] for e, s in zip(experiment, start, strict=True)])
    u = np.stack([experiments[e][1][s:s + length] for e, s in zip(experiment, start, strict=True)])
    return Subsequences(torch.from_numpy(y), torch.from_numpy(u), experiment, start)
