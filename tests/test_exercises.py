"""The exercises that end every notebook: labelled, each with its outcome and solution, the outcome checked.

Each notebook's last cell holds its exercises, each opened by a label ``**Exercise N.k (title).**`` (N the
notebook's number), followed by the task, ``*What you should see:*`` (the outcome a student should find) and
a solution in a collapsed ``<details>`` block. A parameter change in the task is written as a backticked
``name=value`` (or ``a=1, b=2`` for one change of two parameters); :func:`exercises` reads the changes of
each exercise from its task, for the names the notebook declares as parameters.

Every exercise has a check here, registered by its label with :func:`outcome` (or, where the outcome is
checked elsewhere or read from the notebook's default run only, a reason in :data:`ELSEWHERE`). A check runs
the exercise's parameter changes in quick mode, each in a study folder of its own, and compares what the run
wrote (results files, the data set, the model files, or values of the notebook's variables that a cell
appended to the executed copy records, :data:`PROBES`) with the notebook's quick run without the change.
Runs are shared: two exercises with the same change read one run, and every check of a notebook reads one
baseline run.

The inputs of a run are those a student's run reads (`docs/running.md`): notebook 01 collects its own data;
notebooks 02-07 read the committed data set and models (copied into the run's folder, so nothing is written
over them). Quick mode shortens what a notebook computes (notebook 03 trains for 30 epochs, notebooks 05-07
run short profiles and few seeds); each outcome below is stated so that it holds at quick and at full size
(the full-size numbers behind them were measured with full runs when the exercises were written).
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import json
import pickle
import re
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import papermill as pm
import pytest

from tcu_lib import paths
from tcu_lib.pipeline import numbered_notebooks, run_notebook, study_folder

#: A backticked assignment list in an exercise: `lam=10` or `T_low=50, T_high=60`.
ASSIGNMENT = re.compile(r"`([A-Za-z_]\w*\s*=[^`]+)`")
#: The label that opens an exercise: **Exercise 5.1 (a title).**
LABEL = re.compile(r"^\*\*Exercise (\d+)\.(\d+)\b[^*]*\*\*", re.MULTILINE)
OUTCOME = "*What you should see:*"
SOLUTION_OPEN, SOLUTION_CLOSE = "<details><summary>Solution</summary>", "</details>"


@dataclasses.dataclass(frozen=True)
class Exercise:
    """One exercise of a notebook's last cell."""

    id: str  # "5.1"
    notebook: str  # "05_experiments.ipynb"
    task: str  # from the label to the outcome
    outcome: str  # what the student should see
    solution: str  # the collapsed solution
    changes: tuple[dict, ...]  # the parameter changes of the task, in order, without repeats


def exercises(nb: Path) -> list[Exercise]:
    """The exercises of a notebook's last cell, in order.

    Raises
    ------
    ValueError
        An exercise without its outcome or its solution block (names the notebook and the label).
    """
    text = "".join(json.loads(nb.read_text())["cells"][-1]["source"])
    declared = pm.inspect_notebook(str(nb))
    labels = list(LABEL.finditer(text))
    out = []
    for i, m in enumerate(labels):
        body = text[m.start(): labels[i + 1].start() if i + 1 < len(labels) else len(text)]
        ex_id = f"{int(m.group(1))}.{int(m.group(2))}"
        task, found, rest = body.partition(OUTCOME)
        outcome_text, opened, solution = rest.partition(SOLUTION_OPEN)
        if not found or not opened or SOLUTION_CLOSE not in solution:
            raise ValueError(f"{nb.name}, exercise {ex_id}: expected '{OUTCOME}' and a solution block "
                             f"'{SOLUTION_OPEN} ... {SOLUTION_CLOSE}' after the task")
        changes: list[dict] = []
        for found_text in ASSIGNMENT.findall(task):
            try:  # `a=1, b=2` reads as the keywords of a call; code such as `x = f(y)` is no change
                call = ast.parse(f"f({found_text})", mode="eval").body
            except SyntaxError:
                continue
            assert isinstance(call, ast.Call)
            if not call.keywords or any(kw.arg not in declared for kw in call.keywords):
                continue  # another notebook's parameter, or a keyword of a function call
            change = {kw.arg: ast.literal_eval(kw.value) for kw in call.keywords}
            if change not in changes:
                changes.append(change)
        solution = solution.split(SOLUTION_CLOSE)[0].strip()
        out.append(Exercise(ex_id, nb.name, task, outcome_text.strip(), solution, tuple(changes)))
    return out


NOTEBOOKS = {int(nb.name[:2]): nb for nb in numbered_notebooks()}
EXERCISES = {ex.id: ex for nb in NOTEBOOKS.values() for ex in exercises(nb)}


# ---- runs ----------------------------------------------------------------------------------------------

#: Values of a notebook's variables recorded after its last cell (name: expression), for outcomes that the
#: notebook shows but writes to no file.
PROBES: dict[int, dict[str, str]] = {
    1: {"character": "character", "grid": "grid"},
    2: {"pred": "pred", "val": "val", "rates": "rates", "b_c": "model.b_c", "rmse_free": "rmse_free"},
    3: {"compared": "pd.DataFrame(rows)", "by_step": "by_step", "nx": "model.nx",
        "summary": "result.summary"},
    4: {"plans": "{n: {'u': s.u_plan, 'y': s.y_plan} for n, s in plans.items()}", "feasible": "feasible",
        "stats": "stats", "T_target": "T_target", "reference_steps": "list(ref.times)",
        "timing": "{f: log[['t', 'u_heat', 'u_cool', 'iterations']] for f, log in timing.items()}"},
}

