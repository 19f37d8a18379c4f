"""Regenerate the stored closed-loop reference trajectories of ``tests/test_reference_trajectories.py``.

Usage (from any folder; takes about 30 s on one core)::

    .venv/bin/python tests/reference/make_reference.py

What it writes, all into ``tests/reference/`` (through :mod:`tcu_lib.io`, atomically):

``linear.json``, ``nnarx.json``
    The two small models the references use, built deterministically from a seeded PI data set of the
    simulated water unit (two 2400 s training experiments and one 1800 s validation experiment, with the
    gains and reference ranges of notebook 01, resampled to 6 s): the linear model of eq. (4) fitted by
    maximum likelihood (:func:`tcu_lib.models.linear.fit_mle`, Section III-B) and an NNARX of the paper's
    architecture (N = 8, 10 tanh neurons, eqs. 6-10) trained 600 seeded epochs
    (:func:`tcu_lib.models.nnarx.train`, Section III-D). They are rough but real models (the NNARX's free-run
    validation RMSE is about 1 K); they are test fixtures, not the study's models (those live in ``models/``).
``linear_deployed.json``
    The deployed linear model (:func:`tcu_lib.models.linear.deploy.deployed_linear_model` on the two training
    logs: the heat-loss term where the likelihood-ratio test asks for it, the ALS noise model): the model
    of the row "Linear MPC, deployed".
``nnarx_one_step.json``
    Notebook 03's comparison model (:func:`trap_model`: the study's data set, the one-step reading of eq. 13),
    whose OCP has local minima after steps up: the fixture of the NN-MPC's trap tests in ``test_mpc.py``.
``closed_loop_pi.csv``, ``closed_loop_linear_mpc.csv``, ``closed_loop_linear_mpc_als.csv``,
``closed_loop_nn_mpc.csv``
    A 5-minute closed loop of each controller (:func:`tcu_lib.study.experiments.run`: r = 50 degC, a step to
    56 degC at 120 s, plant seed :data:`PLANT_SEED`; MPCs with the fixed 1 s delay and the 3 s budget of the
    study). Columns :data:`COLUMNS`, one row per second, floats at ``%.17g`` (every double round-trips
    exactly, so the PI reference can be compared bit for bit). No wall times.
``reference.json``
    Library versions and platform the files were made with, the settings, each model's summary and the
    SHA-256 of every file above (the test checks them, so a model edited without regenerating the CSVs is
    caught).

When to run it: only when a change of the closed loop is *intended* (plant, modulator, PI, MPC, the models'
code or file format). Review the change (``git diff --stat tests/reference``; the CSVs are plain text) and
commit the regenerated files together with the code change.

The script refuses to write (``RuntimeError``) a reference whose run was not nominal: a fallback, solver
failure or budget overrun, or a solve slower than :data:`MAX_SOLVE_FRACTION` of the budget (then the run's
outcome could depend on the machine's speed through IPOPT's wall-time limit or the skipped second guess).
"""

from __future__ import annotations

import platform
import sys
import warnings
from pathlib import Path

import casadi
import numpy as np
import pandas as pd
import scipy
import torch

import tcu_lib
from tcu_lib import io, paths, settings
from tcu_lib.data import dataset, resample
from tcu_lib.loop.references import Steps
from tcu_lib.models.linear import LinearModel, fit_mle
from tcu_lib.models.linear.deploy import deployed_linear_model
from tcu_lib.models.nnarx import NNARX, TrainResult, train
from tcu_lib.study import experiments

#: Folder of the reference files.
FOLDER = paths.ROOT / "tests" / "reference"

# ---- identification data (notebook 01's gains and reference ranges, shorter experiments) -----------------
#: Master seed of the data set (references, plant noise and drift of each experiment).
DATA_SEED = 0
#: Training experiments and their length [s], validation length [s]: 2 x 400 + 300 rows at 6 s, enough for
#: the paper's 84 training and 32 validation subsequences of 133 rows.
N_TRAIN, TRAIN_S, VAL_S = 2, 2400, 1800
#: Reference levels [degC] and hold times [s] of the identification references (notebook 01's defaults).
T_LOW, T_HIGH, HOLD_MIN_S, HOLD_MAX_S = 30.0, 80.0, 120.0, 600.0
#: PI gains of notebook 01 [1/K], [1/(K step)]: the data collection and the PI reference use them.
KP, KI = 0.4, 0.002
#: NNARX training: epochs and seed (600 epochs take about 8 s; RMS tracking error of the NN-MPC over the
#: last 100 s of the reference loop: 0.31 K after 300 epochs, 0.22 K after 600).
EPOCHS, TRAIN_SEED = 600, 0

