"""Regression test: a 5-minute closed loop of each controller against its stored reference trajectory.

The references (``tests/reference/closed_loop_*.csv``), the small models they use (``linear.json``,
``nnarx.json``) and the library versions they were made with (``reference.json``) come from
``tests/reference/make_reference.py``; this test loads the stored models, re-runs the same closed loops with
the same settings (the script's :func:`run_references`) and compares them with the CSVs.

Tolerances (why each is what it is):

* **Same machine and library versions: every column is bit-identical.** The plant's noise comes from a seeded
  generator, the PI is plain float arithmetic, IPOPT/MUMPS repeat themselves on identical inputs, and the
  modulator (eq. 1) is exact (integer arithmetic). ``make_reference.py`` run twice gives the same bytes, with
  or without ``OMP_NUM_THREADS=1``.
* ``t``, ``r``, ``ud_heat``, ``ud_cool``, ``T_feed`` and, for the PI, ``u_heat``, ``u_cool``: **exact**. The
  plant sees only the digital inputs and its seeded noise, so while ``ud`` agrees the plant performs the same
  operations; the measured ``T_feed`` is quantised to the 0.1 K sensor resolution, so an ulp of difference in
  the plant's state could only show if it sat exactly on a rounding boundary. The PI input is a function of
  ``r`` and ``T_feed`` alone.
* ``T_feed_true`` (the plant's hidden state): absolute :data:`ATOL_T_TRUE` = 1e-9 K. The plant's
  discretisation uses ``scipy.linalg.expm`` (BLAS kernels chosen per CPU), which may round differently in the
  last bits on another machine: an ulp of 50 degC is 7e-15 K, and 300 steps of a stable plant add up to
  about 2e-12 K. 1e-9 K is 500 times that and 1e8 times below the 0.1 K sensor resolution.
* MPC ``u_heat``, ``u_cool``: absolute :data:`ATOL_U` = 1e-5. IPOPT stops at tol 1e-8 (scaled KKT error), so
  an input is only determined to the solution's accuracy, which the study's settings make 4e-7 for the
  NN-MPC and about 4e-3 for the linear MPC (measured by re-solving the reference's ticks with tol 1e-12; for
  the linear MPC IPOPT's gradient-based scaling, set off by the penalty weight rho = 1e4, loosens the
  tolerance: without it the accuracy is 1e-4). Round-off differences between machines move IPOPT's iterates
  by round-off times the problem's condition, far below 1e-5, as long as IPOPT takes the same number of
  iterations; if it stops one iteration earlier or later somewhere, the linear MPC's input can move by up to
  its accuracy and this test fails on that machine: regenerate the reference there (the message says so).
  Torch plays no part in the re-run beyond loading the weights (the MPC evaluates the NNARX through CasADi),
  and the weights round-trip exactly through the JSON file.
* A digital input that flips because its analog input sat within the analog difference of a modulator
  threshold (eq. 1: a pulse iff :math:`D_{k-1} < S_k`) is not a regression. After such a flip the two
  trajectories are different experiments, so the comparison ends at the flip (with a warning, naming the
  margin) provided the analog inputs agreed within :data:`ATOL_U` up to it and both digital sequences obey
  eq. (1) for their own analog inputs. The PI allows no flip.
"""

from __future__ import annotations

import json
import warnings
from fractions import Fraction

import numpy as np
import pandas as pd
import pytest
from synthetic import reference_models, reference_script

from tcu_lib import io, paths
from tcu_lib.study import experiments

FOLDER = paths.ROOT / "tests" / "reference"
REGENERATE = ("if the change is intended, regenerate the references with "
              "`.venv/bin/python tests/reference/make_reference.py` and commit tests/reference/")
#: MPC analog inputs [-] (see the module docstring).
ATOL_U = 1e-5
#: Hidden feed temperature [K] (see the module docstring).
ATOL_T_TRUE = 1e-9


_script = reference_script  # tests/synthetic.py


mr = _script()
META = json.loads((FOLDER / "reference.json").read_text(encoding="utf-8"))


def _versions_note() -> str:
    """Which library versions differ from those the references were made with ("" if none)."""
    now = mr.versions()
    diff = [f"{k} {META['versions'].get(k)} -> {v}" for k, v in now.items() if META["versions"].get(k) != v]
    return f" (versions differ from the reference's: {', '.join(diff)})" if diff else ""


