r"""What notebooks 01, 02 and 04 say about their results, written from the numbers (and notebook 02's record).

A notebook's markdown explains the method; every claim about a result (which filter's gain exceeds 1,
whether the test rejects, how far the mean innovations are from zero) is a sentence built here from the
numbers and shown as the output of the code cell that computed them, so that it stays true when a result
changes. The sentences are chosen by the numbers, not written around them.

Notebook 02 writes the figures of its noise audit that no model file holds (the Kalman gains of both
filters, the likelihood-ratio test, the sensor's noise, the holds' mean innovations, the effect of the
centring, the whiteness of the innovations) to ``identification.json`` in its results folder
(:func:`identification_record`, :func:`write_identification`); its sentences and the README's block of
notebook 05 (:mod:`tcu_lib.study.prose`) are both rendered from that record.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .. import io, plant
from ..models.linear.als import steady_kalman_gain

#: The file notebook 02 writes into its results folder.
IDENTIFICATION_FILE = "identification.json"
#: The names of the two filters in the record (notebook 02's).
MLE, DEPLOYED = "maximum likelihood", "ALS (deployed)"
#: The names of the two hold-innovation analyses in the record (notebook 02's).
HOLD_EQ4, HOLD_DEPLOYED = "ALS, eq. (4) as in the paper", "deployed"


def _clean(v: Any) -> Any:
    """JSON-ready: numpy scalars and arrays as Python numbers and lists, NaN as None."""
    if isinstance(v, Mapping):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_clean(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return None if not math.isfinite(float(v)) else float(v)
    return v


def filter_figures(model) -> dict[str, Any]:
    r"""A linear model's noise model and its steady filter: ``q1``, ``q2``, ``R``, ``q1/R``, ``K1``, ``K2``
    (the steady Kalman gain on :math:`x^1, x^2`), ``ell`` and ``T_loss`` (None without the heat-loss term)
    and ``on_edge`` (the fit's parameters on their bounds)."""
    K = steady_kalman_gain(model, model.Q, model.R)[:, 0]
    return {"q1": float(model.Q[0, 0]), "q2": float(model.Q[1, 1]), "R": float(model.R),
            "q1/R": float(model.Q[0, 0] / model.R), "K1": float(K[0]), "K2": float(K[1]),
            "ell": float(model.ell), "T_loss": None if model.T_loss is None else float(model.T_loss),
            "on_edge": list(model.fit_info.get("on_edge", []))}


def unit_loss_slope(params, T: float = 55.0, dt: float = 6.0) -> float:
    r"""The unit's own loss slope in the units of the model's :math:`\ell` [1 per ``dt``]: how much faster
    the loop's mean temperature falls per kelvin warmer, :math:`-\partial \dot{\bar T}/\partial T` of
    :func:`tcu_lib.plant.full_power_rates` (at full heat, so the cooler does not enter) at ``T``."""
    up, down = (plant.full_power_rates(params, T + s)["heat"] for s in (0.5, -0.5))
    return float(-(up - down) / 60.0 * dt)


def _hold_summary(table: pd.DataFrame) -> dict[str, Any]:
    m, z = table["mean_K"].abs(), table["z"].abs()
    return {"holds": len(table), "max_abs_mean_K": float(m.max()), "median_abs_mean_K": float(m.median()),
            "min_abs_z": float(z.min()), "median_abs_z": float(z.median()), "max_abs_z": float(z.max()),
            "holds_beyond_2_se": int((z > 2).sum())}


def identification_record(mle, deployed, *, structure: str, lr=None, unit=None,
                          whiteness: Mapping[str, Mapping] | None = None,
                          hold_stats: Mapping[str, tuple[pd.DataFrame, np.ndarray]] | None = None,
                          centring: Mapping[str, float] | None = None) -> dict[str, Any]:
    r"""Notebook 02's noise audit as a JSON-ready record (:data:`IDENTIFICATION_FILE`).

    Parameters
    ----------
    mle, deployed : LinearModel
        The study's model (``linear.json``) and the deployed one (``linear_deployed.json``).
    structure : str
        Notebook 02's ``deployed_structure`` (``"test"``: the likelihood-ratio test chose the dynamics).
    lr : LikelihoodRatioTest, optional
        The test of the heat-loss term (None where the larger model could not be fitted).
    unit : TCUParams, optional
        The simulated unit (None for a real unit's logs): the sensor's noise and rounding
        (:math:`\sigma_y^2 + q^2/12`), the idle temperature and :func:`unit_loss_slope`.
    whiteness : mapping, optional
        :func:`tcu_lib.study.diagnostics.filter_whiteness` of each filter (:data:`MLE`, :data:`DEPLOYED`).
    hold_stats : mapping, optional
        :func:`tcu_lib.models.linear.als.hold_innovations` of each model (:data:`HOLD_EQ4`,
        :data:`HOLD_DEPLOYED`).
    centring : mapping, optional
        ``q1_centred``, ``q1_uncentred`` (and the gains ``K1_centred``, ``K1_uncentred``): ALS on the paper's
        eq. (4) with and without taking the autocovariances about each hold's mean.
    """
    rec: dict[str, Any] = {"filters": {MLE: filter_figures(mle), DEPLOYED: filter_figures(deployed)},
                           "deployed_structure": structure}
    rec["loss_test"] = None if lr is None else {
        "statistic": float(lr.statistic), "df": int(lr.df), "p_value": float(lr.p_value),
        "rejects_5pct": bool(lr.rejects(0.05)), "aic_without": float(lr.aic_restricted),
        "aic_with": float(lr.aic_full)}
    rec["unit"] = None if unit is None else {
        "name": unit.name, "sensor_variance_K2": float(unit.sigma_y ** 2 + unit.quant ** 2 / 12.0),
        "idle_T": float(plant.steady_state_temperature(unit, 0.0, 0.0)["T_feed_true"]),
        "loss_slope_per_step": unit_loss_slope(unit, dt=float(deployed.dt))}
    if whiteness is not None:
        rec["whiteness"] = {name: {k: (None if v is None else v) for k, v in w.items()}
                            for name, w in whiteness.items()}
    if hold_stats is not None:
        rec["hold_innovations"] = {name: _hold_summary(t) for name, (t, _) in hold_stats.items()}
    if centring is not None:
        rec["centring"] = dict(centring)
    return _clean(rec)


def write_identification(folder: str | Path, record: Mapping[str, Any]) -> Path:
    """Write :func:`identification_record` to ``folder/identification.json`` (atomically)."""
    return io.write_json(Path(folder) / IDENTIFICATION_FILE, _clean(record))


def load_identification(path: str | Path) -> dict[str, Any]:
    """Read ``identification.json`` (a folder or the file itself).

    Raises
    ------
    FileNotFoundError
        The file is missing (the message names it and the notebook that writes it).
    """
    path = Path(path)
    if path.is_dir() or path.suffix != ".json":
        path = path / IDENTIFICATION_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing: notebook 02 writes it (run notebooks 01-02 into that "
                                "study folder, or make paper)")
    return json.loads(path.read_text())


# ---------------------------------------------------------------------------------------- words and numbers
def _finite(v: Any) -> bool:
    """A number that is there: not None, not NaN."""
    return v is not None and math.isfinite(float(v))


def join(words: Sequence[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    words = list(words)
    if not words:
        return "none"
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " and " + words[-1]


def trend(values: Sequence[float]) -> str:
    """``rises``, ``falls`` or ``does not move monotonically`` along ``values``."""
    d = np.diff(np.asarray(values, dtype=float))
    if len(d) and (d > 0).all():
        return "rises"
    if len(d) and (d < 0).all():
        return "falls"
    return "does not move monotonically"


def sig(v: float) -> str:
    """A ratio as the README quotes it: two decimals below 10, one below 100, none above."""
    a = abs(v)
    return f"{v:.2f}" if a < 10 else f"{v:.1f}" if a < 100 else f"{v:.0f}"


# ---------------------------------------------------------------------------------------------- notebook 01
def character_text(character: pd.DataFrame, params) -> str:
    """Notebook 01, section 1: what the table of :func:`tcu_lib.study.characterize.plant_character` shows."""
    rows = character.set_index("quantity")

    def series(kind: str) -> pd.DataFrame:
        part = rows[rows.index.str.startswith(f"full-{kind} rate at ")]
        T = [float(q.split(" at ")[1].split()[0]) for q in part.index]
        return pd.DataFrame({"T": T, "simulated": part.simulated.to_numpy(),
                             "analytic": part.analytic.to_numpy()})

    heat, cool = series("heat"), series("cool")
    out = []
    dev = ((heat.simulated - heat.analytic) / heat.analytic).abs().max()
    agree = "agree within" if dev < 0.02 else "differ by up to"
    out.append(f"Heating: the simulated ramps and the analytic rate {agree} {dev:.1%}.")
    faster = cool.simulated < cool.analytic
    pct = join([f"{s / a - 1:.0%} at {T:g} °C"
                for T, s, a in zip(cool["T"], cool.simulated, cool.analytic, strict=True)])
    if faster.all():
        out.append(f"Cooling at the feed is faster than the loop's mean rate at every temperature ({pct}): "
                   "the cooler acts on the returning fluid, just upstream of the heater tank, so the feed "
                   "leads the rest of the loop.")
    else:
        out.append(f"Cooling at the feed against the loop's mean rate: {pct}.")
    release = params.T_max - params.T_hyst
    late = [T for T in cool["T"] if T + 15.0 > release]  # rate_at approaches from 15 K above, at most release
    if late:
        out.append(f"At {join([f'{T:g}' for T in late])} °C the cooling ramp can only start from the "
                   f"interlock's release temperature ({release:g} °C), so it has run for seconds only when "
                   "it passes and still carries the start-up transient.")
    c = cool.analytic.abs().to_numpy()
    out.append(f"The analytic cooling rate {'grows' if trend(c) == 'rises' else 'changes'} with temperature, "
               f"{join([f'{v:.1f}' for v in cool.analytic])} K/min at {join([f'{T:g}' for T in cool['T']])} "
               f"°C ({c[-1] / c[0]:.1f} times as fast at the hottest as at the coolest), while the heating "
               f"rate changes by {abs(heat.analytic.iloc[-1] / heat.analytic.iloc[0] - 1):.0%}: this is the "
               "nonlinearity the linear model of notebook 02 cannot capture and the NNARX of notebook 03 "
               "can.")
    idle = float(plant.steady_state_temperature(params, 0.0, 0.0)["T_feed_true"])
    if params.cooler:
        out.append(f"Below {idle:.1f} °C (heater and cooler off, the pump's heat balances the losses there) "
                   "the unit must *cool* to hold a temperature.")
    else:
        out.append(f"With the heater off the unit settles at {idle:.1f} °C; it has no cooler, so it cannot "
                   "hold a temperature below that.")
    return " ".join(out)


def pi_grid_text(grid: pd.DataFrame, Kp: float, Ki: float) -> str:
    """Notebook 01, section 3: the PI grid of :func:`tcu_lib.study.characterize.pi_gain_grid` in words, the
    defaults ``Kp``, ``Ki`` of the parameters cell among the other pairs."""
    iae = grid["IAE [K s]"]
    out = [f"The IAE spans {iae.min():.0f}-{iae.max():.0f} K s over the {len(grid)} pairs "
           f"({iae.max() / iae.min() - 1:.0%} between the lowest and the highest)."]
    here = grid[(grid.Kp == Kp) & (grid.Ki == Ki)]
    if len(here):
        r = here.iloc[0]
        rank = int((iae < r["IAE [K s]"]).sum()) + 1
        osc = int(r["oscillations"])
        out.append(f"The defaults (Kp = {Kp:g}, Ki = {Ki:g}) have the IAE of rank {rank} of {len(grid)} "
                   f"({r['IAE [K s]'] / iae.min() - 1:.1%} above the lowest), an overshoot of "
                   f"{r['overshoot [K]']:.2f} K (the grid: {grid['overshoot [K]'].min():.2f}-"
                   f"{grid['overshoot [K]'].max():.2f} K) and {osc} sign change{'s' if osc != 1 else ''} of "
                   "the error after settling.")
    for fixed, free, col, word in (("Kp", "Ki", "overshoot [K]", "overshoot"),
                                   ("Ki", "Kp", "input variation", "input variation")):
        value = Kp if fixed == "Kp" else Ki
        part = grid[grid[fixed] == value].sort_values(free)
        if len(part) > 1:
            out.append(f"At {fixed} = {value:g} the {word} {trend(part[col])} with {free}: "
                       + ", ".join(f"{v:.2f} at {g:g}"
                                   for g, v in zip(part[free], part[col], strict=True)) + ".")
    return " ".join(out)


# ---------------------------------------------------------------------------------------------- notebook 04
def _crossing(r: np.ndarray, net: np.ndarray) -> str | None:
    """Where a steady input changes from cooling (< 0) to heating (> 0) along ``r``, in words."""
    up = [i for i in range(len(r) - 1) if net[i] <= 0 < net[i + 1]]
    if len(up) != 1 or (net[:up[0] + 1] > 0).any() or (net[up[0] + 1:] <= 0).any():
        return None
    return f"between {r[up[0]]:g} and {r[up[0] + 1]:g} °C"


def equilibrium_text(eq_table: pd.DataFrame, names: Sequence[str]) -> str:
    """Notebook 04, section 1: where each model's economic equilibrium (eq. 15) heats and cools, against
    the simulated plant's steady duty (``eq_table``: the notebook's table, one row per reference)."""
    r = eq_table["r [degC]"].to_numpy(dtype=float)
    plant_net = (eq_table["plant u_heat"] - eq_table["plant u_cool"]).to_numpy(dtype=float)
    out = []
    for name in names:
        net = (eq_table[f"{name} u_heat"] - eq_table[f"{name} u_cool"]).to_numpy(dtype=float)
        if np.all(np.abs(net) < 1e-6):
            out.append(f"{name}: $u^{{eq}} = 0$ at every reference from {r[0]:g} to {r[-1]:g} °C.")
            continue
        where = _crossing(r, net)
        text = (f"{name}: its equilibrium cools below and heats above a temperature {where}" if where
                else f"{name}: its equilibrium input changes sign more than once or not at all over "
                     f"{r[0]:g}-{r[-1]:g} °C")
        if np.isfinite(plant_net).all():
            k = int(np.argmax(np.abs(net - plant_net)))
            text += (f"; it differs from the plant's steady duty by up to {abs(net[k] - plant_net[k]):.3f} "
                     f"(at {r[k]:g} °C)")
        out.append(text + ".")
    if np.isfinite(plant_net).all():
        where = _crossing(r, plant_net)
        if where:
            out.append(f"The plant itself cools below and heats above a temperature {where}.")
    return " ".join(out)


# ---------------------------------------------------------------------------------------------- notebook 02
def noise_models_text(rec: Mapping[str, Any]) -> str:
    """Notebook 02, section 5: where each fit puts the noise, the gains of the two filters, the test."""
    m, d = rec["filters"][MLE], rec["filters"][DEPLOYED]
    out = []
    r_word = (f"holds $R$ on its bound ({m['R']:.1e} K²)" if "R" in m["on_edge"]
              else f"gives $R$ = {m['R']:.3g} K²")
    out.append(f"The maximum-likelihood fit puts {m['q1']:.3g} K² per step into the random walk $q_1$ of "
               f"$x^1$ and {r_word} ($q_1/R$ = {m['q1/R']:.3g}); its filter's gain on $\\hat x^1$ is "
               f"{m['K1']:.2f}"
               + (", above 1: $\\hat x^1$ is then a differentiated copy of the noisy, 0.1 K-quantized "
                  "measurement." if round(m["K1"], 2) > 1 else "."))
    sensor = (rec.get("unit") or {}).get("sensor_variance_K2")
    out.append(f"The deployed filter (ALS): $R$ = {d['R']:.3g} K²"
               + (f" ({d['R'] / sensor:.2f} times the sensor's own noise and rounding)" if sensor else "")
               + f", $q_1$ = {d['q1']:.3g} K², $q_2$ = {d['q2']:.2g} K², $q_1/R$ = {d['q1/R']:.2f}, a gain "
                 "of "
               f"{d['K1']:.2f} on $\\hat x^1$.")
    lr = rec.get("loss_test")
    if lr is not None:
        verdict = ("rejects the paper's model at 5 %" + (" by far" if lr["p_value"] < 1e-6 else "")
                   if lr["rejects_5pct"] else "does not reject the paper's model at 5 %")
        out.append(f"The likelihood-ratio test of the heat-loss term {verdict} (statistic "
                   f"{lr['statistic']:.1f}, "
                   f"p = {lr['p_value']:.2g}).")
    out.append("The deployed model " + ("has the heat-loss term" if d["T_loss"] is not None
                                        else "keeps eq. (4) as in the paper")
               + f" (`deployed_structure=\"{rec['deployed_structure']}\"`).")
    return " ".join(out)


def whiteness_text(rec: Mapping[str, Any], band: float | None = None) -> str:
    """Notebook 02, section 5: the whiteness of each filter's normalized innovations on the validation
    experiment (``band``: the 95 % band of a white sequence in the holds, for the lags outside it)."""
    out = []
    white = rec.get("whiteness", {})
    for name, w in white.items():
        parts = []
        if _finite(w.get("std holds")):
            s = w["std holds"]
            parts.append(f"in the holds it {'over' if s < 1 else 'under'}-predicts its own errors (standard "
                         f"deviation {s:.2f})")
        s = w["std whole"]
        parts.append(f"on the whole experiment it {'over' if s < 1 else 'under'}-predicts them ({s:.2f})")
        rho = w.get("rho holds")
        if rho is not None and band is not None:
            out_lags = [j for j in range(1, len(rho)) if abs(rho[j]) > band]
            lags = join([str(j) for j in out_lags])
            parts.append(f"in the holds its autocorrelation at lag 1 is {rho[1]:+.2f}, lags outside the "
                         f"95 % band: {lags}")
        lb = [p for p in (w.get("Ljung-Box p whole"), w.get("Ljung-Box p holds")) if _finite(p)]
        white_word = "white by Ljung-Box at 5 %" if lb and min(lb) > 0.05 else "not white by Ljung-Box at 5 %"
        out.append(f"The {name} filter: " + "; ".join(parts) + f"; {white_word}.")
    if len(white) == 2:
        lbs = [[p for p in (w.get("Ljung-Box p whole"), w.get("Ljung-Box p holds")) if _finite(p)]
               for w in white.values()]
        both = all(lb and min(lb) <= 0.05 for lb in lbs)
        if both:
            out.append("Neither noise model makes the innovations white: the errors of eq. (4) are not a "
                       "random walk (on the ramps the temperature-dependent cooling gain of section 4, in "
                       "the holds steady offsets and colour).")
    return " ".join(out)


def hold_means_text(rec: Mapping[str, Any]) -> str:
    """Notebook 02, section 5: how far the holds' mean innovations are from zero, and what the centring of
    ALS does to :math:`q_1` of the paper's eq. (4)."""
    out = []
    for name, h in rec.get("hold_innovations", {}).items():
        out.append(f"{name}: the mean innovation of the {h['holds']} settled holds is up to "
                   f"{h['max_abs_mean_K']:.3f} K "
                   f"(median {h['median_abs_mean_K']:.3f} K), {h['holds_beyond_2_se']} of them more than two "
                   f"standard errors from zero (median |z| {h['median_abs_z']:.1f}).")
    c = rec.get("centring")
    if c:
        ratio = c["q1_uncentred"] / c["q1_centred"] if c["q1_centred"] > 0 else math.inf
        out.append("Without the centring, ALS books these means as process noise: $q_1$ of eq. (4) as in "
                   f"the paper {c['q1_uncentred']:.3g} K² instead of {c['q1_centred']:.3g} K² ({sig(ratio)} "
                   "times as much).")
    return " ".join(out)