PROBE_CELL = '''\
import pickle as _pickle
_probe = {}
for _name, _expr in %r.items():
    try:
        _probe[_name] = eval(_expr)
    except Exception as _exc:  # recorded: the check that reads it says what is missing
        _probe[_name] = ("probe failed", repr(_exc))
with open(%r, "wb") as _f:
    _pickle.dump(_probe, _f)
'''


@dataclasses.dataclass
class Run:
    """One quick run of a notebook in its own study folder."""

    root: Path
    probe: dict

    def csv(self, name: str) -> pd.DataFrame:
        return pd.read_csv(self.root / "results" / name)

    def json(self, folder: str, name: str) -> dict:
        return json.loads((self.root / folder / name).read_text())

    def var(self, name: str):
        """The value the probe cell recorded for ``name`` (:data:`PROBES`)."""
        value = self.probe[name]
        if isinstance(value, tuple) and value and value[0] == "probe failed":
            raise AssertionError(f"{self.root.name}: the notebook has no value for {name!r}: {value[1]}")
        return value


class Runs:
    """Quick runs by notebook and parameter change, each done once (the checks share them)."""

    def __init__(self, folder: Path):
        self.folder, self.done = folder, {}

    def get(self, number: int, change: dict | None = None, inputs: Run | None = None) -> Run:
        """The quick run of notebook ``number`` with ``change``, on the committed study's inputs or on those
        of the run ``inputs`` (its data set and models)."""
        change = dict(change or {})
        key = (number, json.dumps(change, sort_keys=True), None if inputs is None else inputs.root.name)
        if key not in self.done:
            nb = NOTEBOOKS[number]
            slug = "-".join(f"{k}={v}" for k, v in sorted(change.items())) or "default"
            if inputs is not None:
                slug += f"-on-{inputs.root.name}"
            root = self.folder / f"{number:02d}-{re.sub(r'[^A-Za-z0-9=._-]', '_', slug)}"
            if number >= 2:  # the inputs a student's run reads: the committed study's, or the given run's
                source = paths.ROOT if inputs is None else inputs.root
                for name in ("data", "models"):
                    if (source / name).exists():
                        shutil.copytree(source / name, root / name)
                (root / "results").mkdir()
                shutil.copy(paths.RESULTS / "identification.json", root / "results")
            source = root / "notebook" / nb.name
            source.parent.mkdir(parents=True)
            cells = json.loads(nb.read_text())
            probe = PROBE_CELL % (PROBES.get(number, {}), str(root / "probe.pkl"))
            cells["cells"].append({"cell_type": "code", "execution_count": None, "id": "probe",
                                   "metadata": {}, "outputs": [], "source": probe})
            source.write_text(json.dumps(cells))
            with study_folder(root):
                run_notebook(source, root / "build" / nb.name, {"quick": True, **change})
            self.done[key] = Run(root, pickle.loads((root / "probe.pkl").read_bytes()))
        return self.done[key]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Runs:
    return Runs(tmp_path_factory.mktemp("exercises"))


# ---- the checks ----------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Check:
    exercise: str
    changes: tuple[dict, ...]
    check: Callable


CHECKS: dict[str, Check] = {}


def outcome(exercise: str, *changes: dict):
    """Register ``check(base, *runs)`` as the check of ``exercise``: ``base`` is the notebook's quick run
    without a change, ``runs`` one run per change (the exercise's changes, in its order)."""
    def register(check):
        CHECKS[exercise] = Check(exercise, tuple(changes), check)
        return check
    return register


#: Exercises whose outcome is checked by another test, or read from the notebook's default run alone.
ELSEWHERE: dict[str, str] = {}


def training_logs(run: Run) -> list[pd.DataFrame]:
    """The training experiments of a run's data set (1 s logs)."""
    manifest = run.json("data", "manifest.json")
    return [pd.read_csv(run.root / "data" / e["file"]) for e in manifest["experiments"]
            if e["role"] == "train"]


def training_data(run: Run) -> pd.DataFrame:
    return pd.concat(training_logs(run), ignore_index=True)


def holds(log: pd.DataFrame) -> pd.DataFrame:
    """The reference levels of one 1 s log: ``reached`` (the feed temperature came within 0.5 K of the level
    before the next step)."""
    r, T = log.r.to_numpy(), log.T_feed.to_numpy()
    starts = np.r_[0, np.flatnonzero(np.diff(r) != 0) + 1]
    ends = np.r_[starts[1:], len(r)]
    reached = [bool(np.any(np.abs(T[a:b] - r[a]) <= 0.5)) for a, b in zip(starts, ends, strict=True)]
    return pd.DataFrame({"level": r[starts], "reached": reached})


def character(run: Run) -> pd.DataFrame:
    return run.var("character").set_index("quantity")


# ---- notebook 01 ----------------------------------------------------------------------------------------

@outcome("1.1", {"variant": "oil"})
def check_oil_heats_faster_cools_slower_with_a_longer_delay(base, oil):
    water, oil = character(base), character(oil)
    for T in (40, 60, 80):
        heat = f"full-heat rate at {T} degC"
        assert 1.8 <= oil.simulated[heat] / water.simulated[heat] <= 2.1, heat
        cool = f"full-cool rate at {T} degC"
        assert abs(oil.simulated[cool]) < abs(water.simulated[cool]), cool
    assert (oil.simulated["transit feed sensor -> return sensor (pulse peaks)"]
            > water.simulated["transit feed sensor -> return sensor (pulse peaks)"])
    assert oil.analytic["transit once around the loop"] > water.analytic["transit once around the loop"]


@outcome("1.2", {"hold_max_s": 120})
def check_short_holds_reach_fewer_levels(base, short):
    reached = [pd.concat([holds(log) for log in training_logs(r)]).reached.mean() for r in (base, short)]
    assert reached[1] < reached[0]
    within = [float(np.mean(np.abs(d.T_feed - d.r) <= 0.5)) for d in map(training_data, (base, short))]
    assert within[1] < 0.7 * within[0], within


