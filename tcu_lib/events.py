"""What went wrong in a closed-loop tick, as a code: the :class:`Fallback` flags, and strict mode.

Every row of a closed-loop log (:func:`tcu_lib.loop.simulate.run_closed_loop`) carries a ``fallback`` column:
0 when the controller applied a fresh, successful decision from a finite measurement, otherwise the OR of the
flags below. The ``event`` column says the same in words, for people; programs (the metrics, the fault
study) read the code.

Strict mode. A controller in the loop never crashes the experiment: trouble becomes a fallback, an event and
a flag. A *programming error* (a ``TypeError``, ``AttributeError``, ...) is a bug, not trouble of the unit:
with ``strict`` on it propagates and stops the run; with ``strict`` off it is caught like any other
failure, flagged :attr:`Fallback.PROGRAMMING_ERROR` and counted by :func:`tcu_lib.study.metrics.
solver_statistics`, so the study shows it instead of swallowing it. The default of ``strict`` is the
environment variable ``TCU_STRICT`` (``1``: on); the test suite sets it.
"""

from __future__ import annotations

import contextlib
import enum
import os
import warnings
from collections.abc import Iterator

#: Exceptions that mean a bug in the code rather than a problem of the unit or the solver.
PROGRAMMING_ERRORS: tuple[type[BaseException], ...] = (
    TypeError, AttributeError, NameError, IndexError, KeyError, AssertionError, ImportError,
    NotImplementedError)


class Fallback(enum.IntFlag):
    """Why a tick did not apply a fresh, successful control decision (0: it did)."""

    NONE = 0
    #: The measurement was not finite: the estimator coasted on its prediction, or the PI held its output.
    LOST_MEASUREMENT = 1
    #: The state estimate was not finite and the estimator restarted.
    STATE_RESET = 2
    #: The MPC applied the next input of its last successful plan.
    PLAN = 4
    #: The MPC applied its safe input (heater and valve off).
    SAFE_INPUT = 8
    #: IPOPT failed, or returned non-finite numbers.
    SOLVER_FAILED = 16
    #: The controller raised (an operational error); the loop kept the previous input.
    CONTROLLER_ERROR = 32
    #: The controller took longer than the real-time budget; the loop kept the previous input.
    BUDGET_OVERRUN = 64
    #: A programming error was caught (strict mode off); the loop or the MPC fell back.
    PROGRAMMING_ERROR = 128
    #: The reference was not finite.
    BAD_REFERENCE = 256
    #: The plausibility monitor found the feed sensor implausible: the controller read a substitute (the
    #: return sensor) or, with no plausible sensor left, was skipped for the safe input.
    IMPLAUSIBLE_MEASUREMENT = 512


def is_programming_error(exc: BaseException) -> bool:
    """True for the exceptions of :data:`PROGRAMMING_ERRORS` (bugs, not trouble of the unit)."""
    return isinstance(exc, PROGRAMMING_ERRORS)


def strict_default() -> bool:
    """Default of every ``strict`` argument: is ``TCU_STRICT`` in the environment ``1``, ``true``, ``yes``?"""
    return os.environ.get("TCU_STRICT", "").strip().lower() in ("1", "true", "yes")


def resolve_strict(strict: bool | None) -> bool:
    """``strict`` itself, or :func:`strict_default` when it is None."""
    return strict_default() if strict is None else bool(strict)


def describe(code: int) -> str:
    """The flags of a ``fallback`` code by name, e.g. ``"PLAN|SOLVER_FAILED"`` (``"NONE"`` for 0).

    >>> describe(Fallback.PLAN | Fallback.SOLVER_FAILED)
    'PLAN|SOLVER_FAILED'
    """
    flags = [f.name for f in Fallback if f.value and int(code) & f.value]
    return "|".join(str(n) for n in flags) or "NONE"


@contextlib.contextmanager
def as_notes(*categories: type[Warning]) -> Iterator[list[str]]:
    """Print the warnings of ``categories`` (default: UserWarning) raised inside as ``note: ...`` lines.

    For notebooks, where a warning is expected and explained in the text (a maximum-likelihood estimate on
    the edge of its admissible set, say): in JupyterLab a warning looks like an error (stderr, red), a note
    does not. Other warnings pass through unchanged. Yields the list of notes.

    >>> import warnings
    >>> with as_notes() as notes:
    ...     warnings.warn("q2 is on its bound")
    note: q2 is on its bound
    """
    kinds = categories or (UserWarning,)
    notes: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        yield notes
    for w in caught:
        if issubclass(w.category, kinds):
            notes.append(str(w.message))
            print(f"note: {w.message}")
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
