"""Notebook parameter checks (tcu_lib.parameters) on namespaces like the ones papermill leaves behind."""

from __future__ import annotations

import types

import pytest

from tcu_lib import parameters as P


def namespace(**injected):
    """A notebook namespace after its parameters cell (annotated) and papermill's injected cell."""
    ns = {"__annotations__": {"quick": bool, "seed": int, "lam": float, "variant": str},
          "quick": False, "seed": 7, "lam": 50.0, "variant": "water", "In": [], "_": None,
          "np": types.ModuleType("numpy"), "P": P}
    ns.update(injected)
    return ns


def test_declared_values_pass_and_are_returned():
    ns = namespace(lam=10)  # papermill passes "-p lam 10" as an int: a fine float
    assert P.check(ns, seed=P.at_least(0), lam=P.at_least(0.0)) == {"quick": False, "seed": 7, "lam": 10,
                                                                      "variant": "water"}


def test_a_typo_is_an_unknown_parameter_with_a_suggestion():
    with pytest.raises(P.ParameterError, match=r"unknown parameter\(s\) 'lamda' \(did you mean 'lam'\?\); "
                                               r"this notebook's parameters are quick, seed, lam, variant"):
        P.check(namespace(lamda=10))


def test_wrong_types_name_the_parameter():
    with pytest.raises(P.ParameterError, match=r"parameter lam = 'abc': expected a number"):
        P.check(namespace(lam="abc"))
    with pytest.raises(P.ParameterError, match=r"parameter quick = 1: expected True or False"):
        P.check(namespace(quick=1))
    with pytest.raises(P.ParameterError, match=r"parameter seed = True: expected an integer"):
        P.check(namespace(seed=True))  # a bool is not an int here
    with pytest.raises(P.ParameterError, match=r"parameter seed = 2.5: expected an integer"):
        P.check(namespace(seed=2.5))


def test_ranges_name_the_parameter():
    with pytest.raises(P.ParameterError, match=r"parameter seed = -3: expected >= 0"):
        P.check(namespace(seed=-3), seed=P.at_least(0))
    with pytest.raises(P.ParameterError, match=r"parameter lam = nan: expected > 0"):
        P.check(namespace(lam=float("nan")), lam=P.positive())
    with pytest.raises(P.ParameterError, match=r"parameter lam = 120.0: expected in \[0, 100\]"):
        P.check(namespace(lam=120.0), lam=P.between(0, 100))
    with pytest.raises(P.ParameterError, match=r"variant = 'glycol': expected one of \['water', 'oil'\]"):
        P.check(namespace(variant="glycol"), variant=P.one_of("water", "oil"))


def test_a_second_check_ignores_the_notebooks_own_variables():
    """Re-running the checks cell in JupyterLab after later cells: only types and ranges are checked."""
    ns = namespace()
    P.check(ns)
    ns["rmse"] = 0.3  # a variable of a later cell
    assert P.check(ns)["seed"] == 7
    ns["seed"] = -1
    with pytest.raises(P.ParameterError, match="parameter seed = -1"):
        P.check(ns, seed=P.at_least(0))


def test_misuse_is_refused():
    with pytest.raises(P.ParameterError, match="no parameters declared"):
        P.check({"x": 1})
    with pytest.raises(P.ParameterError, match="a rule for 'lamda', which is not a declared parameter"):
        P.check(namespace(), lamda=P.positive())


def test_json_object():
    assert P.json_object("", "overrides") == {}
    assert P.json_object(' {"UA_unit": 8.0}', "overrides") == {"UA_unit": 8.0}
    with pytest.raises(P.ParameterError, match=r"parameter overrides = '\{UA_unit: 8\}': not valid JSON"):
        P.json_object("{UA_unit: 8}", "overrides")
    with pytest.raises(P.ParameterError, match=r"parameter overrides = '\[1\]': expected a JSON object"):
        P.json_object("[1]", "overrides")