@outcome("1.3")
def check_the_gain_table(base):
    grid = base.var("grid")
    at_kp = grid[grid.Kp == 0.4].sort_values("Ki")
    assert len(at_kp) >= 2 and np.all(np.diff(at_kp["overshoot [K]"]) > 0)
    at_ki = grid[(grid.Ki == 0.002) & (grid.Kp >= 0.25)].sort_values("Kp")
    assert len(at_ki) >= 2 and np.all(np.diff(at_ki["input variation"]) > 0)
    iae = grid[grid.Kp >= 0.25]["IAE [K s]"]
    assert iae.max() < 1.05 * iae.min()
    assert ((grid.Kp == 0.4) & (grid.Ki == 0.002)).any()  # the defaults are in the grid


@outcome("1.4", {"T_low": 50, "T_high": 60})
def check_a_narrow_range_narrows_the_data(base, narrow):
    n, b = training_data(narrow), training_data(base)
    assert n.r.between(50, 60).all()
    assert n.T_feed.between(49, 61).all(), (n.T_feed.min(), n.T_feed.max())
    assert np.ptp(b.T_feed) > 2 * np.ptp(n.T_feed)


# ---- notebook 02 ----------------------------------------------------------------------------------------

def linear(run: Run, deployed: bool = False):
    from tcu_lib.models.linear import LinearModel
    return LinearModel.load(run.root / "models" / ("linear_deployed.json" if deployed else "linear.json"))


def filters(run: Run) -> dict:
    return run.json("results", "identification.json")["filters"]


@outcome("2.1", {"burn_in": 1}, {"burn_in": 50})
def check_the_burn_in_moves_the_standard_errors_not_the_estimates(base, one, fifty):
    fits = {burn: linear(r).fit_info for burn, r in ((10, base), (1, one), (50, fifty))}
    for burn, info in fits.items():
        assert info["n_samples"] == info["n_rows"] - info["n_experiments"] * burn
    se = {burn: info["std_errors"] for burn, info in fits.items()}
    models = {burn: linear(r) for burn, r in ((10, base), (1, one), (50, fifty))}
    for p in ("a", "b_h", "b_c"):
        assert se[1][p] < se[10][p] < se[50][p], p
        for burn in (1, 50):
            assert abs(getattr(models[burn], p) - getattr(models[10], p)) < se[10][p], (p, burn)


@outcome("2.2")
def check_one_experiment_doubles_the_standard_errors(base):
    from tcu_lib import events
    from tcu_lib.data import dataset, resample
    from tcu_lib.models.linear import fit_mle
    data = dataset.load_dataset(base.root / "data")
    train = [resample(df, period_s=6.0) for df in data.train.values()]
    assert len(train) == 4  # the committed data set: a quarter of the data in one experiment
    with events.as_notes():
        one = fit_mle(train[:1], burn_in=10, dt=6.0)
    full = linear(base).fit_info["std_errors"]
    for p in ("a", "b_h", "b_c"):
        assert 1.5 <= one.fit_info["std_errors"][p] / full[p] <= 2.5, p


@outcome("2.3")
def check_the_free_run_error_moves_while_cooling(base):
    pred, val = base.var("pred"), base.var("val")
    step = np.diff((pred.T_feed - pred.y_open_loop).to_numpy())
    T, cool = val.T_feed.to_numpy()[:-1], val.u_cool.to_numpy()[:-1] > 0.5
    heat = val.u_heat.to_numpy()[:-1] > 0.5
    low, high, heating = (float(np.mean(step[s])) for s in (cool & (T < 45), cool & (T > 60), heat))
    assert low > 0 > high
    assert abs(heating) < 0.25 * min(low, -high)
    rates = base.var("rates").sort_values("T [degC]")
    cool_rates = rates["plant cool [K/step]"].to_numpy()
    assert np.all(np.diff(cool_rates) < 0)  # faster cooling at higher temperatures
    assert cool_rates[-1] < base.var("b_c") < cool_rates[0]  # the model's constant gain in between


@outcome("2.4")
def check_the_long_circuit_slows_the_lag_and_stays_coloured(base, runs):
    from tcu_lib.data import dataset, resample
    from tcu_lib.study import diagnostics
    short = runs.get(2, inputs=runs.get(1))  # the water unit's quick data set, for a comparison at one size
    long = runs.get(2, inputs=runs.get(1, {"variant": "long_circuit"}))
    water, longer = linear(short), linear(long)
    assert longer.a < 0.8 * water.a and 0.4 < longer.b_h / water.b_h < 0.65
    for run, model in ((short, water), (long, longer)):
        data = dataset.load_dataset(run.root / "data")
        val = resample(next(iter(data.validation.values())), period_s=6.0)
        inn = model.innovations(val, burn_in=model.burn_in)[0]
        eps = (inn.e / np.sqrt(inn.S))[inn.counted]
        rho = diagnostics.autocorrelation(eps, 5)
        assert diagnostics.ljung_box(eps, 15)[1] < 0.05  # not white, for either unit
        if model is water:
            assert np.all(rho[1:6] > 0)
        else:
            assert np.any(rho[1:6] < 0)
    assert long.var("rmse_free") > short.var("rmse_free")


@outcome("2.5", {"settle_s": 60})
def check_a_short_settle_time_books_the_ramp_ends_as_noise(base, short):
    b, s = filters(base)["ALS (deployed)"], filters(short)["ALS (deployed)"]
    assert s["q1"] > 2 * b["q1"] and s["R"] > b["R"] and s["K1"] > b["K1"]


