"""Robustness of the public API: faults in the closed loop, bad input, killed writes.

1. **Fault matrix.** Every fault kind of :data:`tcu_lib.faults.KINDS` with every controller of Table 1 (PI,
   linear MPC, NN-MPC on the small test models of ``tests/reference``), one short closed loop each
   (:func:`tcu_lib.experiments.run`): the loop runs to the end, inputs stay in :math:`[0, 1]^2` (eq. 1
   needs them there) and the digital inputs in {0, 1}, the tank never exceeds the interlock temperature by
   more than a physical bound, every fault and every fallback it causes is named in the ``event`` column,
   and tracking recovers once the fault has cleared.
2. **Bad input.** Model files of the other kind and truncated at any byte, non-finite or out-of-range
   references, invalid horizons, weights, budgets and delays, and invalid notebook parameters (papermill).
3. **Interrupted writes.** A kill in the middle of writing a CSV leaves the old file and no temporary file;
   :func:`tcu_lib.dataset.load_dataset` refuses a data set whose files changed after the manifest.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass

import numpy as np
import pandas as pd
import papermill as pm
import pytest
from papermill.exceptions import PapermillExecutionError
from synthetic import reference_models

from tcu_lib import io, paths, settings
from tcu_lib.control import MPC, SAFE_INPUT
from tcu_lib.data import dataset, load_log, save_log
from tcu_lib.events import Fallback
from tcu_lib.loop.faults import KINDS, Fault
from tcu_lib.loop.pi import PIController
from tcu_lib.loop.references import Steps
from tcu_lib.loop.simulate import run_closed_loop
from tcu_lib.models.linear import LinearModel
from tcu_lib.models.nnarx import NNARX
from tcu_lib.plant import WATER, TCUPlant
from tcu_lib.study import experiments, robustness

REFERENCE = paths.ROOT / "tests" / "reference"
#: PI gains of data collection (notebook 01) [1/K], [1/(K step)].
GAINS = {"Kp": 0.4, "Ki": 0.002}
#: Plant seed of the fault runs (noise, drift, calibration bias).
SEED = 0


@pytest.fixture(scope="module")
def models() -> dict:
    """The small dedicated models of the reference trajectories (tests/reference/make_reference.py)."""
    return reference_models()


def fresh_controller(models, name: str):
    """A new controller of Table 1 (no state carried over from another run)."""
    return experiments.make_controllers(**models, **GAINS)[name]


# ============================================================================================ fault matrix
@dataclass(frozen=True)
class Scenario:
    """A closed loop: hold 50 degC, the fault, then one step to 56 degC; tracking judged over ``window``."""

    profile: Steps
    fault_s: tuple[int, int]  # [start, end) of the fault [s]
    window: tuple[float, float]  # recovery window [s]: after the fault and after the step has settled


#: 11 minutes: the fault holds 3 minutes (120-300 s), the reference steps by 6 K at 420 s, and tracking is
#: judged over the last 2 minutes (540-660 s). The worst fault for recovery, a +20 K sensor spike, makes the
#: controllers cool the true temperature down to 30 degC; from 300 s they heat at full power and reach the
#: new 56 degC level by about 520 s.
DEFAULT = Scenario(Steps((0.0, 420.0), (50.0, 56.0), 660.0), (120, 300), (540.0, 660.0))
#: reference_unreachable (150 degC) needs 8 minutes to drive the tank to the 90 degC interlock (the heater
#: warms the loop at about 7 K/min; the PI and linear MPC trip it at about 456 s), then 4 minutes to cool back
#: to 50 degC before the step at 840 s; judged over the last 2 minutes.
UNREACHABLE = Scenario(Steps((0.0, 840.0), (50.0, 56.0), 1080.0), (120, 600), (960.0, 1080.0))

#: RMS of the true tracking error |T_feed_true - r| over the recovery window [K]. Without faults the three
#: controllers reach 0.16-0.19 K there (seed 0), made of the sensor's calibration bias (which every controller
#: tracks as if it were true: IEC 60751 class A, |b| <= 0.15 K + 0.002 |T| = 0.26 K at 56 degC), the 0.1 K
#: reading resolution, eq. (15)'s economic offset and model error; after the faults at most 0.44 K (the PI
#: after solver_timeout, whose integral winds up while its output is discarded). 1 K is five times the
#: no-fault value and far below the 6 K step and the 20-100 K the faults push the loop off: a controller left
#: in a fallback or with a stale reference, Kalman state or integral of several K would miss it.
RECOVERY_RMS_K = 1.0

#: Events that mean the controller itself failed (tcu_lib.simulate, tcu_lib.mpc).
CONTROLLER_FAILURE = "controller_error|mpc_error|solver_failed|state_reset"


def interlock_margin(p=WATER) -> float:
    r"""Upper bound of the tank's rise above ``T_max`` after the heater is cut [K] (about 2.1 K for water).

    The latch is evaluated once per 1 s sample (tcu_lib.plant, B7), so the heater may run for one more
    second, and the sheath (C_w) then still holds its excess heat over the fluid, at most
    :math:`C_w P / (hA)_w` (its steady excess at full power):

    .. math::  \Delta T \le \frac{P_{max}\,\Delta t + C_w P_{max} / (hA)_w}{C_{tank}}, \quad
               C_{tank} = V_{heater} \rho c + C_{heater,metal}, \quad P_{max} = P_h (1 + 5\sigma_{mains})^2

    All of it is put into the tank (advection to the cooler loop ignored), so the bound is conservative: the
    runs below overshoot by at most 0.18 K.
    """
    P_max = p.P_h * (1.0 + 5.0 * p.mains_sigma) ** 2  # [W], mains drift at 5 sigma
    C_tank = p.V_heater * 1e-3 * p.rho_f * p.c_f0 + p.C_heater_metal  # [J/K]
    return (P_max * p.dt + p.C_w * P_max / p.hA_w) / C_tank


def handled_events(kind: str, name: str) -> str | None:
    """Regex every controller tick during the fault must match: how the controller handled it (or None)."""
    mpc = name != "PI"
    return {
        "sensor_dropout": "nonfinite_measurement" if mpc else "pi:nonfinite_measurement",
        "solver_timeout": r"budget_overrun: injected solver timeout \(fault\), previous input kept",
        # the PI has no solver: its call fails and the loop keeps the input; the MPC's solve fails inside its
        # step, and its own fallback runs (the last plan, then the safe input)
        "solver_failure": (r"mpc_error: RuntimeError: injected solver failure \(fault\); fallback: (?:input "
                           r"\d+ of the last successful plan|safe input)") if mpc else
                          (r"controller_error: RuntimeError: injected solver failure \(fault\); previous "
                           r"input kept"),
        # the PI saturates; the NN-MPC clips r into its training range; the linear model (eq. 4, no losses)
        # has every temperature as a steady state, so 150 degC looks reachable and the terminal constraint
        # relaxes (the step is far beyond the horizon)
        "reference_unreachable": {"PI": "pi:saturated", experiments.LINEAR_MLE: "terminal_relaxed",
                                  experiments.LINEAR_ALS: "terminal_relaxed",
                                  "NN-MPC": "reference_out_of_range"}[name],
    }.get(kind)


MATRIX = [(k, c) for k in KINDS for c in experiments.CONTROLLERS]


@pytest.mark.parametrize(("kind", "name"), MATRIX,
                         ids=[f"{k}-{c.replace(' ', '_').replace(',', '')}" for k, c in MATRIX])
@pytest.mark.slow
def test_fault_matrix(models, kind, name):
    sc = UNREACHABLE if kind == "reference_unreachable" else DEFAULT
    fault = Fault(kind, *sc.fault_s)  # the kind's default magnitude (150 degC for the reference)
    ctrl = fresh_controller(models, name)
    log = experiments.run(ctrl, sc.profile, SEED, faults=[fault])
    start, end = sc.fault_s
    period = int(ctrl.period_s)  # controller ticks: PI every second, MPC every 6 s
    during = (log.t >= start) & (log.t < end)
    ticks = (log.t % period == 0) & during

    # the loop ran to the end: one row per second
    assert len(log) == int(sc.profile.duration)
    np.testing.assert_array_equal(log.t, np.arange(len(log)))
    # commanded analog inputs in [0, 1] (no tolerance: the loop clips to the bounds), digital inputs 0/1
    u = log[["u_heat", "u_cool"]].to_numpy()
    assert np.isfinite(u).all() and u.min() >= 0.0 and u.max() <= 1.0
    assert set(np.unique(log[["ud_heat", "ud_cool"]].to_numpy())) <= {0, 1}

    # the safety interlock: the true tank temperature stays below T_max plus the physical overshoot bound,
    # and the heater delivers no power in the second after the latch is set (truth at t: latch after the
    # step into t; P_heat at t + 1: the power over [t, t + 1))
    assert log.T_heater.max() <= WATER.T_max + interlock_margin()
    latched = log.interlock.to_numpy()[:-1] == 1.0
    assert (log.P_heat.to_numpy()[1:][latched] == 0.0).all()

    # the fault's begin and end are logged once, at their seconds
    begins = log.event.str.contains(f"fault:{kind} begins", regex=False)
    ends = log.event.str.contains(f"fault:{kind} ends", regex=False)
    assert log.t[begins].tolist() == [float(start)] and log.t[ends].tolist() == [float(end)]

    # every fallback is visible in the event column
    expected = handled_events(kind, name)
    if expected is not None:
        unnamed = log.t[ticks & ~log.event.str.contains(expected)]
        assert unnamed.empty, f"controller ticks without {expected!r}: t = {unnamed.tolist()[:5]} ..."
    else:
        # plant and measurement faults the controller cannot tell apart from a process change: it keeps
        # solving, and never fails
        failed = log.event[log.event.str.contains(CONTROLLER_FAILURE)]
        assert failed.empty, failed.iloc[0]
    # every flagged row says why in words, and an MPC fallback input says which input it used
    coded = log.fallback.to_numpy() != 0
    assert (log.event[coded] != "").all(), "a fallback code without an event"
    fell_back = (log.fallback.to_numpy() & (Fallback.PLAN | Fallback.SAFE_INPUT)) != 0
    silent = log.t[fell_back & ~log.event.str.contains("fallback: ")]
    assert silent.empty, f"fallback input without a 'fallback:' event at t = {silent.tolist()[:5]}"

    # what the fault does, as documented in tcu_lib.faults
    if kind == "sensor_dropout":
        assert log.T_feed[during].isna().all() and log.T_feed[~during].notna().all()
    if kind == "solver_timeout" or (kind == "solver_failure" and name == "PI"):
        # the previous input is kept for the whole fault
        held = log.loc[during, ["u_heat", "u_cool"]].to_numpy()
        np.testing.assert_array_equal(held, np.tile(log.loc[start - 1, ["u_heat", "u_cool"]], (len(held), 1)))
    if kind == "reference_unreachable":
        assert (log.r[during] == KINDS[kind]).all()
        if name == "NN-MPC":  # r clipped to the top of its training range, below the interlock
            assert (log.r_used[ticks] == ctrl.r_range[1]).all() and ctrl.r_range[1] < WATER.T_max
        else:  # the PI and linear MPC chase 150 degC: the interlock must have tripped and held
            assert log.interlock.max() == 1.0

    # recovery after the fault: tracking is back, with the profile's reference (no stale state)
    w = (log.t >= sc.window[0]) & (log.t < sc.window[1])
    assert (log.r[w] == sc.profile.sample()[w.to_numpy()]).all()
    rms = float(np.sqrt(((log.T_feed_true[w] - log.r[w]) ** 2).mean()))
    assert rms < RECOVERY_RMS_K, f"{name} after {kind}: RMS tracking error {rms:.2f} K over {sc.window} s"
    if "r_used" in log:  # the MPC solves for the current reference again, not a clipped or faulty one
        mpc_ticks = w & (log.t % 6 == 0)
        np.testing.assert_array_equal(log.r_used[mpc_ticks], log.r[mpc_ticks])
        assert (log.success[mpc_ticks] == 1.0).all()


def test_injected_failure_ticks_do_not_log_the_previous_calls_info(models):
    # on an injected solver_failure tick the MPC's solve does not run: the loop must not log the info and
    # event of an earlier call (a stale success = 1, or 'nonfinite_measurement' while the sensor reads)
    faults = [Fault("sensor_dropout", 120, 200), Fault("solver_failure", 150, 300)]
    log = experiments.run(fresh_controller(models, experiments.LINEAR_MLE), Steps((0.0,), (50.0,), 360.0),
                          SEED, faults=faults)
    failed = (log.t >= 150) & (log.t < 300) & (log.t % 6 == 0)
    assert not (log.success[failed] == 1.0).any(), "a tick whose solve never ran is logged as a success"
    back = failed & log.T_feed.notna()  # the sensor reads again from 200 s on
    assert not log.event[back].str.contains("nonfinite_measurement").any()


# =============================================================================================== bad input
# ---- model files: the other kind, and truncation at any byte (tests/test_linear.py and test_nnarx.py
# ---- cover a half-length cut, garbage bytes, a missing file and edited fields of the right kind)
LOADERS = {"LinearModel": LinearModel.load, "NNARX": NNARX.load}


@pytest.mark.parametrize(("loader", "file", "match"), [
    ("NNARX", "linear.json", r"linear\.json: field 'kind' is 'tcu_lib\.linear\.LinearModel', expected "
                             r"'tcu_lib\.nnarx\.NNARX' \(not an NNARX model file\)"),
    ("LinearModel", "nnarx.json", r"nnarx\.json: field 'kind' is 'tcu_lib\.nnarx\.NNARX', expected "
                                  r"'tcu_lib\.linear\.LinearModel' \(a file of another model kind\?\)"),
])
def test_model_file_of_the_other_kind(loader, file, match):
    with pytest.raises(ValueError, match=match):
        LOADERS[loader](REFERENCE / file)


def test_nnarx_of_another_architecture_is_not_a_linear_model(tmp_path):
    path = NNARX(N=4, hidden=6, seed=0).save(tmp_path / "n4.json")
    with pytest.raises(ValueError, match=r"n4\.json: field 'kind' is 'tcu_lib\.nnarx\.NNARX', expected"):
        LinearModel.load(path)
    assert NNARX.load(path).N == 4  # a valid NNARX file: only the caller's expectation can reject it
    with pytest.raises(ValueError, match=r"n4\.json: field 'architecture\.N' is 4, expected 8"):
        NNARX.load(path, expected={"N": 8})


@pytest.mark.parametrize("file", ["linear.json", "nnarx.json"])
@pytest.mark.parametrize("loader", sorted(LOADERS))
def test_model_file_truncated_at_any_byte(tmp_path, loader, file):
    text = (REFERENCE / file).read_text(encoding="utf-8")
    assert text.endswith("}\n")  # write_json: one object and a newline
    path = tmp_path / file
    # every cut that loses the closing brace: empty, one byte, 25 points inside, and just before the brace
    for cut in sorted({0, 1, *np.linspace(2, len(text) - 2, 25, dtype=int).tolist(), len(text) - 2}):
        path.write_text(text[:cut], encoding="utf-8")
        with pytest.raises(ValueError, match=rf"{file}: not valid JSON"):
            LOADERS[loader](path)
    # the complement: losing only the trailing newline leaves the whole object, which the right loader reads
    path.write_text(text[:-1], encoding="utf-8")
    if (loader == "NNARX") == (file == "nnarx.json"):
        LOADERS[loader](path)


# ---- references -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", experiments.CONTROLLERS)
def test_nan_in_the_reference_sequence(models, name):
    """30 s of NaN in the reference: the loop runs on; the PI holds, the MPC names it and falls back."""
    r = np.full(240, 50.0)
    r[60:90] = np.nan
    ctrl = fresh_controller(models, name)
    delay = 0 if name == "PI" else settings.MPC_DELAY_S
    log = run_closed_loop(TCUPlant(seed=SEED, T0=50.0), ctrl, r, len(r), delay=delay)
    assert len(log) == len(r)
    u = log[["u_heat", "u_cool"]].to_numpy()
    assert np.isfinite(u).all() and u.min() >= 0.0 and u.max() <= 1.0
    nan_r = log.r.isna()
    assert nan_r.sum() == 30
    assert not log.event.str.contains("controller_error|mpc_error").any()
    if name == "PI":
        assert log.event[nan_r].eq("pi:nonfinite_measurement").all()
        np.testing.assert_array_equal(log.u_heat[nan_r], log.u_heat[59])  # its output held
    else:
        ticks = nan_r & (log.t % 6 == 0)
        assert log.event[ticks].str.contains(r"nonfinite_reference: r = nan; no solve; fallback: ").all()
        after = (log.t >= 90) & (log.t % 6 == 0)
        assert (log.success[after] == 1.0).all()  # solving again once r is finite


@pytest.mark.parametrize("r", [math.inf, -math.inf, math.nan])
@pytest.mark.parametrize("which", ["linear", "nnarx"])
def test_mpc_step_with_a_nonfinite_reference(models, which, r):
    mpc = MPC(models["linear"] if which == "linear" else models["nnarx"])
    u = mpc.step(mpc.make_estimator().step(50.0, np.zeros(2)), r)
    # first tick: no plan to fall back on, so the safe input (heater and valve off)
    assert u == SAFE_INPUT
    assert f"nonfinite_reference: r = {r}; no solve" in mpc.event and "fallback: safe input" in mpc.event
    assert mpc.fallback == Fallback.BAD_REFERENCE | Fallback.SAFE_INPUT


def test_mpc_step_with_a_reference_out_of_range(models):
    linear, nnarx = models["linear"], models["nnarx"]
    mpc = MPC(linear, r_range=(30.0, 80.0))
    u = mpc.step(mpc.make_estimator().step(50.0, np.zeros(2)), -50.0)
    assert mpc.event.startswith("reference_out_of_range: r = -50 outside [30, 80], clipped to 30")
    assert mpc.info["r_used"] == 30.0 and all(0.0 <= v <= 1.0 for v in u)
    mpc = MPC(nnarx)  # default range: the outputs of its training data
    hi = mpc.r_range[1]
    u = mpc.step(mpc.make_estimator().step(50.0, np.zeros(2)), 1e6)
    assert "reference_out_of_range: r = 1e+06 outside" in mpc.event and mpc.info["r_used"] == hi
    assert all(0.0 <= v <= 1.0 for v in u)


@pytest.mark.parametrize("levels", [(50.0, math.nan), (math.inf, 50.0), (50.0, -math.inf)])
def test_steps_with_nonfinite_levels(levels):
    with pytest.raises(ValueError, match="Steps: levels must be finite"):
        Steps((0.0, 60.0), levels, 120.0)


def test_steps_with_a_nonfinite_time():
    # np.diff(t) <= 0 is False for NaN: without an explicit check r(t) would silently skip a level
    with pytest.raises(ValueError, match="Steps: times"):
        Steps((0.0, math.nan, 50.0), (1.0, 2.0, 3.0), 100.0)


# ---- horizons, weights, budgets, delays ----------------------------------------------------------------
@pytest.mark.parametrize(("kwargs", "match"), [
    ({"horizon": 0}, r"MPC: horizon must be an integer >= 1, got 0"),
    ({"horizon": -3}, r"MPC: horizon must be an integer >= 1, got -3"),
    ({"horizon": 2.5}, r"MPC: horizon must be an integer >= 1, got 2\.5"),
    ({"lam": -1.0}, r"MPC: lam: expected a number >= 0, got -1"),
    ({"lam": math.nan}, r"MPC: lam: expected a finite number, got nan"),
    ({"max_wall_time": -1.0}, r"MPC: max_wall_time: expected a number > 0, got -1"),
])
def test_mpc_rejects_bad_settings(models, kwargs, match):
    with pytest.raises(ValueError, match=match):
        MPC(models["linear"], **kwargs)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"budget_s": -1.0}, r"budget_s must be positive \(or None\), got -1"),
    ({"budget_s": 0.0}, r"budget_s must be positive \(or None\), got 0"),
    ({"budget_s": math.nan}, r"budget_s must be positive \(or None\), got nan"),
    ({"delay": -1}, r"delay must be one of \('none', 'measured'\) or an int in \[0, 1\), got -1"),
])
def test_run_closed_loop_rejects_bad_budget_and_delay(kwargs, match):
    with pytest.raises(ValueError, match=rf"run_closed_loop: {match}"):
        run_closed_loop(TCUPlant(seed=0), PIController(**GAINS), [50.0] * 10, 10, **kwargs)


# ---- notebook parameters, as passed with `papermill -p` ---------------------------------------------------
@pytest.mark.notebook
@pytest.mark.parametrize(("notebook", "bad", "match"), [
    ("01_data_collection_pi", {"n_train": -1}, r"parameter n_train = -1: expected >= 1"),
    ("02_linear_model_mle", {"burn_in": 0}, r"parameter burn_in = 0: expected >= 1"),
    ("05_experiments", {"horizon": 0}, r"parameter horizon = 0: expected >= 1"),
], ids=["01-n_train", "02-burn_in", "05-horizon"])
def test_notebook_rejects_an_invalid_parameter(tmp_path, notebook, bad, match):
    nb = paths.ROOT / "notebooks" / f"{notebook}.ipynb"
    folders = {name: str(tmp_path / name.removesuffix("_dir"))
               for name in ("data_dir", "models_dir", "figures_dir", "results_dir")}
    declared = pm.inspect_notebook(str(nb))
    params = {k: v for k, v in {"quick": True, **folders, **bad}.items() if k in declared}
    out = tmp_path / f"{notebook}.ipynb"
    with pytest.raises(PapermillExecutionError, match=match) as err:
        pm.execute_notebook(str(nb), str(out), parameters=params, kernel_name="python3", cwd=str(paths.ROOT),
                            progress_bar=False, execution_timeout=300)
    assert err.value.ename == "ParameterError" and re.search(match, err.value.evalue), err.value.evalue
    # it failed in the validation cell right after the (injected) parameters, before writing anything
    code = [c for c in json.loads(out.read_text())["cells"] if c["cell_type"] == "code"]
    failing = [i for i, c in enumerate(code) if c["metadata"].get("papermill", {}).get("exception")]
    assert len(failing) == 1 and "injected-parameters" in code[failing[0] - 1]["metadata"].get("tags", [])
    assert not any((tmp_path / name.removesuffix("_dir")).exists() for name in folders)


# ======================================================================================= interrupted writes
def kill_midway(monkeypatch):
    """Make ``DataFrame.to_csv`` write half its text into the open file, then die (KeyboardInterrupt)."""
    original = pd.DataFrame.to_csv

    def to_csv(self, path_or_buf=None, *args, **kwargs):
        text = original(self, None, *args, **kwargs)
        path_or_buf.write(text[: len(text) // 2])
        path_or_buf.flush()
        raise KeyboardInterrupt("killed while writing")

    monkeypatch.setattr(pd.DataFrame, "to_csv", to_csv)


@pytest.fixture(scope="module")
def pi_logs() -> list[pd.DataFrame]:
    """Two short PI logs of the simulated unit (valid 1 s logs, tcu_lib.data schema)."""
    refs = [Steps((0.0, 60.0), (50.0, 54.0), 120.0), Steps((0.0,), (45.0,), 90.0)]
    return dataset.collect("water", refs, [1, 2], **GAINS)


def test_killed_write_csv_keeps_the_old_file(tmp_path, monkeypatch):
    path = io.write_csv(tmp_path / "table.csv", pd.DataFrame({"a": [1.0, 2.0], "b": [3.0, 4.0]}))
    old = path.read_bytes()
    kill_midway(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        io.write_csv(path, pd.DataFrame({"a": np.arange(1000.0), "b": np.arange(1000.0)}))
    assert path.read_bytes() == old
    assert [p.name for p in tmp_path.iterdir()] == ["table.csv"]  # no temporary file left
    with pytest.raises(KeyboardInterrupt):  # a first write that dies leaves nothing at all
        io.write_csv(tmp_path / "new.csv", pd.DataFrame({"a": np.arange(1000.0)}))
    assert [p.name for p in tmp_path.iterdir()] == ["table.csv"]


def test_killed_save_log_keeps_the_old_log(tmp_path, monkeypatch, pi_logs):
    path = save_log(pi_logs[0], tmp_path / "exp.csv")
    old = path.read_bytes()
    kill_midway(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        save_log(pi_logs[1], path)
    monkeypatch.undo()
    assert path.read_bytes() == old and [p.name for p in tmp_path.iterdir()] == ["exp.csv"]
    pd.testing.assert_frame_equal(load_log(path)[["t", "T_feed", "u_heat"]],
                                  pi_logs[0][["t", "T_feed", "u_heat"]], check_dtype=False)


def test_load_dataset_refuses_changed_files_and_a_missing_manifest(tmp_path, pi_logs):
    folder = tmp_path / "data"
    dataset.save_dataset(folder, [pi_logs[0]], pi_logs[1], {"Kp": GAINS["Kp"], "Ki": GAINS["Ki"]})
    assert len(dataset.load_dataset(folder).train) == 1
    # a valid log written over a listed file after the manifest: only the hash can tell
    save_log(pi_logs[1], folder / "train_01.csv")
    with pytest.raises(ValueError, match=r"train_01\.csv: SHA-256 differs from .*manifest\.json \(the file "
                                         r"changed after notebook 01_data_collection_pi wrote it\); re-run"):
        dataset.load_dataset(folder)
    # a truncated file (a writer killed without tcu_lib.io)
    save_log(pi_logs[0], folder / "train_01.csv")
    text = (folder / "validation.csv").read_text()
    (folder / "validation.csv").write_text(text[: len(text) // 2])
    with pytest.raises(ValueError, match=r"validation\.csv: SHA-256 differs .*re-run notebook 01_data_coll"):
        dataset.load_dataset(folder)
    (folder / "manifest.json").unlink()
    with pytest.raises(FileNotFoundError, match=r"manifest\.json not found: run notebook "
                                                r"01_data_collection_pi first"):
        dataset.load_dataset(folder)


def test_a_manifest_role_typo_is_an_error_not_a_validation_log(tmp_path, pi_logs):
    """A role other than 'train' or 'validation' (here the typo 'trian') must not move a log silently."""
    folder = tmp_path / "data"
    dataset.save_dataset(folder, [pi_logs[0]], pi_logs[1], {"Kp": GAINS["Kp"], "Ki": GAINS["Ki"]})
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["experiments"][0]["role"] = "trian"
    io.write_json(folder / "manifest.json", manifest)
    with pytest.raises(ValueError, match=r"experiment entry 0 \('train_01\.csv'\) has role 'trian'; expected "
                                         r"one of \('train', 'validation'\)"):
        dataset.load_dataset(folder)


def test_identification_logs_carry_no_fallback_column(pi_logs):
    """collect() checks that the PI never fell back and stores the data without the all-zero code column."""
    assert all("fallback" not in log.columns for log in pi_logs)
    assert all("event" in log.columns for log in pi_logs)


def test_the_fault_study_builds_only_the_controllers_it_runs(models):
    """fault_study takes one factory per controller and calls it once per run it makes (baseline and fault
    run): no controller is built for nothing."""

    built: dict[str, int] = {}
    factories = experiments.controller_factories(**models, **GAINS)

    def counted(name):
        def make():
            built[name] = built.get(name, 0) + 1
            return factories[name]()
        return make

    table = robustness.fault_study({"PI": counted("PI")}, kinds=("sensor_spike",), seed=SEED,
                                   fault_start_s=60, fault_end_s=120)
    assert built == {"PI": 2} and table.completed.all() and table.controller.tolist() == ["PI"]


def test_pi_does_not_wind_up_while_its_output_is_discarded():
    """Under a solver_timeout fault the loop discards the PI's output every second; applied() takes each
    error out of the sum again. A small step (0.5 K) keeps the PI unsaturated, so the anti-windup rule never
    freezes the sum and only applied() can keep it: during the fault the logged sum (after each step,
    before the loop's verdict) is the sum before the fault plus that second's error alone, and the first
    step after it continues from the sum before the fault (exact float arithmetic: one addition each)."""
    profile = Steps((0.0, 60.0), (50.0, 50.5), 400.0)
    pi = PIController(Kp=0.4, Ki=0.002)
    log = experiments.run(pi, profile, SEED, faults=[Fault("solver_timeout", 60, 300)])
    assert not log.event.iloc[60:300].str.contains("pi:saturated").any()  # the premise of the test
    before = log.pi_integral.iloc[59]
    e = (log.r - log.T_feed).to_numpy()
    np.testing.assert_array_equal(log.pi_integral.iloc[60:301], before + e[60:301])
    assert (log.fallback.iloc[60:300] == int(Fallback.BUDGET_OVERRUN)).all() and log.fallback.iloc[300] == 0


def test_detection_is_the_first_alarm_or_fallback_from_the_start():
    log = pd.DataFrame({"t": np.arange(10.0), "fallback": [0, 1, 0, 0, 0, 0, 0, int(Fallback.PLAN), 0, 0],
                        "alarm": ["", "", "", "", "gap", "gap", "", "", "", ""]})
    assert robustness.detection(log, 0.0) == (1.0, "LOST_MEASUREMENT")  # a fallback before any alarm
    assert robustness.detection(log, 2.0) == (2.0, "gap")  # t = 4 s, 2 s after the start
    assert robustness.detection(log, 6.0) == (1.0, "PLAN")
    assert robustness.detection(log.drop(columns="alarm"), 2.0) == (5.0, "PLAN")  # a run without a monitor
    delay, by = robustness.detection(log, 8.0)
    assert math.isnan(delay) and by == ""


def test_the_fault_study_reports_detection_and_deviation(models):
    """With the monitor: the spike is noticed at its first second by the rate check, no run without a fault
    raises an alarm, and a half-power heater is not noticed (eq. (4)'s innovations on the step up stay
    within the CUSUM limit: a documented limit of the model check)."""
    factories = {"PI": experiments.controller_factories(**models, **GAINS)["PI"]}
    table = robustness.fault_study(factories, kinds=("sensor_spike", "heater_degraded"), seed=SEED,
                                   monitor=experiments.make_monitor(models["deployed"]))
    by = table.set_index("fault")
    spike, heater = by.loc["sensor_spike"], by.loc["heater_degraded"]
    assert spike.detected_after_s == 0.0 and "feed_rate" in spike.detected_by
    assert math.isnan(heater.detected_after_s) and heater.detected_by == ""
    assert (table.nofault_alarms == 0).all()
    # the same scenario (6 K step up) without a fault: the same baseline deviation; the degraded heater
    # reaches the step more slowly, so it deviates more
    assert spike.max_deviation_nofault_K == heater.max_deviation_nofault_K
    assert heater.max_deviation_K >= heater.max_deviation_nofault_K
