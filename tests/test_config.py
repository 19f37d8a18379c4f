"""The experiment configuration: validation, a key that is the same in every process, and one real run."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tcu_lib.loop.references import random_step_sizes
from tcu_lib.study import config as cf
from tcu_lib.study import experiments as ex

PI = cf.ExperimentConfig("PI", Kp=0.4, Ki=0.002, profile=cf.Profile(quick=True), seed=3)


@pytest.mark.slow
def test_the_key_is_the_same_in_every_process():
    """Python's own hash() is salted per process; the key is a hash of the canonical JSON. Recorded value:
    the key this test printed when the schema was written (a changed field or default changes it, which
    must be a deliberate change of SCHEMA)."""
    code = ("from tcu_lib.study import config as cf; print(cf.ExperimentConfig('PI', Kp=0.4, Ki=0.002, "
            "profile=cf.Profile(quick=True), seed=3).key())")
    keys = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                           env={"PYTHONHASHSEED": str(s), "PATH": ""}).stdout.strip() for s in (1, 2, 3)}
    assert keys == {PI.key()}
    assert PI.key() == RECORDED_KEY


RECORDED_KEY = "c925bd4af500380d"  # schema 2


def test_equal_configurations_are_one_experiment():
    same = cf.ExperimentConfig("PI", Kp=0.4, Ki=0.002, profile=cf.Profile(quick=True), seed=3, delay_s=0)
    assert same == PI and same.key() == PI.key() and len({PI, same}) == 1
    assert PI.replace(seed=4).key() != PI.key()
    # settings a run does not use do not split the key: an MPC ignores PI gains; overrides are sorted
    m = cf.ExperimentConfig("NN-MPC", model="ab" * 32, Kp=0.9, overrides=(("sigma_y", 0.1), ("quant", 0.0)))
    assert m.Kp == 0.0 and m.key() == cf.ExperimentConfig(
        "NN-MPC", model="ab" * 32, overrides=(("quant", 0), ("sigma_y", 0.1))).key()
    assert m.delay_s == 1 and PI.delay_s == 0  # the study's defaults, made explicit
    assert cf.ExperimentConfig.from_dict(json.loads(m.canonical_json())) == m


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"controller": "LQR"}, r"controller must be one of .*got 'LQR'"),
    ({"controller": "NN-MPC"}, r"'NN-MPC' needs model = the SHA-256"),
    ({"controller": "PI", "model": "ab"}, r"'PI' takes no model"),
    ({"controller": "PI", "variant": "steam"}, r"unknown variant 'steam'"),
    ({"controller": "PI", "seed": -1}, r"seed must be an int >= 0, got -1"),
    ({"controller": "PI", "lam": float("nan")}, r"lam must be a finite number >= 0, got nan"),
    ({"controller": "PI", "delay_s": 0.5}, r"delay_s must be an int >= 0 \[s\] or None, got 0.5"),
    ({"controller": "PI", "overrides": (("sigma", 1.0),)}, r"override\(s\) \['sigma'\]"),
    ({"controller": "PI", "solver": "ipopt"},
     r"solver of controller 'PI' must be one of \('',\), got 'ipopt'"),
    ({"controller": "NN-MPC", "model": "ab" * 32, "solver": "qpoases"},
     r"solver of controller 'NN-MPC' must be one of \('ipopt', 'compiled'\), got 'qpoases'"),
    ({"controller": ex.LINEAR_ALS, "model": "ab" * 32, "solver": "osqp"},
     r"must be one of \('ipopt', 'hpipm', 'qpoases', 'compiled'\), got 'osqp'"),
])
def test_bad_configurations_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        cf.ExperimentConfig(**kwargs)


def test_bad_profiles_and_schemas_are_refused():
    with pytest.raises(ValueError, match=r"name must be one of \('study', 'random_steps'\), got 'ramp'"):
        cf.Profile(name="ramp")
    d = PI.to_dict() | {"schema": 0}
    with pytest.raises(ValueError, match=r"schema must be 2"):
        cf.ExperimentConfig.from_dict(d)


def test_the_solver_is_part_of_the_experiment():
    """Solvers that stop at other points of a nonconvex problem give other closed loops: the solver splits
    the key, the default is the study's (IPOPT), and the controller gets the named one."""
    root = Path(__file__).resolve().parents[1] / "models"
    texts = {name: (root / f"{name}.json").read_text() for name in ("nnarx", "linear_deployed")}
    nn = cf.ExperimentConfig("NN-MPC", model=cf.model_hash(texts["nnarx"]))
    lin = cf.ExperimentConfig(ex.LINEAR_ALS, model=cf.model_hash(texts["linear_deployed"]))
    assert nn.solver == lin.solver == "ipopt" and PI.solver == ""
    assert nn.key() != nn.replace(solver="compiled").key() and nn.key() == nn.replace(solver="ipopt").key()
    assert cf.make_controller(nn, texts["nnarx"]).solver == "ipopt"
    assert cf.make_controller(nn.replace(solver="compiled"), texts["nnarx"]).solver == "compiled"
    assert cf.make_controller(lin, texts["linear_deployed"]).qp_solver is None
    for qp in ("qpoases", "hpipm", "compiled"):
        assert cf.make_controller(lin.replace(solver=qp), texts["linear_deployed"]).qp_solver == qp


def test_run_config_is_the_experiment_of_notebook_05():
    """An independent route: the same PI run through experiments.run and metrics.costs by hand."""
    row, log = cf.run_config(PI)
    ref = ex.run(ex.PIController(Kp=0.4, Ki=0.002), ex.experiment_profile(quick=True), 3)
    assert log.equals(ref)
    c = ex.metrics.costs(ref, t0_min=4.0, t_end_min=14.0)
    assert (row["tracking"], row["energy"], row["total"]) == (c["tracking"], c["energy"], c["total"])
    assert row["key"] == PI.key() and row["fallbacks"] == 0


def test_a_model_text_that_does_not_match_its_hash_is_refused():
    with pytest.raises(ValueError, match=r"model text does not have the SHA-256 "):
        cf.run_config(cf.ExperimentConfig("NN-MPC", model="0" * 64), '{"kind": "x"}')
    text = '{"kind": "x"}'
    with pytest.raises(ValueError, match=r"has kind 'x': not a linear model nor an NNARX file"):
        cf.run_config(cf.ExperimentConfig("NN-MPC", model=cf.model_hash(text)), text)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), lo=st.floats(0.5, 12.0), width=st.floats(0.0, 12.0))
def test_random_step_sizes_stay_in_range_with_steps_of_the_given_size(seed, lo, width):
    """Every level lies in [low, high]; a step has the drawn size unless neither direction fits, and then
    it is the largest that does (only possible when step_max exceeds half the range)."""
    hi = min(lo + width, 25.0)
    p = random_step_sizes(np.random.default_rng(seed), 3600.0, lo, hi, 40.0, 65.0, 50.0, 300.0, 240.0, 480.0)
    levels = np.asarray(p.levels)
    assert levels.min() >= 40.0 and levels.max() <= 65.0 and p.times[1] == 300.0
    sizes = np.abs(np.diff(levels))
    clamped = (np.isclose(levels[1:], 40.0, atol=0.06) | np.isclose(levels[1:], 65.0, atol=0.06))
    ok = (sizes >= lo - 0.051) & (sizes <= hi + 0.051)  # levels are rounded to 0.1 K
    assert np.all(ok | (clamped & (hi > 12.5)))