@outcome("2.6")
def check_the_uncentred_noise_model(base):
    from tcu_lib import events
    from tcu_lib.data import dataset
    from tcu_lib.models.linear import als
    data = dataset.load_dataset(base.root / "data")
    model = linear(base)
    with events.as_notes():
        centred, c_fit = als.deployed_noise_model(model, list(data.train.values()))
        raw, r_fit = als.deployed_noise_model(model, list(data.train.values()), center=False)
    assert r_fit.q1 > 2 * c_fit.q1
    assert als.steady_kalman_gain(raw, raw.Q, raw.R)[0, 0] > als.steady_kalman_gain(centred, centred.Q,
                                                                                        centred.R)[0, 0]
    tail_raw, tail_centred = r_fit.autocovariance[1:], c_fit.autocovariance[1:]
    assert np.all(tail_raw > 0) and np.any(tail_centred < 0)
    assert tail_raw.mean() > 5 * abs(tail_centred.mean())


@outcome("2.7", {"loss_term": "loss"})
def check_the_loss_term(base, loss):
    assert loss.var("rmse_free") < base.var("rmse_free")
    assert filters(loss)["maximum likelihood"]["K1"] < filters(base)["maximum likelihood"]["K1"]
    model = linear(loss)
    assert model.T_loss is not None and model.ell > 0
    idle = loss.json("results", "identification.json")["unit"]["idle_T"]
    ambient = training_data(loss).T_amb.mean()
    assert model.T_loss > idle > ambient + 15


@outcome("2.8", {"deployed_structure": "paper"})
def check_the_deployed_model_on_the_papers_dynamics(base, paper, runs):
    deployed = linear(paper, deployed=True)
    assert deployed.T_loss is None and linear(base, deployed=True).T_loss is not None
    # what each change buys in notebook 05's hold: the MLE filter's ratio, the ALS filter on the paper's
    # dynamics (section 6's sweep at the ALS ratio), the ALS filter on the deployed dynamics
    nb05 = runs.get(5)
    sweep, hold = nb05.csv("noise_sweep.csv"), nb05.csv("hold.csv").set_index("controller")
    ratio = filters(paper)["ALS (deployed)"]["q1/R"]
    nearest = sweep.loc[(np.log(sweep["q1/R"]) - np.log(ratio)).abs().groupby(sweep.dynamics).idxmin()]
    on_paper = nearest[nearest.dynamics.str.startswith("eq. (4) as in the paper")].ratio.item()
    with_loss = nearest[nearest.dynamics.str.startswith("with the heat-loss term")].ratio.item()
    assert hold.ratio["Linear MPC, MLE noise model"] > on_paper > with_loss
    assert abs(with_loss - 1) < 0.2


# ---- notebook 03 ----------------------------------------------------------------------------------------
# Quick mode trains 30 epochs: these check what such a run shows; the full-size errors of the outcomes were
# measured with 1500 epochs (the module docstring).

def nnarx(run: Run):
    from tcu_lib.models.nnarx import NNARX
    return NNARX.load(run.root / "models" / "nnarx.json")


@outcome("3.1", {"loss_mode": "one_step", "compare_losses": False})
def check_one_step_training_wins_the_first_step(base, one_step):
    assert len(one_step.var("compared")) == 1  # compare_losses=False: one model in section 2
    step1 = {r.root.name: r.var("by_step").set_index("step")["NNARX [K]"][1] for r in (base, one_step)}
    assert step1[one_step.root.name] < step1[base.root.name], step1
    assert one_step.var("summary")["val_one_step"] < base.var("summary")["val_one_step"]
    assert one_step.json("models", "nnarx.json")["training"]["loss_mode"] == "one_step"


@outcome("3.2", {"N": 2}, {"N": 16})
def check_the_state_has_three_n_entries(base, two, sixteen):
    for run, n in ((base, 8), (two, 2), (sixteen, 16)):
        assert run.var("nx") == 3 * n and nnarx(run).N == n


@outcome("3.3", {"hidden": 3})
def check_the_small_network_is_saved_with_three_neurons(base, small):
    assert nnarx(small).hidden == 3 and nnarx(base).hidden == 10
    assert len(small.var("by_step")) == len(base.var("by_step"))  # section 4 ran through


@outcome("3.4")
def check_the_stability_regularizer_enforces_the_condition(base):
    from tcu_lib.data import dataset, resample
    from tcu_lib.models.nnarx import train
    data = dataset.load_dataset(base.root / "data")
    train6 = [resample(df, period_s=6.0) for df in data.train.values()]
    val6 = resample(next(iter(data.validation.values())), period_s=6.0)
    common = dict(n_train=84, n_val=32, seq_len=133, max_epochs=30, tol=1e-4, lr=0.003, seed=0,
                  input_bounds=(0.0, 1.0), progress=False)  # the notebook's settings in quick mode
    stable = train({"N": 8, "hidden": 10, "dt": 6.0}, train6, val6, loss_mode="free_run",
                   stability_regularizer={"omega_plus": 0.1}, **common).model
    assert stable.stability_residual() < 0 < nnarx(base).stability_residual()


# ---- notebook 04 ----------------------------------------------------------------------------------------

def feasible_steps(run: Run) -> pd.Series:
    f = run.var("feasible")
    return f.set_index(["model", "from [degC]", "direction"])["largest feasible step [K]"]


@outcome("4.1", {"horizon": 15})
def check_a_shorter_horizon_more_than_halves_the_feasible_step(base, short):
    ratio = feasible_steps(short) / feasible_steps(base)
    linear_ratio, nn_ratio = ratio.loc["Linear MPC"], ratio.loc["NN-MPC"]
    assert linear_ratio.between(0.4, 0.5).all(), linear_ratio
    assert (nn_ratio < 0.4).all(), nn_ratio
    assert feasible_steps(short).loc["Linear MPC"].groupby("direction").nunique().eq(1).all()  # any start


