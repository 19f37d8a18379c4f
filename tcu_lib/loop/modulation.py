r"""Delta modulation of the analog inputs into binary actuator commands, eq. (1) of the paper.

Every :math:`\Delta t = 1` s the analog input :math:`u^m_k \in [0, 1]` of channel
:math:`m \in \{\text{heat}, \text{cool}\}` becomes the binary command

.. math::

    \tilde u^m_k = \begin{cases} 1 & \text{if } \sum_{i=0}^{k-1} \tilde u^m_i < \sum_{i=0}^{k} u^m_i \\
                   0 & \text{else} \end{cases}                                        \qquad (1)

Invariant (proof by induction in ``docs/modulation.md``): with :math:`D_k = \sum_{i\le k} \tilde u_i` and
:math:`S_k = \sum_{i \le k} u_i`, for inputs in :math:`[0, 1]`

.. math::  0 \le D_k - S_k < 1 \quad\text{for all } k, \qquad\text{i.e. } D_k = \lceil S_k \rceil .

Implementation: instead of two growing floating-point sums (whose rounding drifts over long runs) the
modulator keeps the running error :math:`e_k = D_k - S_k`, which stays in :math:`[0, 1)`, **exactly**:
every IEEE double is an integer multiple of :math:`2^{-1074}`, so :math:`e_k` is held as a Python integer in
units of :math:`2^{-1074}` and the comparison of eq. (1),
:math:`D_{k-1} < S_k \Leftrightarrow e_{k-1} < u_k`, is exact.
The invariant therefore holds against the exact sums of the given inputs, for runs of any length.

Initial state: :math:`e_{-1} = 0` (both sums empty), so the first positive input gives an immediate pulse.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

#: Inputs this close outside [0, 1] are clipped to the bound (solver round-off); farther is an error.
BOUND_TOL = 1e-9

# All finite doubles are integer multiples of 2**-1074; ONE is 1.0 in those units.
_SHIFT = 1074
_ONE = 1 << _SHIFT


def _to_units(x: float) -> int:
    """Exact value of the double ``x`` in units of 2**-1074 (an integer)."""
    n, d = float(x).as_integer_ratio()  # d = 2**j with j <= 1074, so n * 2**(1074 - j)
    return n << (_SHIFT + 1 - d.bit_length())


def _check(value: float, channel: str, step: int) -> float:
    """Validate one analog input; return it clipped to [0, 1] (within BOUND_TOL)."""
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"delta modulation: channel {channel!r} at step {step}: input is {v}, expected a "
                         "finite value in [0, 1]")
    if v < -BOUND_TOL or v > 1.0 + BOUND_TOL:
        raise ValueError(f"delta modulation: channel {channel!r} at step {step}: input {v!r} is outside "
                         f"[0, 1] (tolerance {BOUND_TOL})")
    return min(max(v, 0.0), 1.0)


class DeltaModulator:
    """Streaming delta modulator, eq. (1), for one or several channels.

    Parameters
    ----------
    channels : int or sequence of str
        Number of channels, or their names (used in error messages). Default: ``("heat", "cool")``.

    Examples
    --------
    >>> dm = DeltaModulator(channels=("heat",))
    >>> [int(dm.step(0.3)[0]) for _ in range(7)]
    [1, 0, 0, 1, 0, 0, 1]
    """

    def __init__(self, channels: int | Sequence[str] = ("heat", "cool")):
        if isinstance(channels, int | np.integer):
            if channels < 1:
                raise ValueError(f"DeltaModulator: channels must be >= 1, got {channels}")
            channels = tuple(f"ch{i}" for i in range(int(channels)))
        self.channels = tuple(str(c) for c in channels)
        if not self.channels:
            raise ValueError("DeltaModulator: at least one channel is needed")
        self.reset()

    def reset(self) -> None:
        """Empty both sums: :math:`e_{-1} = 0`, step counter 0."""
        self._e = [0] * len(self.channels)  # e = D - S in units of 2**-1074, exactly
        self.k = 0

    @property
    def error(self) -> np.ndarray:
        """Current :math:`D_k - S_k` per channel (in [0, 1)), as floats."""
        return np.array([e / _ONE for e in self._e])

    def step(self, u: float | Sequence[float] | np.ndarray) -> np.ndarray:
        """Convert one analog sample per channel into its binary command.

        Parameters
        ----------
        u : float or array_like of shape (m,)
            Analog inputs in [0, 1] (a scalar for a one-channel modulator).

        Returns
        -------
        numpy.ndarray of int8, shape (m,)
            The binary commands :math:`\\tilde u_k` of eq. (1).

        Raises
        ------
        ValueError
            If an input is NaN, infinite or outside [0, 1] (beyond :data:`BOUND_TOL`); the message names the
            channel and the step. The modulator state is left unchanged.
        """
        # the closed loop's (u_heat, u_cool), a tuple of floats, goes without the round trip through numpy
        inputs: Sequence[float]
        if type(u) is tuple and len(u) == len(self.channels) and all(type(v) is float for v in u):
            inputs = u
        else:
            arr = np.atleast_1d(np.asarray(u, dtype=float))
            if arr.shape != (len(self.channels),):
                raise ValueError(f"DeltaModulator.step: expected {len(self.channels)} input(s) for channels "
                                 f"{self.channels}, got shape {arr.shape}")
            inputs = arr.tolist()
        vals = [_check(v, c, self.k) for v, c in zip(inputs, self.channels, strict=True)]
        out = np.zeros(len(vals), dtype=np.int8)
        for j, v in enumerate(vals):
            u_units = _to_units(v)
            # eq. (1): pulse iff D_{k-1} < S_k  <=>  e_{k-1} = D_{k-1} - S_{k-1} < u_k
            if self._e[j] < u_units:
                out[j] = 1
                self._e[j] += _ONE - u_units  # e_k = e_{k-1} + 1 - u_k
            else:
                self._e[j] -= u_units  # e_k = e_{k-1} - u_k
        self.k += 1
        return out


def delta_modulate(u: Sequence[float] | np.ndarray, channels: Sequence[str] | None = None) -> np.ndarray:
    """Batch delta modulation, eq. (1), of a whole input sequence.

    Parameters
    ----------
    u : array_like, shape (T,) or (T, m)
        Analog inputs in [0, 1], one row per 1 s step.
    channels : sequence of str, optional
        Channel names for error messages (default ``heat, cool`` for two channels, else ``ch0, ch1, ...``).

    Returns
    -------
    numpy.ndarray of int8, same shape as ``u``
        Binary commands, with :math:`0 \\le \\sum \\tilde u - \\sum u < 1` at every prefix.

    Raises
    ------
    ValueError
        NaN, infinite or out-of-range input; the message names the channel and the step (0-based).
    """
    arr = np.asarray(u, dtype=float)
    if arr.ndim not in (1, 2):
        raise ValueError(f"delta_modulate: u must have shape (T,) or (T, m), got {arr.shape}")
    x = arr.reshape(len(arr), -1)
    m = x.shape[1]
    if channels is None:
        channels = ("heat", "cool") if m == 2 else tuple(f"ch{i}" for i in range(m))
    if len(channels) != m:
        raise ValueError(f"delta_modulate: {len(channels)} channel names for {m} columns")
    dm = DeltaModulator(channels)
    out = np.empty(x.shape, dtype=np.int8)
    for k in range(len(x)):
        out[k] = dm.step(x[k])
    return out.reshape(arr.shape)