# ---- the reference closed loops -------------------------------------------------------------------------
#: 5 minutes: 2 min at 50 degC, then a 6 K step (within the NNARX's training range and the heater's reach
#: over the 3-minute horizon).
PROFILE = Steps((0.0, 120.0), (50.0, 56.0), 300.0)
#: Plant seed of the reference runs (noise, drift, calibration bias).
PLANT_SEED = 3
#: The study's MPC delay [s] and real-time budget [s] (tcu_lib.experiments).
DELAY_S, BUDGET_S = settings.MPC_DELAY_S, settings.BUDGET_S
#: A reference run is refused when a solve took more than this fraction of the budget (see the docstring).
MAX_SOLVE_FRACTION = 0.1
#: Columns of the reference CSVs (the logged signals; no wall times).
COLUMNS = ["t", "r", "T_feed", "u_heat", "u_cool", "ud_heat", "ud_cool", "T_feed_true"]
#: File of each controller's reference.
FILES = {"PI": "closed_loop_pi.csv", experiments.LINEAR_MLE: "closed_loop_linear_mpc.csv",
         experiments.LINEAR_ALS: "closed_loop_linear_mpc_als.csv", "NN-MPC": "closed_loop_nn_mpc.csv"}


def versions() -> dict[str, str]:
    """Versions of the libraries that determine the trajectories, and the platform."""
    return {"python": platform.python_version(), "numpy": np.__version__, "pandas": pd.__version__,
            "scipy": scipy.__version__, "casadi": casadi.__version__, "torch": torch.__version__,
            "tcu_lib": tcu_lib.__version__, "machine": platform.machine(), "system": platform.system()}


def build_models() -> tuple[LinearModel, LinearModel, NNARX, dict, TrainResult]:
    """The linear models and the NNARX of the references, from a seeded PI data set (deterministic).

    Returns the linear model, the deployed linear model, the NNARX, a JSON-ready summary (fit
    status, fit warnings, NNARX best epoch and RMSE) and the NNARX's training result (saved with its
    settings).
    """
    refs, val = dataset.identification_references(DATA_SEED, N_TRAIN, TRAIN_S, VAL_S, T_LOW, T_HIGH,
                                                  HOLD_MIN_S, HOLD_MAX_S)
    logs = dataset.collect("water", [*refs, val], dataset.experiment_seeds(DATA_SEED, N_TRAIN + 1),
                           Kp=KP, Ki=KI)
    train_data, val_data = [resample(d) for d in logs[:N_TRAIN]], resample(logs[N_TRAIN])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        linear = fit_mle(train_data)
    chosen = deployed_linear_model(linear, logs[:N_TRAIN])
    deployed, noise = chosen.model, chosen.noise
    result = train(None, train_data, val_data, max_epochs=EPOCHS, seed=TRAIN_SEED, progress=False,
                   input_bounds=(0.0, 1.0))
    nnarx = result.model
    best = result.best_epoch
    i_best = result.history["epoch"].index(best)
    summary = {
        "linear": {"a": linear.a, "b_h": linear.b_h, "b_c": linear.b_c, "R": linear.R,
                   "status": linear.fit_info["status"], "warnings": [str(w.message) for w in caught]},
        "linear_deployed": {"q1": noise.q1, "q2": noise.q2, "R": noise.R, "n_samples": noise.n_samples,
                            "structure": chosen.structure, "ell": deployed.ell, "T_loss": deployed.T_loss},
        "nnarx": {"best_epoch": int(best), "stopped": result.stopped,
                  # free-run validation RMSE [degC] = sqrt(scaled MSE) * y_scale
                  "val_free_run_rmse_degC": float(np.sqrt(result.history["val_free_run"][i_best])
                                                  * float(nnarx.y_scale[0]))},
    }
    return linear, deployed, nnarx, summary, result