@outcome("4.2", {"lam": 0})
def check_without_an_energy_weight_heater_and_cooler_fight(base, free):
    for name, plan in base.var("plans").items():
        assert plan["u"][:, 1].max() < 1e-3, name  # lambda = 50: the cooler stays off
    for name, plan in free.var("plans").items():
        both = (plan["u"][:, 0] > 0.05) & (plan["u"][:, 1] > 0.05)
        assert both.sum() >= 3 and both[-1], name
    overshoot = {r.root.name: r.var("plans")["NN-MPC"]["y"].max() - r.var("T_target") for r in (base, free)}
    assert overshoot[free.root.name] > overshoot[base.root.name] + 0.1, overshoot


@outcome("4.3")
def check_the_nnarx_equilibrium_departs_at_the_top_of_the_range(base):
    from tcu_lib import control
    from tcu_lib.data import dataset
    from tcu_lib.plant import steady_duty
    from tcu_lib.study import upstream
    data = dataset.load_dataset(base.root / "data")
    unit = dataset.plant_params(data.manifest)
    solver = control.EquilibriumSolver(upstream.load_nnarx(base.root / "models", data), lam=50.0)
    refs = np.arange(32.0, 79.0, 2.0)  # the full-size grid of section 1
    dev = []  # NNARX equilibrium minus the plant's steady duty, as heating - cooling
    for r in refs:
        u, duty = solver.solve(float(r)).u, steady_duty(unit, float(r))
        dev.append((u[0] - u[1]) - (duty["heat"] - duty["cool"]))
    dev = np.array(dev)
    assert np.argmax(np.abs(dev)) == len(refs) - 1 and 0.02 < dev[-1] < 0.04
    assert np.max(np.abs(dev[refs <= 74])) < 0.01
    assert (training_data(base).T_feed > 75).mean() < 0.01


@outcome("4.4")
def check_the_slowest_solves_follow_the_reference_steps(base):
    log = base.var("timing")["lifted"].dropna(subset=["iterations"])
    typical = log.iterations.median()
    for t_step in base.var("reference_steps")[1:]:
        first = log[log.t >= t_step].iloc[0]
        assert first.iterations > typical, (t_step, first.iterations, typical)


@outcome("4.5", {"solver": "compiled"})
def check_the_compiled_solver_is_faster_and_agrees(base, compiled):
    speed_up = base.var("stats").median_solve_ms["lifted"] / compiled.var("stats").median_solve_ms["lifted"]
    assert speed_up > 5, speed_up
    a, b = (r.var("timing")["lifted"][["u_heat", "u_cool"]].to_numpy() for r in (base, compiled))
    assert a.shape == b.shape and np.max(np.abs(a - b)) < 1e-4


# ---- notebook 05 ----------------------------------------------------------------------------------------

def table1(run: Run, lam: float) -> pd.DataFrame:
    t = run.csv("table1.csv").set_index("controller")
    return t.assign(use=t.energy / lam)


@outcome("5.1", {"lam": 10}, {"lam": 200})
def check_the_energy_weight_trades_tracking_for_energy(base, low, high):
    tables = {lam: table1(r, lam) for lam, r in ((10, low), (50, base), (200, high))}
    lo, hi = tables[10], tables[200]
    assert hi.use["NN-MPC"] < lo.use["NN-MPC"] and hi.tracking["NN-MPC"] > lo.tracking["NN-MPC"]
    assert hi.use["Linear MPC, deployed"] < lo.use["Linear MPC, deployed"]
    assert abs(hi.tracking["Linear MPC, deployed"] / lo.tracking["Linear MPC, deployed"] - 1) < 0.1
    for t in tables.values():  # the PI knows no lambda
        assert t.tracking["PI"] == lo.tracking["PI"] and np.isclose(t.use["PI"], lo.use["PI"], rtol=1e-9)


@outcome("5.2", {"horizon": 15})
def check_a_short_horizon_relaxes_the_nn_mpc_not_the_linear_ones_in_quick_mode(base, short):
    solver = short.csv("solver_stats.csv").set_index("controller")
    assert solver.relaxed["NN-MPC"] > 0 and solver.relaxed["NN-MPC, offset-free"] > 0
    linear_rows = [c for c in solver.index if c.startswith("Linear MPC")]
    assert (solver.relaxed[linear_rows] == 0).all()  # the quick profile's steps up are 8 K at most
    assert (base.csv("solver_stats.csv").relaxed == 0).all()
    b, s = table1(base, 50), table1(short, 50)
    assert s.tracking["NN-MPC"] < b.tracking["NN-MPC"] and s.energy["NN-MPC"] > b.energy["NN-MPC"]


@outcome("5.3")
def check_the_long_circuit(base):
    from tcu_lib.plant import LONG_CIRCUIT, loop_transit_time
    assert 40.0 < loop_transit_time(LONG_CIRCUIT) <= 8 * 6.0  # about the NNARX's window of N = 8 samples
    # the full-size verdict map of the committed study (notebook 07, make paper)
    vmap = pd.read_csv(paths.RESULTS / "verdict_map.csv").set_index(["row", "steps"])
    row = vmap.loc["plant: long circuit"]
    assert (row.verdict_holm[[s for s in row.index if not s.startswith("4-5")]] == "dearer").all()