def read_reference(name: str) -> pd.DataFrame:
    """A reference CSV, every float parsed exactly (Python's correctly rounded ``float``)."""
    raw = pd.read_csv(FOLDER / mr.FILES[name], dtype=str)
    return pd.DataFrame({c: np.array([float(v) for v in raw[c]]) for c in raw.columns})


def modulate_exact(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (1) in exact rational arithmetic: the pulses and the margins :math:`S_k - D_{k-1}`.

    A pulse is fired iff the margin is > 0; an independent route to :mod:`tcu_lib.modulation` (which keeps the
    running error in integer units of 2**-1074).
    """
    e = Fraction(0)  # D_{k-1} - S_{k-1}
    pulses, margins = np.zeros(len(u), dtype=int), []
    for k, v in enumerate(u):
        m = Fraction(float(v)) - e  # S_k - D_{k-1}
        pulses[k] = int(m > 0)
        e += pulses[k] - Fraction(float(v))
        margins.append(m)
    return pulses, np.array([float(m) for m in margins])


def _first_bad(t: np.ndarray, a: np.ndarray, b: np.ndarray, atol: float) -> tuple[float, float] | None:
    """(first time stamp, max |difference|) where |a - b| > atol, or None."""
    d = np.abs(a - b)
    bad = ~(d <= atol)  # NaN counts as a difference
    if not bad.any():
        return None
    return float(t[np.argmax(bad)]), float(np.nanmax(np.where(np.isnan(d), np.inf, d)))


def _differs(bad: tuple[float, float]) -> str:
    return f"differs first at t = {bad[0]:g} s (max |diff| {bad[1]:.3g}"


# ------------------------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def models() -> dict:
    for f in ("linear.json", "linear_deployed.json", "nnarx.json"):
        assert io.sha256_file(FOLDER / f) == META["sha256"][f], (
            f"tests/reference/{f} differs from the file the references were made with (reference.json): "
            f"{REGENERATE}")
    return reference_models()


@pytest.fixture(scope="module")
def reruns(models) -> dict[str, pd.DataFrame]:
    return mr.run_references(**models)


# ------------------------------------------------------------------------------------- the stored files
@pytest.mark.parametrize("name", experiments.CONTROLLERS)
def test_stored_reference_is_consistent(name):
    """The CSV is the one reference.json lists, covers the profile, obeys eq. (1), and tracks the step."""
    assert io.sha256_file(FOLDER / mr.FILES[name]) == META["sha256"][mr.FILES[name]], (
        f"{name}: tests/reference/{mr.FILES[name]} was changed after make_reference.py wrote it; "
        f"{REGENERATE}")
    ref = read_reference(name)
    assert list(ref.columns) == mr.COLUMNS
    np.testing.assert_array_equal(ref.t, np.arange(int(mr.PROFILE.duration)))
    np.testing.assert_array_equal(ref.r, [mr.PROFILE(t) for t in ref.t])
    # the stored digital inputs are eq. (1) of the stored analog ones (also proves the %.17g round trip)
    for ch in ("heat", "cool"):
        np.testing.assert_array_equal(modulate_exact(ref[f"u_{ch}"].to_numpy())[0], ref[f"ud_{ch}"],
                                      err_msg=f"{name}: ud_{ch} is not eq. (1) of u_{ch}")
    # a meaningful reference: the last minute within 0.5 K of the 56 degC step (three 0.1 K readings of
    # noise and quantisation, plus the NN-MPC's model error of a few tenths)
    last = ref[ref.t >= mr.PROFILE.duration - 60]
    assert abs(last.T_feed.mean() - 56.0) < 0.5, f"{name}: last minute's mean T_feed {last.T_feed.mean()}"


def test_modulate_exact_by_hand():
    # u = 0.3: S = 0.3, 0.6, 0.9, 1.2 against D_{k-1} = 0, 1, 1, 1 -> pulses 1, 0, 0, 1; margins S_k - D_{k-1}
    pulses, margins = modulate_exact(np.array([0.3, 0.3, 0.3, 0.3]))
    np.testing.assert_array_equal(pulses, [1, 0, 0, 1])
    np.testing.assert_allclose(margins, [0.3, -0.4, -0.1, 0.2], atol=1e-15)  # sums of 0.3 in binary
    # a zero input never pulses, the tiniest positive one does at once (e_{-1} = 0)
    assert modulate_exact(np.array([0.0, 0.0]))[0].tolist() == [0, 0]
    assert modulate_exact(np.array([1e-300]))[0].tolist() == [1]


# ------------------------------------------------------------------------------------------- comparison
def check_against_reference(name: str, ref: pd.DataFrame, new: pd.DataFrame, hint: str = "") -> str | None:
    """Compare a re-run with its reference (module docstring); raise AssertionError naming the controller,
    the column, the first time stamp that differs and the max difference.

    Returns None, or the note on a round-off flip of a digital input (the comparison ended there).
    """
    where = f"{name} vs tests/reference/{mr.FILES[name]}"
    hint = f"; {REGENERATE}{_versions_note()}{hint}"
    assert len(new) == len(ref), f"{where}: {len(new)} rows, the reference has {len(ref)}{hint}"
    t = ref.t.to_numpy()
    for c in ("t", "r"):
        bad = _first_bad(t, new[c].to_numpy(dtype=float), ref[c].to_numpy(), 0.0)
        assert bad is None, f"{where}: column {c} {_differs(bad)}){hint}"

    # rows up to (and including) the first digital difference: the plant has seen the same inputs until then
    ud_new, ud_ref = new[["ud_heat", "ud_cool"]].to_numpy(), ref[["ud_heat", "ud_cool"]].to_numpy()
    differs = np.any(ud_new != ud_ref, axis=1)
    k_flip = int(np.argmax(differs)) if differs.any() else None
    n = len(ref) if k_flip is None else k_flip + 1
    atol_u = 0.0 if name == "PI" else ATOL_U
    for c, tol in (("T_feed", 0.0), ("T_feed_true", ATOL_T_TRUE), ("u_heat", atol_u), ("u_cool", atol_u)):
        bad = _first_bad(t[:n], new[c].to_numpy(dtype=float)[:n], ref[c].to_numpy()[:n], tol)
        assert bad is None, f"{where}: column {c} {_differs(bad)}, tolerance {tol:g}){hint}"
    if k_flip is None:
        return None

    # a digital input differs at t[k_flip] although the analog inputs agree up to it
    ch = "heat" if ud_new[k_flip, 0] != ud_ref[k_flip, 0] else "cool"
    col = f"ud_{ch}"
    msg = f"{where}: column {col} differs first at t = {t[k_flip]:g} s"
    assert name != "PI", f"{msg} (the PI allows no difference){hint}"
    u_ref, u_new = ref[f"u_{ch}"].to_numpy(), new[f"u_{ch}"].to_numpy(dtype=float)
    # both digital sequences must be eq. (1) of their own analog inputs: else the modulator or loop changed
    for label, u, ud in (("reference", u_ref, ref[col]), ("re-run", u_new, new[col])):
        pulses = modulate_exact(u)[0]
        assert np.array_equal(pulses, ud.to_numpy()), (
            f"{msg}: the {label}'s {col} is not eq. (1) of its u_{ch} (first at t = "
            f"{t[np.argmax(pulses != ud.to_numpy())]:g} s): the modulator or the loop changed{hint}")
    margin = modulate_exact(u_ref)[1][k_flip]
    # a flip means the margin S_k - D_{k-1} changed sign (D_{k-1} is common), so |margin| <= |S'_k - S_k|;
    # the sums in exact arithmetic
    drift = abs(float(sum(map(Fraction, u_new[:n])) - sum(map(Fraction, u_ref[:n]))))
    assert abs(margin) <= drift, f"{msg}: |margin| {abs(margin):.3g} > analog drift {drift:.3g}{hint}"
    return (f"{msg}: a round-off flip at a modulator threshold (margin {margin:.3g}, analog inputs within "
            f"{ATOL_U:g}), not a regression; the rows after it were not compared. {REGENERATE}")


# ------------------------------------------------------------------------------------------- the re-runs
@pytest.mark.parametrize("name", experiments.CONTROLLERS)
def test_closed_loop_matches_reference(name, reruns):
    log = reruns[name]
    hint = f" (slowest solve of this run {log['solve_time'].max():.3f} s)" if "solve_time" in log else ""
    note = check_against_reference(name, read_reference(name), mr.reference_frame(log), hint)
    if note:
        warnings.warn(note + _versions_note(), stacklevel=1)


# ------------------------------------------------------------------------- the comparison itself can fail
def test_check_reports_an_analog_difference():
    ref = read_reference("NN-MPC")
    new = ref.copy()
    new.loc[new.t >= 150, "u_heat"] += 2 * ATOL_U  # above the tolerance from t = 150 s on
    with pytest.raises(AssertionError, match=r"NN-MPC vs .*closed_loop_nn_mpc\.csv: column u_heat differs "
                       r"first at t = 150 s \(max \|diff\| 2e-05, tolerance 1e-05\).*make_reference\.py"):
        check_against_reference("NN-MPC", ref, new)
    new = ref.copy()
    new.loc[new.t >= 150, "u_heat"] += 0.5 * ATOL_U  # within the tolerance (the digital inputs kept)
    assert check_against_reference("NN-MPC", ref, new) is None


def test_check_pi_is_exact():
    ref = read_reference("PI")
    new = ref.copy()
    new.loc[new.t == 200, "u_cool"] = np.nextafter(new.loc[new.t == 200, "u_cool"], 1.0)  # one ulp
    with pytest.raises(AssertionError, match=r"PI vs .*: column u_cool differs first at t = 200 s"):
        check_against_reference("PI", ref, new)
    new = ref.copy()
    new.loc[new.t == 77, "T_feed"] += 0.1  # one sensor step
    with pytest.raises(AssertionError, match=r"PI vs .*: column T_feed differs first at t = 77 s "
                       r"\(max \|diff\| 0\.1"):
        check_against_reference("PI", ref, new)


def test_check_digital_difference_without_analog_cause_fails():
    ref = read_reference(experiments.LINEAR_MLE)
    new = ref.copy()
    k = int(np.argmax((ref.ud_heat.to_numpy() == 1) & (ref.t.to_numpy() > 30)))  # a pulse after 30 s
    new.loc[k, "ud_heat"] = 0  # a lost heater pulse with unchanged analog input
    with pytest.raises(AssertionError, match=rf"Linear MPC, MLE noise model vs .*: column ud_heat differs "
                       rf"first at t = {k} s: the re-run's ud_heat is not eq\. \(1\)"):
        check_against_reference(experiments.LINEAR_MLE, ref, new)


def test_check_accepts_a_round_off_flip_at_a_threshold():
    # A synthetic threshold case built on the stored run: an interior-point "zero" (1e-9) as the first MPC
    # input (t = 1..6 s) fires a pulse at t = 1, since the modulator's error is 0 there (margin 1e-9). A
    # re-run whose solver returned an exact 0 instead (|difference| 1e-9 < ATOL_U) loses that pulse: a flip
    # at the threshold. (MPC.step snaps such inputs to 0, so the stored runs no longer contain one.)
    ref = read_reference("NN-MPC").copy()
    ref.loc[1:6, "u_cool"] = 1e-9
    ref["ud_cool"] = modulate_exact(ref.u_cool.to_numpy())[0]
    assert ref.loc[1, "ud_cool"] == 1
    new = ref.copy()
    new.loc[1:6, "u_cool"] = 0.0
    new["ud_cool"] = modulate_exact(new.u_cool.to_numpy())[0]
    note = check_against_reference("NN-MPC", ref, new)
    assert note is not None and "column ud_cool differs first at t = 1 s" in note and "round-off flip" in note
    # the same digital difference with an analog difference above the tolerance is a failure
    new.loc[1:6, "u_cool"] = 0.0
    new.loc[1, "u_heat"] += 2 * ATOL_U
    with pytest.raises(AssertionError, match=r"column u_heat differs first at t = 1 s"):
        check_against_reference("NN-MPC", ref, new)


def test_check_detects_a_changed_controller(models):
    # a real change, not a synthetic one: the linear MPC with an energy weight of 51 instead of 50 (eq. 14).
    # (While only the heater acts, the terminal equality fixes its total energy, so lambda barely matters
    # there: the first ticks agree within the tolerance, and the difference appears later.)
    name = experiments.LINEAR_MLE
    controller = experiments.make_controllers(**models, Kp=mr.KP, Ki=mr.KI, lam=51.0)[name]
    log = experiments.run(controller, mr.PROFILE, mr.PLANT_SEED, delay=mr.DELAY_S, budget_s=mr.BUDGET_S)
    with pytest.raises(AssertionError, match=rf"{name} vs .*: column u_\w+ differs first at t = \d+ s"):
        check_against_reference(name, read_reference(name), mr.reference_frame(log))