def trap_model() -> TrainResult:
    """Notebook 03's comparison model: the paper's NNARX trained on the study's data set (``data/``, written
    by notebook 01) with the literal one-step reading of eq. (13), seed 0, 1500 epochs (about 11 s).

    Its response to small inputs is not monotonic, so the NN-MPC's OCP has local minima in which the input
    stays at zero after a step up: the fixture of ``tests/test_mpc.py``'s trap tests.
    """
    data = dataset.load_dataset(paths.DATA)
    tr = [resample(d) for d in data.train.values()]
    va = resample(next(iter(data.validation.values())))
    return train({"N": 8, "hidden": 10}, tr, va, loss_mode="one_step", max_epochs=1500, seed=0,
                 input_bounds=(0.0, 1.0), progress=False)


def run_references(linear: LinearModel, deployed: LinearModel, nnarx: NNARX) -> dict[str, pd.DataFrame]:
    """The full closed-loop logs of the controllers of Table 1 (fresh controllers, same plant seed)."""
    controllers = experiments.make_controllers(linear, nnarx, KP, KI, deployed=deployed)
    return {name: experiments.run(c, PROFILE, PLANT_SEED, delay=0 if name == "PI" else DELAY_S,
                                  budget_s=BUDGET_S)
            for name, c in controllers.items()}


def nominal_problems(log: pd.DataFrame) -> list[str]:
    """Why a run is not a fit reference: events other than the PI's saturation note, slow solves."""
    problems = []
    bad = log["fallback"].to_numpy() != 0  # any fallback code (tcu_lib.events.Fallback)
    if bad.any():
        k = int(np.argmax(bad))
        problems.append(f"fallback at t = {log.t.iloc[k]:g} s: {log.event.iloc[k]}")
    if "solve_time" in log:
        worst = float(log["solve_time"].max())
        if worst > MAX_SOLVE_FRACTION * BUDGET_S:
            problems.append(f"slowest solve {worst:.3f} s > {MAX_SOLVE_FRACTION} x budget {BUDGET_S} s")
    return problems


def reference_frame(log: pd.DataFrame) -> pd.DataFrame:
    """The stored columns of a closed-loop log (digital inputs as int)."""
    df = log[COLUMNS].copy()
    df[["ud_heat", "ud_cool"]] = df[["ud_heat", "ud_cool"]].astype(int)
    return df


def main() -> int:
    linear, deployed, nnarx, summary, result = build_models()
    logs = run_references(linear, deployed, nnarx)
    problems = {name: p for name, log in logs.items() if (p := nominal_problems(log))}
    if problems:
        raise RuntimeError(f"make_reference: the reference runs are not nominal, nothing written: {problems}")
    files = {"linear.json": linear.save(FOLDER / "linear.json"),
             "linear_deployed.json": deployed.save(FOLDER / "linear_deployed.json"),
             "nnarx.json": result.save(FOLDER / "nnarx.json"),
             "nnarx_one_step.json": trap_model().save(FOLDER / "nnarx_one_step.json")}
    for name, log in logs.items():
        files[FILES[name]] = io.write_csv(FOLDER / FILES[name], reference_frame(log), float_format="%.17g")
    meta = {
        "generated_by": "tests/reference/make_reference.py",
        "versions": versions(),
        "settings": {"data_seed": DATA_SEED, "n_train": N_TRAIN, "train_s": TRAIN_S, "val_s": VAL_S,
                     "T_low": T_LOW, "T_high": T_HIGH, "hold_min_s": HOLD_MIN_S, "hold_max_s": HOLD_MAX_S,
                     "Kp": KP, "Ki": KI, "epochs": EPOCHS, "train_seed": TRAIN_SEED,
                     "profile": {"times": list(PROFILE.times), "levels": list(PROFILE.levels),
                                 "duration": PROFILE.duration},
                     "plant_seed": PLANT_SEED, "delay_s": DELAY_S, "budget_s": BUDGET_S},
        "models": summary,
        "sha256": {name: io.sha256_file(p) for name, p in sorted(files.items())},
    }
    io.write_json(FOLDER / "reference.json", meta)
    for p in sorted(files.values()):
        print(f"wrote {Path(p).relative_to(paths.ROOT)}")
    print(f"wrote {(FOLDER / 'reference.json').relative_to(paths.ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