@outcome("5.4", {"lam": 10}, {"lam": 200})
def check_lambda_does_not_repair_the_mle_filter_and_costs_the_deployed_mpc_an_offset(base, low, high):
    from tcu_lib.models.linear import LinearModel
    holds_ = {lam: r.csv("hold.csv").set_index("controller")
              for lam, r in ((10, low), (50, base), (200, high))}
    deployed = LinearModel.load(base.root / "models" / "linear_deployed.json")
    offsets = {}
    for lam, h in holds_.items():
        assert h.ratio["Linear MPC, MLE noise model"] > 3, lam
        assert abs(h.offset["Linear MPC, deployed, offset-free"]) < 0.1, lam
        offsets[lam] = h.offset["Linear MPC, deployed"]
    assert 0 > offsets[10] > offsets[50] > offsets[200]
    for lam in (10, 50):  # the optimum of eq. (15) with the heat-loss term, while the unit heats
        assert np.isclose(offsets[lam], -lam * deployed.ell / (2 * deployed.b_h), rtol=0.3), lam
    sweep = base.csv("noise_sweep.csv")
    paper = sweep[sweep.dynamics.str.startswith("eq. (4) as in the paper")].sort_values("q1/R").ratio
    assert np.all(np.diff(paper) > 0) and paper.iloc[-1] > 3
    with_loss = sweep[sweep.dynamics.str.startswith("with the heat-loss term")].ratio
    assert with_loss.between(0.8, 1.2).all()


@outcome("5.5", {"hold_T": 70})
def check_the_need_to_hold_grows_with_temperature(base, hot):
    at45 = base.csv("holds.csv").query("T == 45").set_index("controller")
    at55, at70 = base.csv("hold.csv").set_index("controller"), hot.csv("hold.csv").set_index("controller")
    assert at45.need.iloc[0] < 0.1 * at55.need.iloc[0] and at70.need.iloc[0] > 2 * at55.need.iloc[0]
    others = [c for c in at70.index if c != "Linear MPC, MLE noise model"]
    assert at70.ratio[others].between(0.9, 1.1).all(), at70.ratio
    assert at70.ratio["Linear MPC, MLE noise model"] > 3
    assert at45.ratio["PI"] > 5 and (at45.ratio[["Linear MPC, deployed", "NN-MPC"]] < 0.5).all()


# ---- notebook 06 ----------------------------------------------------------------------------------------

def committed_faults() -> pd.DataFrame:
    """The full-size fault table of the committed study (notebook 06, make paper)."""
    return pd.read_csv(paths.RESULTS / "faults.csv").set_index(["fault", "controller"])


def fault_runs():
    """What notebook 06 builds on the committed models: the unit, the deployed model, the controllers."""
    from tcu_lib.data import dataset
    from tcu_lib.study import experiments as ex
    from tcu_lib.study import upstream
    data = dataset.load_dataset(paths.DATA)
    unit = dataset.plant_params(data.manifest)
    linear_ = upstream.load_linear(paths.MODELS, data)
    deployed = upstream.load_linear(paths.MODELS, data, deployed=True)
    factories = ex.controller_factories(linear_, upstream.load_nnarx(paths.MODELS, data), data.manifest["Kp"],
                                        data.manifest["Ki"], deployed=deployed, cooler=unit.cooler)
    return unit, deployed, factories


@outcome("6.1", {"fault_end_s": 900})
def check_the_pi_drifts_while_blind_the_nn_mpc_does_not(base, long):
    for run in (base, long):
        t = run.csv("faults.csv").query("fault == 'sensor_dropout'").set_index("controller")
        mpcs = [c for c in t.index if c != "PI"]
        assert t.tracking_during["PI"] > 4 * t.tracking_during[mpcs].max()
        assert t.tracking_during["NN-MPC"] - t.tracking_during_nofault["NN-MPC"] < 0.5
        assert (t.tracking_after < 1.2 * t.tracking_after_nofault).all()


@outcome("6.2")
def check_warmer_cooling_water_leaves_the_nn_mpc_an_offset(base):
    t = committed_faults().loc["cooling_water_step"]
    rise = t.tracking_during - t.tracking_during_nofault
    assert rise.idxmax() == "NN-MPC"
    assert ((t.tracking_after / t.tracking_after_nofault - 1).abs() < 0.1).all()
    from tcu_lib.loop.faults import Fault
    from tcu_lib.study import experiments as ex
    from tcu_lib.study import robustness
    unit, deployed, factories = fault_runs()
    profile = robustness.scenario_profile(120, 420, step_K=-6.0)
    offset = {}
    for name, make in factories.items():
        log = ex.run(make(), profile, 11, variant=unit, monitor=ex.make_monitor(deployed),
                     faults=[Fault("cooling_water_step", 120, 420, value=20.0)])
        end = log[(log.t >= 360) & (log.t < 420)]
        offset[name] = float((end.T_feed - end.r).mean())
    assert offset["NN-MPC"] > 1.0 and abs(offset["PI"]) < 0.1
    assert all(abs(offset["PI"]) < offset[c] < offset["NN-MPC"] for c in offset if c.startswith("Linear MPC"))


@outcome("6.3")
def check_a_stuck_valve_leaves_the_interlock_idle(base):
    t = committed_faults().loc["valve_stuck_closed"]
    assert (t.max_T_true < 51.5).all() and (t.T_max == 90).all()
    assert (t.tracking_during > 10 * t.tracking_during_nofault).all()
    assert (t.detected_after_s <= 210).all()
    from tcu_lib.loop.faults import Fault
    from tcu_lib.study import experiments as ex
    from tcu_lib.study import robustness
    unit, deployed, factories = fault_runs()
    log = ex.run(factories["PI"](), robustness.scenario_profile(120, 420, step_K=-6.0), 11, variant=unit,
                 faults=[Fault("valve_stuck_closed", 120, 420)], monitor=ex.make_monitor(deployed))
    assert log.event.astype(str).str.contains("controller skipped, safe input").any()
    assert (log.interlock == 0).all()


