"""Piecewise-constant reference profiles for data collection and experiments.

The paper's PI data collection tracks a piecewise-constant reference "chosen to generate an informative
data set" (Section III-A): in closed loop the data are informative when the reference is persistently
exciting (Ljung 1999, Thm. 13.2). :func:`random_steps` draws such references: levels uniform over the
operating range and hold times uniform between a few loop time constants and several minutes. A random
step sequence with varying hold times has a continuous spectrum from 1/(longest hold) up to about
1/(shortest hold), so it excites the plant at every frequency its 6 s model must capture; the uniform levels
spread the data over the temperature range where the cooling gain changes.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from ..settings import MODEL_PERIOD_S


@dataclass(frozen=True)
class Steps:
    """A piecewise-constant reference ``r(t)``.

    Parameters
    ----------
    times : sequence of float
        Start time of each level [s]; the first must be 0 and the times strictly increasing.
    levels : sequence of float
        Reference value of each segment [degC].
    duration : float
        Total length [s]; ``r(t)`` is defined on ``[0, duration)``.
    """

    times: tuple[float, ...]
    levels: tuple[float, ...]
    duration: float

    def __post_init__(self):
        t = np.asarray(self.times, dtype=float)
        v = np.asarray(self.levels, dtype=float)
        if len(t) == 0 or len(t) != len(v):
            raise ValueError(f"Steps: times and levels must be non-empty and of equal length, got {len(t)} "
                             f"and {len(v)}")
        if not np.all(np.isfinite(t)) or t[0] != 0.0 or np.any(np.diff(t) <= 0):
            raise ValueError(f"Steps: times must be finite, start at 0 and increase, got {t.tolist()}")
        if not np.all(np.isfinite(v)):
            raise ValueError("Steps: levels must be finite")
        if not np.isfinite(self.duration):
            raise ValueError(f"Steps: duration must be finite, got {self.duration}")
        if not self.duration > t[-1]:
            raise ValueError(f"Steps: duration {self.duration} must exceed the last step time {t[-1]}")
        object.__setattr__(self, "times", tuple(float(x) for x in t))
        object.__setattr__(self, "levels", tuple(float(x) for x in v))

    def __call__(self, t: float) -> float:
        """Reference at time ``t`` [s] (the level of the last step at or before ``t``)."""
        i = bisect.bisect_right(self.times, t) - 1  # np.searchsorted(side="right") without an array per call
        return self.levels[max(i, 0)]

    def sample(self, period_s: float = 1.0) -> np.ndarray:
        """Values at ``0, period_s, 2 period_s, ...`` up to ``duration`` (exclusive)."""
        t = np.arange(0.0, self.duration, period_s)
        idx = np.searchsorted(self.times, t, side="right") - 1
        return np.asarray(self.levels)[idx]


def random_steps(rng: np.random.Generator, duration_s: float, low: float, high: float,
                 hold_min_s: float, hold_max_s: float, start: float | None = None,
                 min_jump: float = 2.0, quantum_s: float = MODEL_PERIOD_S) -> Steps:
    """Draw a persistently exciting random step reference.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness (seeded by the caller).
    duration_s : float
        Length of the profile [s].
    low, high : float
        Range of the levels [degC].
    hold_min_s, hold_max_s : float
        Range of the hold time of each level [s], before rounding up to ``quantum_s`` (so a hold can exceed
        ``hold_max_s`` by less than one quantum); the last level is cut at ``duration_s``.
    start : float, optional
        First level [degC]; drawn like the others when omitted.
    min_jump : float
        Smallest step between consecutive levels [K], so every step excites the plant.
    quantum_s : float
        Step times are multiples of this [s] (6 s: steps fall on the MPC/identification grid).

    Returns
    -------
    Steps
    """
    if not (high > low and hold_max_s >= hold_min_s > 0 and duration_s > 0):
        raise ValueError("random_steps: need high > low, hold_max_s >= hold_min_s > 0, duration_s > 0")
    if min_jump >= high - low:
        raise ValueError(f"random_steps: min_jump {min_jump} K must be below the range {high - low} K")
    times, levels = [0.0], [float(start) if start is not None else round(float(rng.uniform(low, high)), 1)]
    t = 0.0
    while True:
        t += quantum_s * np.ceil(rng.uniform(hold_min_s, hold_max_s) / quantum_s)
        if t >= duration_s:
            break
        while True:
            level = float(rng.uniform(low, high))
            if abs(level - levels[-1]) >= min_jump:
                break
        times.append(t)
        levels.append(round(level, 1))
    return Steps(tuple(times), tuple(levels), float(duration_s))


def random_step_sizes(rng: np.random.Generator, duration_s: float, step_min: float, step_max: float,
                      low: float, high: float, start: float, first_hold_s: float, hold_min_s: float,
                      hold_max_s: float, quantum_s: float = MODEL_PERIOD_S) -> Steps:
    """Draw a step reference whose step sizes (not levels) are uniform in ``[step_min, step_max]`` [K].

    A test profile rather than an identification reference: the sensitivity study asks how the controllers
    compare as a function of the size of the steps they must follow. Each step goes up or down with equal
    probability, and the other way when the first choice would leave ``[low, high]`` [degC]. The first level
    ``start`` is held ``first_hold_s`` (the costs are averaged after a settling time), the later ones a hold
    time drawn uniformly in ``[hold_min_s, hold_max_s]`` and rounded up to ``quantum_s``.

    Raises
    ------
    ValueError
        Sizes that do not fit the range, or holds and durations that are not positive.
    """
    if not (0 < step_min <= step_max and step_max <= high - low and low <= start <= high):
        raise ValueError(f"random_step_sizes: need 0 < step_min <= step_max <= high - low and low <= start "
                         f"<= high, got step_min={step_min}, step_max={step_max}, low={low}, high={high}, "
                         f"start={start}")
    if not (0 < first_hold_s < duration_s and 0 < hold_min_s <= hold_max_s):
        raise ValueError(f"random_step_sizes: need 0 < first_hold_s < duration_s and 0 < hold_min_s <= "
                         f"hold_max_s, got first_hold_s={first_hold_s}, duration_s={duration_s}, "
                         f"hold_min_s={hold_min_s}, hold_max_s={hold_max_s}")
    times, levels = [0.0], [float(start)]
    t = float(first_hold_s)
    while t < duration_s:
        size = float(rng.uniform(step_min, step_max))
        sign = 1.0 if rng.random() < 0.5 else -1.0
        if not low <= levels[-1] + sign * size <= high:
            sign = -sign
        if not low <= levels[-1] + sign * size <= high:  # neither direction fits: the largest that does
            sign = 1.0 if high - levels[-1] >= levels[-1] - low else -1.0
            size = min(size, high - levels[-1] if sign > 0 else levels[-1] - low)
        times.append(t)
        levels.append(round(levels[-1] + sign * size, 1))
        t += quantum_s * np.ceil(rng.uniform(hold_min_s, hold_max_s) / quantum_s)
    return Steps(tuple(times), tuple(levels), float(duration_s))


#: The closed loop of the solver benchmarks (``benchmarks/bench_mpc.py``) and of the tests that compare
#: solvers on it: 40 minutes from 40 degC, six steps of 6-22 K up and down, each level held 4-7 minutes.
BENCHMARK_STEPS = Steps((0.0, 300.0, 660.0, 1020.0, 1440.0, 1860.0, 2160.0),
                        (40.0, 52.0, 45.0, 60.0, 38.0, 50.0, 56.0), 2400.0)
