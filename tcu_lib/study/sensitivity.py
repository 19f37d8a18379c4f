"""The sensitivity study (notebook 07): under which conditions does the NN-MPC have the lowest total cost?

The paper's Table 1 is one run on a unit whose reference profile, PI tuning, computation delay and sensor
noise are not published; this module builds the grids that vary them and turns the sweep's table
(:mod:`tcu_lib.study.sweep`) into the study's three results:

* **Table 1 over plant seeds** (:func:`table1_configs`): every controller on the study's 56-minute profile
  with many plant seeds, summarized by :func:`tcu_lib.study.stats.summarize_paired` (seed-paired
  differences against the PI with bootstrap intervals, the share of seeds each controller wins).
* **The verdict map** (:func:`map_configs`): NN-MPC total minus PI total over rows that change one factor
  of the baseline (:data:`ROWS`: MPC delay, sensor noise, PI tuning, plant variant, NNARX training seed) and
  columns of step size (4-5 K, 8-20 K and the size implied by the paper's own tracking/energy ratio,
  :func:`implied_step_size`). Each cell runs random-step profiles drawn per plant seed.
* **The tracking-energy front** (:func:`front_configs`): both MPCs over lambda, the PI tunings as points.

A row that changes the unit (variant, sensor noise) or the NNARX seed uses models identified again for it
(:mod:`tcu_lib.study.identify`); the baseline uses the study's own models (notebooks 01-03).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from ..settings import LAMBDA
from . import experiments as ex
from .config import ExperimentConfig, Profile, model_hash, solver_kind
from .identify import Condition
from .stats import METHOD, adjust_family, holm, paired_differences, summarize_paired

#: The paper's PI costs (Table 1): its tracking/energy ratio implies the size of its steps.
PAPER_PI = {"tracking": 5.30, "energy": 4.48}
#: A PI tuned like the paper's, which overshoots: Kp 0.15 1/K, Ki 0.01 1/(K s) overshoots about 2 K on average
#: after the study profile's steps (its row's label), ours (notebook 01's gains) a few tenths of a kelvin, on
#: plant seed 7 (tests/test_prose.py measures both).
PI_OVERSHOOT = (0.15, 0.01)
#: Step sizes of the map's columns [K] (the implied one is added by :func:`implied_step_size`).
STEP_SIZES = {"4-5 K": (4.0, 5.0), "8-20 K": (8.0, 20.0)}
#: The map's random-step profiles: 36 minutes, holds of 6-9 minutes, costs from 10 minutes on.
MAP_PROFILE = Profile(name="random_steps", duration_s=2160.0, first_hold_s=300.0, hold_min_s=360.0,
                      hold_max_s=540.0, low=40.0, high=65.0, start=50.0)
#: lambda of the tracking-energy front (eq. (14)).
FRONT_LAMBDAS = (0.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0)
#: Solvers of the sweep's MPC runs (``ExperimentConfig.solver``): the compiled interior-point solver of the
#: NN-MPC and qpOASES for the linear MPC, which made a 56-minute run 3.7x and 2.1x faster than IPOPT (by hand,
#: 2026-12-22; benchmarks/bench_mpc.py times the solvers per tick). They
#: solve the same problems; on the nonconvex NN-MPC problem they can stop in other local optima on some ticks,
#: which moves a run's total by a few hundredths either way (README, notebook 07). ``{"NN-MPC": "ipopt",
#: "linear": "ipopt"}`` runs the sweep on the study's default solver.
SWEEP_SOLVERS = {"NN-MPC": "compiled", "linear": "qpoases"}


@dataclass(frozen=True)
class Row:
    """One row of the verdict map: the baseline with one factor changed."""

    factor: str
    level: str
    condition: Condition = field(default_factory=Condition)
    delay_s: int | None = None
    pi: tuple[float, float] | None = None  # PI gains (Kp, Ki); None: the condition's data-collection PI
    controller: str = "NN-MPC"  # the MPC compared with the PI (the offset-free row: ex.NNARX_OF)

    @property
    def label(self) -> str:
        return self.factor if not self.level else f"{self.factor}: {self.level}"


#: Plant variants of the map's "plant" rows (the baseline's own is left out).
PLANT_ROWS = {"water": "water", "oil": "oil", "long_circuit": "long circuit"}


def rows(base: Condition | None = None, quick: bool = False) -> list[Row]:
    """The verdict map's rows: ``base`` (default: the water unit of notebook 01's defaults) and the rows that
    change one thing of it, the offset-free NN-MPC among them (beyond the paper; a row of its own). Quick
    (``make test``): the baseline and one row of each kind of change (the controller's timing, the unit, the
    controller)."""
    base = base or Condition(quick=quick)

    def cond(**kw) -> Condition:
        if "overrides" in kw:
            kw["overrides"] = tuple({**dict(base.overrides), **dict(kw["overrides"])}.items())
        return dataclasses.replace(base, **kw)

    noisy = Row("sensor noise", "0.15 K", cond(overrides=(("sigma_y", 0.15),)))
    offset_free = Row("NN-MPC", "offset-free", base, controller=ex.NNARX_OF)
    if quick:
        return [Row("baseline", "", base), Row("MPC delay", "0 s", base, delay_s=0), noisy, offset_free]
    return [Row("baseline", "", base), Row("MPC delay", "0 s", base, delay_s=0),
            Row("MPC delay", "3 s", base, delay_s=3), noisy, offset_free,
            Row("PI tuning", "overshooting 2 K", base, pi=PI_OVERSHOOT),
            *[Row("plant", label, cond(variant=v)) for v, label in PLANT_ROWS.items() if v != base.variant],
            *[Row("NNARX seed", str(k), cond(nnarx_seed=k)) for k in (1, 2, 3) if k != base.nnarx_seed]]


@dataclass
class ModelSet:
    """The model files of each condition (texts by SHA-256, and each condition's three hashes)."""

    texts: dict[str, str] = field(default_factory=dict)
    hashes: dict[Condition, dict[str, Any]] = field(default_factory=dict)
    #: solver per kind of MPC ("NN-MPC", "linear") of every configuration built from this set
    solvers: dict[str, str] = field(default_factory=lambda: dict(SWEEP_SOLVERS))

    def add(self, condition: Condition, files: Mapping[str, Any]) -> None:
        """Register ``files`` (``linear``, ``deployed``, ``nnarx`` texts and the PI gains ``Kp``, ``Ki``);
        ``entry["offset_free_linear"]`` says whether the deployed model supports the offset-free linear MPC
        (the heat-loss term, :func:`~tcu_lib.control.estimators.detectable`)."""
        entry: dict[str, Any] = {"Kp": float(files["Kp"]), "Ki": float(files["Ki"])}
        entry["offset_free_linear"] = "loss" in json.loads(files["deployed"])
        for role in ("linear", "deployed", "nnarx"):
            h = model_hash(files[role])
            self.texts[h] = files[role]
            entry[role] = h
        self.hashes[condition] = entry


def _mpc(controller: str, models: ModelSet, entry: Mapping[str, Any], **kw) -> ExperimentConfig:
    role = {"NN-MPC": "nnarx", ex.NNARX_OF: "nnarx", ex.LINEAR_MLE: "linear", ex.LINEAR_ALS: "deployed",
            ex.LINEAR_ALS_OF: "deployed"}[controller]
    solver = models.solvers[solver_kind(controller)]
    return ExperimentConfig(controller, model=entry[role], solver=solver, **kw)


def _plant(condition: Condition) -> dict[str, Any]:
    return {"variant": condition.variant, "overrides": condition.overrides}


def table1_mpcs(entry: Mapping[str, Any]) -> tuple[str, ...]:
    """The MPC rows of Table 1 over seeds: the paper's and the deployed, then the offset-free ones (the
    linear one where the deployed model has the heat-loss term)."""
    extra = tuple(c for c in ex.OFFSET_FREE if c != ex.LINEAR_ALS_OF or entry["offset_free_linear"])
    return (*ex.CONTROLLERS[1:], *extra)


def table1_configs(models: ModelSet, baseline: Condition, seeds: Sequence[int], profile: Profile
                   ) -> list[ExperimentConfig]:
    """Every controller of Table 1 (and the offset-free MPCs) on ``profile`` for each plant seed (the
    baseline's models)."""
    e = models.hashes[baseline]
    out = []
    for s in seeds:
        out.append(ExperimentConfig("PI", Kp=e["Kp"], Ki=e["Ki"], profile=profile, seed=s,
                                    **_plant(baseline)))
        out += [_mpc(c, models, e, profile=profile, seed=s, **_plant(baseline)) for c in table1_mpcs(e)]
    return out


def step_profile(sizes: tuple[float, float], seed: int, base: Profile = MAP_PROFILE) -> Profile:
    """The map's random-step profile with steps of ``sizes`` [K], drawn from ``seed``."""
    return Profile(**{**base.__dict__, "step_min": float(sizes[0]), "step_max": float(sizes[1]),
                      "seed": int(seed)})


def map_configs(models: ModelSet, map_rows: Sequence[Row], step_sizes: Mapping[str, tuple[float, float]],
                seeds: Sequence[int], base: Profile = MAP_PROFILE) -> list[ExperimentConfig]:
    """PI and the row's MPC (the NN-MPC, or its offset-free form) for every (row, step size, seed) cell;
    equal runs of several cells run once."""
    out = []
    for row in map_rows:
        e = models.hashes[row.condition]
        Kp, Ki = row.pi or (e["Kp"], e["Ki"])
        for sizes in step_sizes.values():
            for s in seeds:
                p = step_profile(sizes, s, base)
                out.append(ExperimentConfig("PI", Kp=Kp, Ki=Ki, profile=p, seed=s, **_plant(row.condition)))
                out.append(_mpc(row.controller, models, e, profile=p, seed=s, delay_s=row.delay_s,
                                **_plant(row.condition)))
    return out


def front_configs(models: ModelSet, baseline: Condition, seeds: Sequence[int], profile: Profile,
                  lambdas: Sequence[float] = FRONT_LAMBDAS) -> list[ExperimentConfig]:
    """Both MPCs (the deployed linear one and the NN-MPC) over ``lambdas``, and both PI tunings (every run
    is scored with the paper's lambda = 50, :func:`~tcu_lib.study.config.run_config`)."""
    e = models.hashes[baseline]
    out = []
    for s in seeds:
        for lam in lambdas:
            out += [_mpc(c, models, e, profile=profile, seed=s, lam=float(lam), **_plant(baseline))
                    for c in (ex.LINEAR_ALS, "NN-MPC")]
        for Kp, Ki in ((e["Kp"], e["Ki"]), PI_OVERSHOOT):
            out.append(ExperimentConfig("PI", Kp=Kp, Ki=Ki, profile=profile, seed=s, **_plant(baseline)))
    return out


def implied_step_size(table: pd.DataFrame, step_sizes: Mapping[str, tuple[float, float]],
                      paper: Mapping[str, float] = PAPER_PI) -> float:
    """The mean step size [K] at which our PI's tracking/energy ratio equals the paper's PI's.

    The PI's ratio grows with the step size (tracking is set by the ramps, roughly the cube of the step;
    energy by the holds as much as the ramps): a power law ``ratio = c s^p`` through the two measured sizes
    (the mean over seeds of the PI runs of the baseline at each size, ``s`` the middle of the size range) is
    solved for the paper's ratio.
    """
    pts = []
    for lo, hi in step_sizes.values():
        sel = table[(table.controller == "PI") & (table.profile_step_min == lo)
                    & (table.profile_step_max == hi)]
        if sel.empty:
            raise ValueError(f"implied_step_size: no PI runs with steps of {lo}-{hi} K in the table")
        pts.append((math.log((lo + hi) / 2), math.log(sel.tracking.mean() / sel.energy.mean())))
    (x1, y1), (x2, y2) = pts[:2]
    p = (y2 - y1) / (x2 - x1)
    target = math.log(paper["tracking"] / paper["energy"])
    return float(math.exp(x1 + (target - y1) / p))


def implied_sizes(s: float, low: float = MAP_PROFILE.low, high: float = MAP_PROFILE.high
                  ) -> tuple[float, float]:
    """A size range around ``s`` [K] (+-20 %, in 0.5 K), inside what the profile's range allows."""
    top = high - low
    lo = min(max(round(0.8 * s * 2) / 2, 0.5), top)
    return lo, min(max(round(1.2 * s * 2) / 2, lo), top)


def select(table: pd.DataFrame, configs: Sequence[ExperimentConfig]) -> pd.DataFrame:
    """The rows of ``table`` for ``configs`` (by key), in their order."""
    keys = [c.key() for c in configs]
    t = table.set_index("key")
    missing = [k for k in keys if k not in t.index]
    if missing:
        raise ValueError(f"select: {len(missing)} configuration(s) not in the sweep table (failed runs?)")
    return t.loc[list(dict.fromkeys(keys))].reset_index()


def verdict(mean: float, significant: bool) -> str:
    """``"cheaper"``, ``"dearer"`` (the NN-MPC's total against the PI's, with an interval that excludes 0) or
    ``"undecided"``."""
    if not significant:
        return "undecided"
    return "cheaper" if mean < 0 else "dearer"


def map_table(table: pd.DataFrame, models: ModelSet, map_rows: Sequence[Row],
              step_sizes: Mapping[str, tuple[float, float]], seeds: Sequence[int], *, method: str = METHOD,
              rng: np.random.Generator | None = None, base: Profile = MAP_PROFILE, confidence: float = 0.95
              ) -> pd.DataFrame:
    """The row's MPC total minus PI total per cell, with its interval (``method``,
    :mod:`tcu_lib.study.stats`), p-value, the share of seeds won, the verdict of the cell and the verdict
    after Holm's adjustment over all cells of the map (the family).

    Returns one row per cell in the map's order: ``row``, ``factor``, ``level``, ``steps``, ``controller``,
    ``n``, ``total mean``, ``total - PI``, ``ci_low``, ``ci_high``, ``p_value``, ``wins``, ``significant``,
    ``p_holm``, ``significant_holm``, ``verdict``, ``verdict_holm`` (the adjusted columns NaN / False / ""
    for the percentile bootstrap, which has no p-value).
    """
    parts = []
    for row in map_rows:
        for size, sizes in step_sizes.items():
            cells = map_configs(models, [row], {size: sizes}, seeds, base)
            t = select(table, cells).assign(row=row.label, factor=row.factor, level=row.level, steps=size)
            parts.append(t)
    long = pd.concat(parts, ignore_index=True)
    s = summarize_paired(long, "total", method=method, rng=rng, by=("row", "steps"), confidence=confidence)
    mpc = {r.label: r.controller for r in map_rows}
    s = s[s.controller == s["row"].map(mpc)]
    rows_of = {r.label: r for r in map_rows}
    s = s.assign(factor=[rows_of[r].factor for r in s["row"]], level=[rows_of[r].level for r in s["row"]])
    order = {r.label: i for i, r in enumerate(map_rows)}
    cols = {size: i for i, size in enumerate(step_sizes)}
    s = (s.assign(_r=s["row"].map(order), _c=s["steps"].map(cols)).sort_values(["_r", "_c"])
         .drop(columns=["_r", "_c"]).reset_index(drop=True))
    if method == "percentile":
        s = s.assign(p_holm=np.nan, significant_holm=False)
    else:
        s = adjust_family(s, alpha=1.0 - confidence)
    s["verdict"] = [verdict(m, g) for m, g in zip(s["total - PI"], s["significant"], strict=True)]
    s["verdict_holm"] = ["" if method == "percentile" else verdict(m, g)
                         for m, g in zip(s["total - PI"], s["significant_holm"], strict=True)]
    first = ["row", "factor", "level", "steps", "controller"]
    return s[first + [c for c in s.columns if c not in first]]


def map_differences(study: Study) -> pd.DataFrame:
    """The seed-paired differences of every cell of the map (the row's MPC total minus the PI's), one row per
    cell and seed: ``row``, ``steps``, ``seed``, ``difference``."""
    parts = []
    for row in study.map_rows:
        for size, sizes in study.step_sizes.items():
            cells = map_configs(study.models, [row], {size: sizes}, study.map_seeds, study.map_profile)
            parts.append(select(study.table, cells).assign(row=row.label, steps=size))
    d = paired_differences(pd.concat(parts, ignore_index=True), "total", by=("row", "steps"))
    return d[d.controller != "PI"].drop(columns="controller").reset_index(drop=True)


def verdict_changes(study: Study, *, confidence: float = 0.95, boot_seed: int = 0,
                    old_seeds: int = 4) -> pd.DataFrame:
    """Each cell's verdict under the study's earlier method and under the current one, and on the reference
    grid: what the interval, the seeds and the family correction each changed.

    Columns (one row per cell of the map): ``row``, ``steps``; ``old`` (the first ``old_seeds`` plant seeds
    with the percentile bootstrap, as the map was read before: seeds from ``study.map_seeds[0]`` on, the
    bootstrap seeded with ``boot_seed``), ``interval, old seeds`` (the same seeds, the study's interval),
    ``cell`` and ``holm`` (the study's seeds, the study's interval, per cell and adjusted); and where the
    study has a reference grid (``study.reference_seeds``): ``reference cell``, ``reference holm`` and
    ``agrees`` (the map's adjusted verdict equals the reference grid's) and ``agrees per cell``.
    """
    def mt(seeds, method):
        return map_table(study.table, study.models, study.map_rows, study.step_sizes, seeds, method=method,
                         rng=np.random.default_rng(boot_seed), base=study.map_profile, confidence=confidence)

    old = list(study.map_seeds[:min(old_seeds, len(study.map_seeds))])
    main = mt(study.map_seeds, METHOD)
    out = main[["row", "steps"]].assign(old=mt(old, "percentile")["verdict"], **{
        "interval, old seeds": mt(old, METHOD)["verdict"], "cell": main["verdict"],
        "holm": main["verdict_holm"]})
    if study.reference_seeds:
        ref = mt(study.reference_seeds, METHOD)
        out = out.assign(**{"reference cell": ref["verdict"], "reference holm": ref["verdict_holm"]})
        out["agrees"] = out["holm"] == out["reference holm"]
        out["agrees per cell"] = out["cell"] == out["reference cell"]
    return out


def lam_label(lam: float) -> str:
    return f"{lam:g}" if lam != LAMBDA else f"{lam:g} (paper)"


@dataclass
class Study:
    """What :func:`run` measured: the models per condition, the map's step sizes and the sweep tables."""

    models: ModelSet
    map_rows: list[Row]
    skipped: dict[str, str]  # rows left out: row label -> why (a unit whose data do not identify eq. 4)
    step_sizes: dict[str, tuple[float, float]]
    implied_size_K: float
    table: pd.DataFrame  # every run of the study (the sweep table)
    table1: list[ExperimentConfig]
    front: list[ExperimentConfig]
    map: list[ExperimentConfig]
    map_profile: Profile
    map_seeds: list[int]
    timing: dict[str, float]
    #: plant seeds of the reference grid (the map's cells with more seeds, to check the map's verdicts);
    #: empty: none
    reference_seeds: list[int] = field(default_factory=list)


def run(client, cache_dir, base: Condition, base_files: Mapping[str, Any], *, seeds: Sequence[int],
        map_seeds: Sequence[int], front_seeds: Sequence[int], reference_seeds: Sequence[int] = (),
        progress: bool = True, solvers: Mapping[str, str] | None = None) -> Study:
    """The whole sweep of notebook 07 on ``client``, cached under ``cache_dir``.

    ``base``: the unit of the study's data set; ``base_files``: its model texts (notebooks 02, 03) and PI
    gains (quick: ``base.quick``, with the map's short profiles and fewer rows and lambdas); ``solvers``:
    the MPCs' solvers (default :data:`SWEEP_SOLVERS`; keys ``"NN-MPC"`` and ``"linear"``);
    ``reference_seeds``: the plant seeds of a reference grid of the map's cells (the map's seeds and more; its
    runs share the map's). Three phases: the models of every other condition; Table 1, the front and the
    map's fixed step sizes (and the reference grid's); the map's column at the implied step size (known only
    once the PI has run at the fixed sizes, on the map's seeds). Any failed run raises at the end of its
    phase, with the list of failures.
    """
    import time

    from . import identify, sweep

    timing: dict[str, float] = {}
    quick = base.quick
    models = ModelSet(solvers={**SWEEP_SOLVERS, **(solvers or {})})
    models.add(base, base_files)
    map_rows = rows(base, quick)
    t = time.perf_counter()
    others = [r.condition for r in map_rows if r.condition != base]
    skipped: dict[str, str] = {}
    for cond, files in identify.identify_all(others, cache_dir, client, progress=progress).items():
        if "error" in files:
            skipped.update({r.label: files["error"] for r in map_rows if r.condition == cond})
        else:
            models.add(cond, files)
    map_rows = [r for r in map_rows if r.label not in skipped]
    timing["models"] = time.perf_counter() - t
    profile = Profile(name="study", quick=quick)
    sizes = dict(STEP_SIZES)
    table1 = table1_configs(models, base, seeds, profile)
    front = front_configs(models, base, front_seeds, profile, (10.0, LAMBDA) if quick else FRONT_LAMBDAS)
    fixed = map_configs(models, map_rows, sizes, map_seeds, _map_profile(quick))
    reference = [s for s in reference_seeds if s not in set(map_seeds)]
    fixed_ref = map_configs(models, map_rows, sizes, reference, _map_profile(quick)) if reference else []
    first = sweep.run_sweep(table1 + front + fixed + fixed_ref, models.texts, cache_dir, client,
                            progress=progress)
    first.raise_for_failures()
    timing["runs"] = first.wall_s
    s = implied_step_size(first.table, sizes)
    sizes[f"{implied_sizes(s)[0]:g}-{implied_sizes(s)[1]:g} K (paper's ratio)"] = implied_sizes(s)
    implied = {k: v for k, v in sizes.items() if k not in STEP_SIZES}
    extra = map_configs(models, map_rows, implied, map_seeds, _map_profile(quick))
    extra_ref = map_configs(models, map_rows, implied, reference, _map_profile(quick)) if reference else []
    second = sweep.run_sweep(extra + extra_ref, models.texts, cache_dir, client, progress=progress)
    second.raise_for_failures()
    timing["implied column"] = second.wall_s
    timing["runs computed"] = float(first.computed + second.computed)
    timing["runs cached"] = float(first.cached + second.cached)
    table = pd.concat([first.table, second.table], ignore_index=True).drop_duplicates("key")
    ref_seeds = list(dict.fromkeys([*map_seeds, *reference])) if reference else []
    return Study(models, map_rows, skipped, sizes, s, table, table1, front, fixed + extra,
                 _map_profile(quick), list(map_seeds), timing, ref_seeds)


def _map_profile(quick: bool) -> Profile:
    """The map's profile; quick: 16 minutes (costs from 10 minutes on, ``make test``)."""
    if not quick:
        return MAP_PROFILE
    return Profile(**{**MAP_PROFILE.__dict__, "duration_s": 960.0, "first_hold_s": 240.0, "hold_min_s": 240.0,
                      "hold_max_s": 300.0})


def table1_summary(study: Study, *, method: str = METHOD, rng: np.random.Generator | None = None,
                   confidence: float = 0.95) -> pd.DataFrame:
    """Table 1 over the plant seeds: mean costs, and per cost the seed-paired difference to the PI with its
    interval, p-value and Holm-adjusted p-value (the family: every MPC row and cost of the table) and the
    share of seeds on which the controller is cheaper. With ``method="percentile"`` (no p-values) the
    adjusted columns are NaN and False."""
    t = select(study.table, study.table1)
    out = None
    for value in ("tracking", "energy", "total"):
        s = summarize_paired(t, value, method=method, rng=rng, confidence=confidence)
        s = s.rename(columns={c: f"{value} {c}"
                              for c in ("ci_low", "ci_high", "p_value", "wins", "significant")})
        out = s if out is None else out.merge(s.drop(columns="n"), on="controller")
    assert out is not None
    if method != "percentile":  # Holm over the family of every MPC row and cost
        cells = [(i, v) for v in ("tracking", "energy", "total") for i in out.index[out.controller != "PI"]]
        adj = holm(np.array([out.at[i, f"{v} p_value"] for i, v in cells]))
        for v in ("tracking", "energy", "total"):
            out[f"{v} p_holm"] = np.nan
        for (i, v), p in zip(cells, adj, strict=True):
            out.at[i, f"{v} p_holm"] = p
        for v in ("tracking", "energy", "total"):
            out[f"{v} significant_holm"] = (out[f"{v} p_holm"] < 1.0 - confidence).to_numpy(dtype=bool)
    else:  # the percentile bootstrap has no p-value to adjust: no verdict after Holm (as in map_table)
        for v in ("tracking", "energy", "total"):
            out[f"{v} p_holm"] = np.nan
        for v in ("tracking", "energy", "total"):
            out[f"{v} significant_holm"] = False
    order = {c: i for i, c in enumerate(ex.ALL_CONTROLLERS)}  # the paper's rows first, in its order
    return out.sort_values("controller", key=lambda c: c.map(order)).reset_index(drop=True)


def front_table(study: Study) -> pd.DataFrame:
    """Mean tracking and energy (scored with lambda = 50) per controller and setting, over the front's
    seeds: the MPCs by their lambda, the PI by its gains."""
    t = select(study.table, study.front)
    t = t.assign(setting=[f"lambda {r.lam:g}" if r.controller != "PI" else f"Kp {r.Kp:g}, Ki {r.Ki:g}"
                          for r in t.itertuples()])
    g = t.groupby(["controller", "setting"], sort=False)
    return g.agg(lam=("lam", "first"), Kp=("Kp", "first"), Ki=("Ki", "first"), seeds=("seed", "nunique"),
                 tracking=("tracking", "mean"), energy=("energy", "mean"),
                 total=("total", "mean")).reset_index()


def delay_table(study: Study, *, method: str = METHOD, rng: np.random.Generator | None = None,
                confidence: float = 0.95) -> pd.DataFrame:
    """The paper's delay hypothesis: NN-MPC tracking with its input 0, 1 or 3 s after the measurement,
    per step size, and the seed-paired change against the study's 1 s with its interval and Holm-adjusted
    p-value (the family: every delay, step size and cost of the table)."""
    labels = {"MPC delay: 0 s": 0, "baseline": 1, "MPC delay: 3 s": 3}
    parts = []
    for row in study.map_rows:
        if row.label not in labels:
            continue
        for size, sizes in study.step_sizes.items():
            cfgs = [c for c in map_configs(study.models, [row], {size: sizes}, study.map_seeds,
                                           study.map_profile) if c.controller == "NN-MPC"]
            parts.append(select(study.table, cfgs).assign(steps=size, delay=f"{labels[row.label]} s"))
    long = pd.concat(parts, ignore_index=True)
    out = []
    for value in ("tracking", "total"):
        s = summarize_paired(long, value, method=method, rng=rng, baseline="1 s", group="delay",
                             by=("steps",), confidence=confidence)
        out.append(s.rename(columns={c: f"{value} {c}" for c in ("ci_low", "ci_high", "p_value", "wins",
                                                                  "significant")}))
    d = out[0].merge(out[1].drop(columns="n"), on=["steps", "delay"])
    if method != "percentile":
        fam = d.delay != "1 s"
        adj = holm(np.concatenate([d.loc[fam, "tracking p_value"], d.loc[fam, "total p_value"]]))
        k = int(fam.sum())
        for v, part in (("tracking", adj[:k]), ("total", adj[k:])):
            d[f"{v} p_holm"] = np.nan
            d.loc[fam, f"{v} p_holm"] = part
            d[f"{v} significant_holm"] = (d[f"{v} p_holm"] < 1.0 - confidence).to_numpy(dtype=bool)
    else:  # no p-values to adjust (see table1_summary)
        for v in ("tracking", "total"):
            d[f"{v} p_holm"] = np.nan
            d[f"{v} significant_holm"] = False
    return d