@outcome("6.4")
def check_a_tighter_model_check(base):
    t = committed_faults()
    for kind in ("heater_degraded", "cooling_water_step"):
        assert (t.loc[kind].detected_by.fillna("") == "").all(), kind
    from tcu_lib.loop.monitor import MonitorLimits
    from tcu_lib.study import experiments as ex
    from tcu_lib.study import robustness
    unit, deployed, factories = fault_runs()
    tight = robustness.fault_study(factories, ("heater_degraded", "cooling_water_step"), seed=11,
                                   monitor=ex.make_monitor(deployed, MonitorLimits(cusum_limit_K=3.0)),
                                   variant=unit).set_index(["fault", "controller"])
    heater = tight.loc["heater_degraded"]
    linear_rows = [c for c in heater.index if c.startswith("Linear MPC")]
    assert (heater.detected_by[linear_rows] == "model").all()
    assert heater.detected_after_s[linear_rows].between(180, 300).all()
    assert (heater.detected_by[["PI", "NN-MPC"]].fillna("") == "").all()
    assert (tight.loc["cooling_water_step"].detected_by.fillna("") == "").all()
    peak = json.loads((paths.RESULTS / "experiments_meta.json").read_text())["monitor"]["peak_cusum_K"]
    assert peak > 3.0  # notebook 05's fault-free runs at full size: false alarms at a limit of 3 K


@outcome("6.5")
def check_what_noticed_the_stuck_valve(base):
    t = committed_faults().loc["valve_stuck_closed"]
    for by in t.detected_by:
        assert set(by.split(",")) <= {"return_stuck", "model", "feed_stuck"} and by, by
    assert (t.detected_after_s <= 210).all()


# ---- notebook 07 ----------------------------------------------------------------------------------------

def cells(run: Run) -> pd.DataFrame:
    return run.csv("verdict_map.csv").set_index(["row", "steps"])


def decided(column: pd.Series) -> int:
    return int((column != "undecided").sum())


@outcome("7.1", {"reference_seeds": 0})
def check_more_seeds_decide_more_cells_and_the_reference_grid(base, without):
    changes = pd.read_csv(paths.RESULTS / "verdict_changes.csv")  # the full-size study
    counts = [decided(changes[c]) for c in ("interval, old seeds", "cell", "reference cell")]
    assert counts[0] < counts[1] < counts[2], counts
    assert "reference cell" in base.csv("verdict_changes.csv") and "reference cell" not in \
        without.csv("verdict_changes.csv")
    b, w = cells(base), cells(without)
    fixed = [(r, s) for r, s in b.index if "paper's ratio" not in s]
    pd.testing.assert_frame_equal(b.loc[fixed, ["total - PI", "ci_low", "ci_high"]],
                                  w.loc[fixed, ["total - PI", "ci_low", "ci_high"]])
    ratio = [s for s in set(b.index.get_level_values("steps")) if "paper's ratio" in s]
    assert ratio and not set(ratio) & set(w.index.get_level_values("steps"))


@outcome("7.2", {"interval": "percentile"})
def check_the_percentile_interval_is_narrower_and_less_often_right(base, percentile):
    b, p = cells(base), cells(percentile)
    assert (p.ci_low >= b.ci_low).all() and (p.ci_high <= b.ci_high).all()
    assert p.significant.sum() > b.significant.sum()
    changes = pd.read_csv(paths.RESULTS / "verdict_changes.csv")  # four seeds of the full-size study
    old, study = changes[changes.old != "undecided"], changes[changes["interval, old seeds"] != "undecided"]
    assert len(old) >= 1.5 * len(study)
    agree = [float(np.mean(d[col] == d["reference holm"])) for d, col in ((old, "old"),
                                                                          (study, "interval, old seeds"))]
    assert agree[0] < agree[1]


@outcome("7.3", {"confidence": 0.8}, {"confidence": 0.99})
def check_the_intervals_are_nested_in_the_confidence_level(base, low, high):
    maps = [cells(r) for r in (low, base, high)]
    for inner, outer in zip(maps, maps[1:], strict=False):
        assert (inner.ci_low >= outer.ci_low).all() and (inner.ci_high <= outer.ci_high).all()
        assert not (outer.significant & ~inner.significant).any()
        pd.testing.assert_series_equal(inner["total - PI"], outer["total - PI"])
        pd.testing.assert_series_equal(inner.p_value, outer.p_value)
    assert maps[0].significant.sum() > maps[1].significant.sum() >= maps[2].significant.sum()


@outcome("7.4")
def check_the_delay_raises_the_nn_mpcs_tracking(base):
    quick = base.csv("delay.csv")
    assert (quick[quick.delay == "0 s"]["tracking - 1 s"] < 0).all()
    full = pd.read_csv(paths.RESULTS / "delay.csv")  # the full-size study
    zero, three = full[full.delay == "0 s"], full[full.delay == "3 s"]
    assert len(zero) == len(three) == 3
    assert (zero["tracking - 1 s"] < 0).all() and (three["tracking - 1 s"] > 0).all()
    assert zero["tracking significant_holm"].all() and three["tracking significant_holm"].all()


@outcome("7.6", {"nn_solver": "ipopt", "linear_solver": "ipopt"})
def check_the_default_solvers_move_cells_by_less_than_their_intervals(base, ipopt):
    b, i = cells(base), cells(ipopt)
    assert ((i["total - PI"] - b["total - PI"]).abs() < b.ci_high - b.ci_low).all()
    t_b, t_i = (r.csv("sensitivity_table1.csv").set_index("controller") for r in (base, ipopt))
    mpcs = [c for c in t_b.index if c != "PI"]
    width = t_b["total ci_high"] - t_b["total ci_low"]
    assert ((t_i["total mean"] - t_b["total mean"]).abs()[mpcs] < width[mpcs]).all()


