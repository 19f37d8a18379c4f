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

#: The paper's PI costs (Table 1): its tracking/energy ratio implies the size of its steps.
PAPER_PI = {"tracking": 5.30, "energy": 4.48}
#: A PI tuned like the paper's, which overshoots: Kp 0.15 1/K, Ki 0.01 1/(K s) overshoots 2.1 K on average
#: after the study profile's steps (ours, Kp 0.4, Ki 0.002: 0.3 K), measured on plant seed 7.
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

    @property
    def label(self) -> str:
        return self.factor if not self.level else f"{self.factor}: {self.level}"


#: Plant variants of the map's "plant" rows (the baseline's own is left out).
PLANT_ROWS = {"water": "water", "oil": "oil", "long_circuit": "long circuit"}


def rows(base: Condition | None = None, quick: bool = False) -> list[Row]:
    """The verdict map's rows: ``base`` (default: the water unit of notebook 01's defaults) and the rows that
    change one thing of it. Quick (``make test``): the baseline and one row of each kind of change (the
    controller, the unit, the model)."""
    base = base or Condition(quick=quick)

    def cond(**kw) -> Condition:
        if "overrides" in kw:
            kw["overrides"] = tuple({**dict(base.overrides), **dict(kw["overrides"])}.items())
        return dataclasses.replace(base, **kw)

    noisy = Row("sensor noise", "0.15 K", cond(overrides=(("sigma_y", 0.15),)))
    if quick:
        return [Row("baseline", "", base), Row("MPC delay", "0 s", base, delay_s=0), noisy]
    return [Row("baseline", "", base), Row("MPC delay", "0 s", base, delay_s=0),
            Row("MPC delay", "3 s", base, delay_s=3), noisy,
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
        """Register ``files`` (``linear``, ``deployed``, ``nnarx`` texts and the PI gains ``Kp``, ``Ki``)."""
        entry: dict[str, Any] = {"Kp": float(files["Kp"]), "Ki": float(files["Ki"])}
        for role in ("linear", "deployed", "nnarx"):
            h = model_hash(files[role])
            self.texts[h] = files[role]
            entry[role] = h
        self.hashes[condition] = entry


def _mpc(controller: str, models: ModelSet, entry: Mapping[str, Any], **kw) -> ExperimentConfig:
    role = {"NN-MPC": "nnarx", ex.LINEAR_MLE: "linear", ex.LINEAR_ALS: "deployed"}[controller]
    solver = models.solvers[solver_kind(controller)]
    return ExperimentConfig(controller, model=entry[role], solver=solver, **kw)


def _plant(condition: Condition) -> dict[str, Any]:
    return {"variant": condition.variant, "overrides": condition.overrides}


def table1_configs(models: ModelSet, baseline: Condition, seeds: Sequence[int], profile: Profile
                   ) -> list[ExperimentConfig]:
    """Every controller of Table 1 on ``profile`` for each plant seed (the baseline's models)."""
    e = models.hashes[baseline]
    out = []
    for s in seeds:
        out.append(ExperimentConfig("PI", Kp=e["Kp"], Ki=e["Ki"], profile=profile, seed=s,
                                    **_plant(baseline)))
        out += [_mpc(c, models, e, profile=profile, seed=s, **_plant(baseline)) for c in ex.CONTROLLERS[1:]]
    return out


def step_profile(sizes: tuple[float, float], seed: int, base: Profile = MAP_PROFILE) -> Profile:
    """The map's random-step profile with steps of ``sizes`` [K], drawn from ``seed``."""
    return Profile(**{**base.__dict__, "step_min": float(sizes[0]), "step_max": float(sizes[1]),
                      "seed": int(seed)})


def map_configs(models: ModelSet, map_rows: Sequence[Row], step_sizes: Mapping[str, tuple[float, float]],
                seeds: Sequence[int], base: Profile = MAP_PROFILE) -> list[ExperimentConfig]:
    """PI and NN-MPC for every (row, step size, seed) cell; equal runs of several cells run once."""
    out = []
    for row in map_rows:
        e = models.hashes[row.condition]
        Kp, Ki = row.pi or (e["Kp"], e["Ki"])
        for sizes in step_sizes.values():
            for s in seeds:
                p = step_profile(sizes, s, base)
                out.append(ExperimentConfig("PI", Kp=Kp, Ki=Ki, profile=p, seed=s, **_plant(row.condition)))
                out.append(_mpc("NN-MPC", models, e, profile=p, seed=s, delay_s=row.delay_s,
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


def map_table(table: pd.DataFrame, models: ModelSet, map_rows: Sequence[Row],
              step_sizes: Mapping[str, tuple[float, float]], seeds: Sequence[int], rng: np.random.Generator,
              base: Profile = MAP_PROFILE, confidence: float = 0.95) -> pd.DataFrame:
    """NN-MPC total minus PI total per cell, with its bootstrap interval and the share of seeds won."""
    from .stats import summarize_paired

    parts = []
    for row in map_rows:
        for size, sizes in step_sizes.items():
            cells = map_configs(models, [row], {size: sizes}, seeds, base)
            t = select(table, cells).assign(row=row.label, factor=row.factor, level=row.level, steps=size)
            parts.append(t)
    long = pd.concat(parts, ignore_index=True)
    s = summarize_paired(long, "total", rng=rng, by=("row", "steps"), confidence=confidence)
    s = s[s.controller == "NN-MPC"].drop(columns="controller")
    order = {r.label: i for i, r in enumerate(map_rows)}
    cols = {size: i for i, size in enumerate(step_sizes)}
    return (s.assign(_r=s["row"].map(order), _c=s["steps"].map(cols)).sort_values(["_r", "_c"])
            .drop(columns=["_r", "_c"]).reset_index(drop=True))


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


def run(client, cache_dir, base: Condition, base_files: Mapping[str, Any], *, seeds: Sequence[int],
        map_seeds: Sequence[int], front_seeds: Sequence[int], progress: bool = True,
        solvers: Mapping[str, str] | None = None) -> Study:
    """The whole sweep of notebook 07 on ``client``, cached under ``cache_dir``.

    ``base``: the unit of the study's data set; ``base_files``: its model texts (notebooks 02, 03) and PI
    gains (quick: ``base.quick``, with the map's short profiles and fewer rows and lambdas); ``solvers``:
    the MPCs' solvers (default :data:`SWEEP_SOLVERS`; keys ``"NN-MPC"`` and ``"linear"``). Three phases: the
    models of every other condition; Table 1, the front and the map's fixed step sizes; the map's column at
    the implied step size (known only once the PI has run at the fixed sizes). Any failed run raises at the
    end of its phase, with the list of failures.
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
    first = sweep.run_sweep(table1 + front + fixed, models.texts, cache_dir, client, progress=progress)
    first.raise_for_failures()
    timing["runs"] = first.wall_s
    s = implied_step_size(first.table, sizes)
    sizes[f"{implied_sizes(s)[0]:g}-{implied_sizes(s)[1]:g} K (paper's ratio)"] = implied_sizes(s)
    extra = map_configs(models, map_rows, {k: v for k, v in sizes.items() if k not in STEP_SIZES}, map_seeds,
                        _map_profile(quick))
    second = sweep.run_sweep(extra, models.texts, cache_dir, client, progress=progress)
    second.raise_for_failures()
    timing["implied column"] = second.wall_s
    timing["runs computed"] = float(first.computed + second.computed)
    timing["runs cached"] = float(first.cached + second.cached)
    table = pd.concat([first.table, second.table], ignore_index=True).drop_duplicates("key")
    return Study(models, map_rows, skipped, sizes, s, table, table1, front, fixed + extra,
                 _map_profile(quick), list(map_seeds), timing)


def _map_profile(quick: bool) -> Profile:
    """The map's profile; quick: 16 minutes (costs from 10 minutes on, ``make test``)."""
    if not quick:
        return MAP_PROFILE
    return Profile(**{**MAP_PROFILE.__dict__, "duration_s": 960.0, "first_hold_s": 240.0, "hold_min_s": 240.0,
                      "hold_max_s": 300.0})


def table1_summary(study: Study, rng: np.random.Generator, confidence: float = 0.95) -> pd.DataFrame:
    """Table 1 over the plant seeds: mean costs, and per cost the seed-paired difference to the PI with its
    bootstrap interval and the share of seeds on which the controller is cheaper."""
    from .stats import summarize_paired

    t = select(study.table, study.table1)
    out = None
    for value in ("tracking", "energy", "total"):
        s = summarize_paired(t, value, rng=rng, confidence=confidence)
        s = s.rename(columns={"ci_low": f"{value} ci_low", "ci_high": f"{value} ci_high",
                              "wins": f"{value} wins", "significant": f"{value} significant"})
        out = s if out is None else out.merge(s.drop(columns="n"), on="controller")
    assert out is not None
    order = {c: i for i, c in enumerate(ex.CONTROLLERS)}  # the rows of Table 1 in the paper's order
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


def delay_table(study: Study, rng: np.random.Generator, confidence: float = 0.95) -> pd.DataFrame:
    """The paper's delay hypothesis: NN-MPC tracking with its input 0, 1 or 3 s after the measurement,
    per step size, and the seed-paired change against the study's 1 s with its interval."""
    from .stats import summarize_paired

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
        s = summarize_paired(long, value, rng=rng, baseline="1 s", group="delay", by=("steps",),
                             confidence=confidence)
        out.append(s.rename(columns={"ci_low": f"{value} ci_low", "ci_high": f"{value} ci_high",
                                     "wins": f"{value} wins", "significant": f"{value} significant"}))
    return out[0].merge(out[1].drop(columns="n"), on=["steps", "delay"])


def fmt_ci(mean: float, low: float, high: float) -> str:
    """``+1.23 [+0.50, +2.01]``."""
    return f"{mean:+.2f} [{low:+.2f}, {high:+.2f}]"


def verdict_text(t1: pd.DataFrame, vmap: pd.DataFrame, delays: pd.DataFrame, study: Study) -> str:
    """The README's summary of notebook 07: Table 1 over seeds, the map's verdict, the delay hypothesis
    (only quantities that do not depend on wall time, so the block is byte-reproducible)."""
    n = int(t1.n.max())
    lines = [f"**Table 1 over {n} plant seeds** (mean costs; total minus PI's, seed-paired, with the 95 % "
             "bootstrap interval; share of seeds won):", "",
             "| controller | tracking | energy | total | total - PI [95 % CI] | wins |",
             "|---|---|---|---|---|---|"]
    for r in t1.to_dict("records"):
        pi = r["controller"] == "PI"
        diff = "" if pi else fmt_ci(r["total - PI"], r["total ci_low"], r["total ci_high"])
        wins = "" if r["controller"] == "PI" else f"{r['total wins']:.0%}"
        lines.append(f"| {r['controller']} | {r['tracking mean']:.2f} | {r['energy mean']:.2f} | "
                     f"{r['total mean']:.2f} | {diff} | {wins} |")
    win = vmap[vmap.significant & (vmap["total - PI"] < 0)]
    lose = vmap[vmap.significant & (vmap["total - PI"] > 0)]
    lines += ["", f"**Verdict map** ({len(vmap)} cells of {len(study.map_seeds)} plant seeds each; step size "
              f"implied by the paper's tracking/energy ratio: {study.implied_size_K:.1f} K). The NN-MPC is "
              f"cheaper than the PI with an interval excluding 0 in {len(win)} cells, dearer in {len(lose)}, "
              f"undecided in {len(vmap) - len(win) - len(lose)}."]
    for label, part in (("cheaper", win), ("dearer", lose)):
        if len(part):
            cells = "; ".join(f"{r['row']}, steps {r['steps']}: "
                              f"{fmt_ci(r['total - PI'], r['ci_low'], r['ci_high'])}"
                              for r in part.to_dict("records"))
            lines += ["", f"NN-MPC {label}: {cells}."]
    d = delays[delays.delay != "1 s"]
    changes = "; ".join(f"{r['delay']}, steps {r['steps']}: "
                        f"{fmt_ci(r['tracking - 1 s'], r['tracking ci_low'], r['tracking ci_high'])}"
                        for r in d.to_dict("records"))
    for label, why in study.skipped.items():
        lines += ["", f"Row left out of the map: {label} (its identification data do not support eq. (4): "
                  f"{why.split(';')[0]})."]
    lines += ["", "**Delay hypothesis** (NN-MPC tracking with its input 0 or 3 s after the measurement "
              f"instead of 1 s, seed-paired change [K^2]): {changes}."]
    return "\n".join(lines)
