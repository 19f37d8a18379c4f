"""Checks of a notebook's parameters: the names papermill injected, their types and their ranges.

Each notebook declares its parameters in a cell tagged ``parameters`` as typed scalars with a comment
(``lam: float = 50.0  # energy weight``), so ``papermill --help-notebook`` documents them. Papermill only
*warns* about a name the notebook does not declare and injects values without checking them, so the first
code cell of every notebook calls :func:`check`::

    parameters.check(globals(), seed=at_least(0), lam=at_least(0.0))

Call it before any other import or assignment of the cell (the namespace then holds only the parameters,
the injected values and the ``parameters`` module). It raises :class:`ParameterError` for a name that is not a
declared parameter (a typo such as ``lamda``,
with the closest declared name), for a value of the wrong type (``lam="abc"``) and for a value out of range
(``seed=-3``), each message naming the parameter. The declared parameters are the annotated names of the
parameters cell (``__annotations__`` of the notebook's namespace); their annotations are the types.
"""

from __future__ import annotations

import difflib
import json
import math
import types
from collections.abc import Callable
from typing import Any


class ParameterError(ValueError):
    """A notebook parameter is unknown, of the wrong type or out of range."""


#: Marker left in the namespace by the first successful check.
_CHECKED = "_tcu_params_checked"
#: Names of an IPython namespace that are not variables of the notebook.
_IPYTHON = {"In", "Out", "exit", "quit", "get_ipython", "open"}


def _rule(test: Callable[[Any], bool], text: str) -> Callable[[Any], str | None]:
    def rule(v: Any) -> str | None:
        return None if test(v) else text
    rule.__doc__ = text
    return rule


def at_least(low: float) -> Callable[[Any], str | None]:
    """Range rule: finite and ``>= low``."""
    return _rule(lambda v: math.isfinite(v) and v >= low, f">= {low:g}")


def positive() -> Callable[[Any], str | None]:
    """Range rule: finite and ``> 0``."""
    return _rule(lambda v: math.isfinite(v) and v > 0, "> 0")


def between(low: float, high: float) -> Callable[[Any], str | None]:
    """Range rule: finite and in ``[low, high]``."""
    return _rule(lambda v: math.isfinite(v) and low <= v <= high, f"in [{low:g}, {high:g}]")


def one_of(*choices: Any) -> Callable[[Any], str | None]:
    """Rule: one of ``choices``."""
    return _rule(lambda v: v in choices, f"one of {list(choices)}")


def _type_ok(value: Any, kind: type) -> bool:
    if kind is bool:
        return isinstance(value, bool)
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if kind is float:  # an int is a fine float (papermill passes "-p lam 10" as 10)
        return isinstance(value, int | float) and not isinstance(value, bool)
    return isinstance(value, kind)


_TYPE_NAMES = {bool: "True or False", int: "an integer", float: "a number", str: "a string"}


def check(namespace: dict[str, Any], **rules: Callable[[Any], str | None]) -> dict[str, Any]:
    """Check the parameters of a notebook's namespace; return them as a dict (name -> value).

    Parameters
    ----------
    namespace : dict
        The notebook's ``globals()`` just after the parameters cell (and papermill's injected cell).
    **rules
        A range rule per parameter name (:func:`at_least`, :func:`positive`, :func:`between`,
        :func:`one_of` or any function returning None when the value is fine, else what was expected).

    Raises
    ------
    ParameterError
        An unknown parameter, a value of the wrong type or out of range; a rule for an undeclared name.
    """
    declared: dict[str, Any] = dict(namespace.get("__annotations__", {}))
    if not declared:
        raise ParameterError("no parameters declared: the parameters cell must define typed parameters "
                             "(name: type = value  # comment) before the checks")
    for name in rules:
        if name not in declared:
            raise ParameterError(f"parameters.check: a rule for {name!r}, which is not a declared parameter")
    # unknown names: only at the first check of a kernel (a cell run again later sees the notebook's own
    # variables too)
    first = _CHECKED not in namespace
    unknown = [k for k, v in namespace.items()
               if first and k not in declared and not k.startswith("_") and k not in _IPYTHON
               and not isinstance(v, types.ModuleType | types.FunctionType | type)]
    if unknown:
        hints = []
        for k in unknown:
            close = difflib.get_close_matches(k, list(declared), n=1)
            hints.append(f"{k!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
        raise ParameterError(f"unknown parameter(s) {', '.join(hints)}; this notebook's parameters are "
                             f"{', '.join(declared)}")
    values = {}
    for name, kind in declared.items():
        value = namespace[name]
        kind = {"bool": bool, "int": int, "float": float, "str": str}.get(kind, kind)  # string annotations
        if isinstance(kind, type) and not _type_ok(value, kind):
            expected = _TYPE_NAMES.get(kind, kind.__name__)
            raise ParameterError(f"parameter {name} = {value!r}: expected {expected}")
        rule = rules.get(name)
        problem = rule(value) if rule is not None else None
        if problem is not None:
            raise ParameterError(f"parameter {name} = {value!r}: expected {problem}")
        values[name] = value
    namespace[_CHECKED] = True
    return values


def json_object(text: str, name: str) -> dict[str, Any]:
    """A string parameter that holds a JSON object (``""``: an empty one), e.g. plant overrides.

    Raises
    ------
    ParameterError
        Not valid JSON, or not an object; the message names the parameter.
    """
    if not text.strip():
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ParameterError(f"parameter {name} = {text!r}: not valid JSON ({exc})") from None
    if not isinstance(value, dict):
        raise ParameterError(f"parameter {name} = {text!r}: expected a JSON object, e.g. "
                             '\'{"UA_unit": 8.0}\'')
    return value