@outcome("7.7", {"linear_solver": "compiled"})
def check_the_compiled_qp_changes_the_linear_rows_by_little(base, compiled):
    t_b, t_c = (r.csv("sensitivity_table1.csv").set_index("controller") for r in (base, compiled))
    linear_rows = [c for c in t_b.index if c.startswith("Linear MPC")]
    move = (t_c["total mean"] - t_b["total mean"]).abs()[linear_rows]
    assert (move < 0.01 * (t_b["total ci_high"] - t_b["total ci_low"])[linear_rows]).all(), move
    pd.testing.assert_frame_equal(cells(base), cells(compiled))


ELSEWHERE["7.5"] = ("the tables do not depend on the workers: tests/test_sweep.py::test_one_and_two_workers_"
                    "give_identical_tables_and_logs; a cluster of your own is not part of make test")


# ---- the tests ------------------------------------------------------------------------------------------

def test_every_exercise_is_labelled_with_an_outcome_and_a_solution():
    for number, nb in NOTEBOOKS.items():
        found = [ex for ex in EXERCISES.values() if ex.notebook == nb.name]
        assert [ex.id for ex in found] == [f"{number}.{k}" for k in range(1, len(found) + 1)], nb.name
        assert len(found) >= 3, f"{nb.name}: expected at least three exercises"
        for ex in found:
            assert len(ex.outcome) > 40 and len(ex.solution) > 80, f"{ex.id}: empty outcome or solution"


def test_every_exercise_has_its_check():
    assert set(CHECKS) | set(ELSEWHERE) == set(EXERCISES), "an exercise without a check, or a stale check"
    assert not set(CHECKS) & set(ELSEWHERE)
    for ex_id, check in CHECKS.items():
        assert list(check.changes) == list(EXERCISES[ex_id].changes), \
            f"exercise {ex_id}: the check runs {check.changes}, the task asks for {EXERCISES[ex_id].changes}"


def test_every_notebook_has_an_exercise_that_changes_a_parameter():
    assert {ex.notebook for ex in EXERCISES.values() if ex.changes} == {nb.name for nb in NOTEBOOKS.values()}


def test_the_parser_reads_labels_outcomes_solutions_and_changes(tmp_path):
    nb = tmp_path / "x.ipynb"
    text = ("## Exercises\n\n**Exercise 9.1 (one).** Set `a=2, b=\"y\"`, then `a=2, b=\"y\"` again, `c=3` "
            "(another notebook's), `x = f(a=1)` and `print(a)`.\n\n*What you should see:* a rises.\n\n"
            "<details><summary>Solution</summary>\n\nBecause `a=5` (in a solution: not a change).\n\n"
            "</details>\n\n**Exercise 9.2 (two).** Read it.\n\n*What you should see:* nothing new.\n\n"
            "<details><summary>Solution</summary>\n\nSee above.\n\n</details>\n")
    cells = [{"cell_type": "code", "id": "0", "metadata": {"tags": ["parameters"]}, "outputs": [],
              "execution_count": None, "source": ["a: int = 1  # one\n", "b: str = \"x\"  # two\n"]},
             {"cell_type": "markdown", "id": "1", "metadata": {}, "source": [text]}]
    kernel = {"name": "python3", "display_name": "Python 3", "language": "python"}
    doc = {"cells": cells, "metadata": {"kernelspec": kernel}, "nbformat": 4, "nbformat_minor": 5}
    nb.write_text(json.dumps(doc))
    first, second = exercises(nb)
    assert (first.id, first.changes, first.outcome) == ("9.1", ({"a": 2, "b": "y"},), "a rises.")
    assert first.solution == "Because `a=5` (in a solution: not a change)."
    assert (second.id, second.changes) == ("9.2", ())
    cells[1]["source"] = ["**Exercise 9.1 (one).** Set `a=2`.\n\n*What you should see:* a rises.\n"]
    nb.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"x.ipynb, exercise 9.1: expected .*What you should see.* and a "
                                         r"solution block"):
        exercises(nb)


def check_exercise(exercise: str, runs: Runs) -> None:
    """The stated outcome of ``exercise``, from quick runs with and without its parameter changes."""
    check = CHECKS[exercise]
    number = int(exercise.split(".")[0])
    base = runs.get(number)
    changed = [runs.get(number, change) for change in check.changes]
    extra = {"runs": runs} if "runs" in inspect.signature(check.check).parameters else {}
    check.check(base, *changed, **extra)


def checks_of(number: int) -> list[str]:
    return sorted((e for e in CHECKS if int(e.split(".")[0]) == number), key=lambda e: int(e.split(".")[1]))


def notebook_class(number: int) -> type:
    """The test class of notebook ``number``'s exercise checks. One class per notebook: `make test` hands
    each class to one worker (``--dist loadscope``), so that a notebook's checks share its runs and the
    notebooks' checks run side by side."""

    @pytest.mark.notebook
    class Checks:
        @pytest.mark.parametrize("exercise", checks_of(number))
        def test_exercise_outcome(self, exercise, runs):
            check_exercise(exercise, runs)

    Checks.__name__ = Checks.__qualname__ = f"TestNotebook{number:02d}"
    return Checks


for _number in NOTEBOOKS:
    globals()[f"TestNotebook{_number:02d}"] = notebook_class(_number)


def test_every_check_runs_in_its_notebooks_class():
    classes = {int(name[len("TestNotebook"):]) for name in globals() if name.startswith("TestNotebook")}
    assert classes == set(NOTEBOOKS)
    assert sorted(e for n in classes for e in checks_of(n)) == sorted(CHECKS)
