"""Speed of the economic MPC (tcu_lib.control, eqs. 14-18) in closed loop on the simulated TCU.

Everything is measured in this process, the chosen formulation and the paper-like baseline in the same run:

* plant: :class:`tcu_lib.plant.TCUPlant` (water unit), seed 1, started at rest at 40 degC;
  :func:`tcu_lib.loop.simulate.run_closed_loop` with the measured solve time as input delay and the paper's
  3 s budget (a slower tick is discarded and counted as an overrun);
* reference: 40 -> 52 -> 45 -> 60 -> 38 -> 50 -> 56 degC over 2400 s = 400 MPC ticks; the steps to 60 and to
  38 degC exceed what the heater and cooler cover in 30 steps, so the soft terminal constraint acts there;
* NNARX: the paper's architecture trained with :func:`tcu_lib.models.nnarx.train` (1500 epochs, seed 0) on PI
  data from the same plant (notebook 01's settings: two 2400 s training runs, one 1800 s validation run, seed
  0);
* linear model: eq. (4) with typical numbers of this unit, a = 0.4, b_h = 0.7 K, b_c = -2 K,
  Q = diag(1e-3, 1e-3) K^2, R = 0.01 K^2;
* rows: ``lifted`` (the default: lifted NNARX / condensed linear, hand-written derivatives, dual warm start,
  second guess after a target change, and for the NNARX the start heading for the target), ``lifted, compiled
  solver`` (the same problem and starts on :mod:`tcu_lib.control.compiled` instead of IPOPT; compared with the
  IPOPT row by the inputs at every second and the closed-loop costs; on two or more CPUs the starts known in
  advance run at once on threads, ``MPC(parallel_starts=None)``), ``lifted, compiled, sequential starts``
  (the same without the threads: the same plans, so the price of running the starts one after the
  other), ``lifted, single
  start`` (without that start: the price of the multi-start), ``lifted, CasADi derivatives`` (the same problem
  with CasADi's own automatic derivatives instead of :mod:`tcu_lib.control.lifted`), ``lifted, primal warm
  start`` (ablation), ``multiple shooting (paper-like)``: every state a variable, CasADi's own SX derivatives,
  the paper's primal warm start only; for the linear MPC also ``QP, hpipm`` and ``QP, qpOASES``: the same
  condensed problem handed to a QP solver (:mod:`tcu_lib.control.qp`), and ``QP, compiled``: the compiled
  interior-point QP solver of :mod:`tcu_lib.control.linear_qp`, all compared with the IPOPT row by the
  closed-loop costs (within 0.1 %: the plans differ along degenerate directions, and a 1e-4 difference moves a
  modulator pulse, so the inputs are not identical);
* columns: per tick, the logged ``solve_time`` (the whole tick: estimation, equilibrium, solve, which is what
  the 3 s budget sees) with median, p90, p99 and max, the median of ``MPC.solve`` alone, solver iterations,
  budget overruns, fallbacks, relaxed terminal constraints,
  the largest terminal multiplier of the feasible solves (the exact penalty needs rho = 1e4 above it), and
  the closed-loop cost of the paper's table (mean over t >= 600 s of (y - r)^2 and 50 (u_heat + u_cool)), the
  wall time of the whole closed loop (plant, modulator, estimator and MPC);
* peer: ``do-mpc`` (the same OCP and the same trained NNARX written in do-mpc, :mod:`dompc_peer`; installed by
  ``make bench`` into ``build/bench-site``, outside the study's environment; skipped with a note if absent);
* largest feasible steps (:func:`tcu_lib.control.largest_feasible_step`) of both models from 40 and 60 degC.

Targets: NN-MPC median <= 10 ms, p90 <= 25 ms, max <= 300 ms, no budget overrun, median at
least 5x below the paper-like formulation; linear MPC median <= 5 ms. The solver-speed targets (NN-MPC median
<= 1 ms, p99 <= 10 ms, max <= 30 ms, a 56-minute experiment in <= 1 s from the median of three closed
loops of the compiled row; linear MPC on a QP solver median <= 0.3 ms) are printed as checks too.
Timings on a shared machine vary by
10-20 % between runs; the ratios measured in one run are steadier.

Run: ``.venv/bin/python benchmarks/bench_mpc.py [--quick]`` (about 2 minutes; ``--quick``: 300 training
epochs and 900 s of closed loop, about 40 s, not recorded). Prints Markdown tables and records them
(:mod:`tcu_lib.perf`, ``benchmarks/results/``; ``--no-record``: print only).
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

import numpy as np
import pandas as pd
import torch
from dompc_peer import DoMPCController, import_do_mpc

from tcu_lib import perf
from tcu_lib.control import MPC, RHO, largest_feasible_step
from tcu_lib.control.starts import available_cpus
from tcu_lib.data import dataset, resample
from tcu_lib.events import Fallback
from tcu_lib.loop.references import BENCHMARK_STEPS
from tcu_lib.loop.simulate import run_closed_loop
from tcu_lib.models.linear import LinearModel
from tcu_lib.models.nnarx import train
from tcu_lib.plant import TCUPlant

REFERENCE = BENCHMARK_STEPS
LINEAR = LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01)
CONFIGS = {  # row label -> MPC keyword arguments
    "lifted (chosen)": {},
    "lifted, compiled solver": {"solver": "compiled"},
    "lifted, compiled, sequential starts": {"solver": "compiled", "parallel_starts": False},
    "lifted, single start": {"multi_start": False},
    "lifted, CasADi derivatives": {"derivatives": "casadi"},
    "lifted, primal warm start": {"dual_warm_start": False},
    "multiple shooting (paper-like)": {"formulation": "multiple_shooting", "dual_warm_start": False,
                                       "second_guess": False},
}
CONFIGS.update({"QP, hpipm": {"qp_solver": "hpipm"}, "QP, qpOASES": {"qp_solver": "qpoases"},
                "QP, compiled": {"qp_solver": "compiled"}})
#: Rows timed for the NN-MPC only (the linear MPC's problem is a convex QP with constant derivatives).
NN_ONLY = ("lifted, compiled solver", "lifted, compiled, sequential starts", "lifted, single start",
           "lifted, CasADi derivatives", "lifted, primal warm start")
#: Rows for the linear MPC only (its problem is a QP; the NNARX's is not).
LINEAR_ONLY = ("QP, hpipm", "QP, qpOASES", "QP, compiled")
#: Row of the peer toolbox (benchmarks/dompc_peer.py).
PEER = "do-mpc 5.1.2, same OCP"


def nnarx_model(epochs: int, echo=print):
    """The NNARX of the benchmark: PI data from the plant (notebook 01's settings), seeded training; its
    training time and validation error go to ``echo``."""
    refs, val = dataset.identification_references(0, 2, 2400, 1800, 30.0, 80.0, 120.0, 600.0)
    logs = dataset.collect("water", [*refs, val], dataset.experiment_seeds(0, 3), Kp=0.25, Ki=0.004)
    t0 = time.perf_counter()
    res = train(None, [resample(d) for d in logs[:2]], resample(logs[2]), max_epochs=epochs, seed=0,
                progress=False, input_bounds=(0.0, 1.0))
    rmse = float(np.sqrt(res.summary["val_free_run"]) * float(res.model.y_scale[0]))
    echo(f"NNARX: {epochs} epochs in {time.perf_counter() - t0:.1f} s, validation free-run RMSE "
         f"{rmse:.2f} K")
    return res.model


def closed_loop(model, kwargs: dict, duration: int, factory=MPC) -> dict:
    """One closed-loop run of ``factory(model, **kwargs)``; statistics of the MPC ticks."""
    t_build = time.perf_counter()
    mpc = factory(model, **kwargs)
    t_build = time.perf_counter() - t_build
    t_loop = time.perf_counter()
    log = run_closed_loop(TCUPlant(seed=1, T0=40.0), mpc, REFERENCE, duration, delay="measured", budget_s=3.0)
    t_loop = time.perf_counter() - t_loop
    ticks = log[log.t % mpc.period_s == 0]
    st = 1e3 * ticks.solve_time.to_numpy()
    feasible = ticks[(ticks.success == 1.0) & (ticks.terminal_relaxed == 0.0)]
    late = log[log.t >= 600.0]
    return {"ticks": len(ticks), "median": np.median(st), "p90": np.percentile(st, 90),
            "p99": np.percentile(st, 99), "max": st.max(),
            "solve_med": 1e3 * float(ticks.ipopt_time.median()),
            "it_med": np.median(ticks.iterations), "it_max": ticks.iterations.max(),
            "overruns": int((ticks.fallback.to_numpy() & Fallback.BUDGET_OVERRUN != 0).sum()),
            "fallbacks": int((ticks.fallback != 0).sum()), "relaxed": int(ticks.terminal_relaxed.sum()),
            "lam_max": float(feasible.lam_terminal.max()),
            "tracking": float(((late.T_feed - late.r) ** 2).mean()),
            "energy": float((50.0 * (late.u_heat + late.u_cool)).mean()), "build_s": t_build,
            "loop_s": t_loop, "u": log[["u_heat", "u_cool"]].to_numpy()}


def peer_agreement(model) -> tuple[float, float]:
    """do-mpc solves the same OCP: its first plan from rest at 5 (state, reference) pairs against the chosen
    MPC's (IPOPT tol 1e-10); (max |u difference|, max relative difference of the stage costs of eq. 16a).
    The l1 terminal penalty is left out of the comparison: do-mpc's IPOPT relaxes bounds by 1e-8, which
    leaves terminal violations of a few 1e-6 K, times rho = 1e4."""
    du, dj = 0.0, 0.0
    for T, r in ((40.0, 45.0), (50.0, 47.0), (45.0, 52.0), (60.0, 56.0), (40.0, 55.0)):
        peer = DoMPCController(model)
        x = peer.ref.equilibrium(T).x
        peer.step(x, r)
        U = np.array([np.array(peer.mpc.opt_x_num["_u", k, 0]).ravel() for k in range(peer.horizon)])
        ours = MPC(model, tol=1e-10)
        sol = ours.solve(x, r)
        eq = ours.equilibrium(r)
        p = ours.ocp.param(x, r, eq.x, ours.rho, 1.0)
        stage = [float(ours.ocp.evaluate(ours.ocp.guess(x, plan, eq, False), p)[2])
                 for plan in (U, sol.u_plan)]
        du = max(du, float(np.abs(U - sol.u_plan).max()))
        dj = max(dj, abs(stage[0] / stage[1] - 1.0))
    return du, dj


def quick_settings(description: str) -> tuple[argparse.Namespace, int, int]:
    """The command line of the NN-MPC benchmarks (``--quick``, and :func:`tcu_lib.perf.add_arguments`),
    torch on one thread: (arguments, closed-loop duration [s], NNARX training epochs)."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--quick", action="store_true", help="300 training epochs, 900 s of closed loop "
                    "(not recorded)")
    args = perf.add_arguments(ap).parse_args()
    torch.set_num_threads(1)
    return args, 900 if args.quick else int(REFERENCE.duration), 300 if args.quick else 1500


COLUMNS = {  # column of the timing table -> (key of closed_loop's statistics, format)
    "controller": ("controller", ""), "formulation": ("formulation", ""), "ticks": ("ticks", "d"),
    "median [ms]": ("median", ".2f"), "p90 [ms]": ("p90", ".1f"), "p99 [ms]": ("p99", ".1f"),
    "max [ms]": ("max", ".1f"), "solve median [ms]": ("solve_med", ".2f"),
    "iterations median": ("it_med", ".0f"), "iterations max": ("it_max", ".0f"),
    "overruns": ("overruns", "d"), "fallbacks": ("fallbacks", "d"), "relaxed": ("relaxed", ".0f"),
    "max abs lambda_term (feasible)": ("lam_max", ".0f"), "tracking [K^2]": ("tracking", ".2f"),
    "energy": ("energy", ".2f"), "build [s]": ("build_s", ".2f"), "closed loop [s]": ("loop_s", ".2f"),
}


def main() -> None:
    args, duration, epochs = quick_settings(__doc__.splitlines()[0])
    quick = args.quick
    rep = perf.Report("mpc", "Economic MPC in closed loop (tcu_lib.control, eqs. 14-18)", args,
                      record=not quick)
    cores = available_cpus()
    omp = os.environ.get("OMP_NUM_THREADS", "unset")
    rep.note(f"{cores} cores available, OMP_NUM_THREADS={omp}, closed loop {duration} s = "
             f"{duration // 6} MPC ticks, plant seed 1")
    nn = nnarx_model(epochs, rep.note)

    rows = []
    for mname, model in (("NN-MPC", nn), ("linear MPC", LINEAR)):
        for label, kwargs in CONFIGS.items():
            if (mname == "linear MPC" and label in NN_ONLY) or (mname == "NN-MPC" and label in LINEAR_ONLY):
                continue  # NN_ONLY: ablations of the NNARX problem; LINEAR_ONLY: QP solvers
            rows.append({"controller": mname, "formulation": label, **closed_loop(model, kwargs, duration)})
            r = rows[-1]
            print(f"  {mname:10s} {label:32s} median {r['median']:6.1f} ms  max {r['max']:6.1f} ms",
                  flush=True)
    have_peer = import_do_mpc() is not None
    if have_peer:
        with warnings.catch_warnings():  # do-mpc applies numpy functions to CasADi symbols (its own code)
            warnings.simplefilter("ignore", FutureWarning)
            rows.append({"controller": "NN-MPC", "formulation": PEER, **closed_loop(nn, {}, duration,
                                                                                      DoMPCController)})
        print(f"  NN-MPC     {PEER:32s} median {rows[-1]['median']:6.1f} ms  max {rows[-1]['max']:6.1f} ms")
    else:
        rep.note(f"{PEER}: not installed (make bench puts it into build/bench-site); row skipped")
    df = pd.DataFrame(rows)

    rep.table("Closed-loop MPC timing (per 6 s tick: estimation and `MPC.step`)", list(COLUMNS),
              [[r[key] for key, _ in COLUMNS.values()] for r in rows], [f for _, f in COLUMNS.values()])

    def pick(c, f):
        return df[(df.controller == c) & (df.formulation == f)].iloc[0]

    nn_c, nn_b = pick("NN-MPC", "lifted (chosen)"), pick("NN-MPC", "multiple shooting (paper-like)")
    li_c, li_b = pick("linear MPC", "lifted (chosen)"), pick("linear MPC", "multiple shooting (paper-like)")
    nn_ad = pick("NN-MPC", "lifted, CasADi derivatives")
    nn_x = pick("NN-MPC", "lifted, compiled solver")
    du_x = float(np.abs(nn_x["u"] - nn_c["u"]).max())
    cost_x = max(abs(nn_x["tracking"] / nn_c["tracking"] - 1.0), abs(nn_x["energy"] / nn_c["energy"] - 1.0))
    # the 56-minute target from the median of three closed loops of the compiled row (its own and two more
    # right now): one loop is a single draw of this machine's speed, which drifts by 10-50 % within minutes
    loops = [float(nn_x["loop_s"])] + [closed_loop(nn, CONFIGS["lifted, compiled solver"], duration)["loop_s"]
                                       for _ in range(2)]
    per_56 = float(np.median(loops)) * 3360.0 / duration
    ratio = {k: nn_c[k] / nn_x[k] for k in ("median", "p90", "p99", "max")}
    rep.ratio("compiled solver against IPOPT (NN-MPC, lifted)", ratio["median"], "median tick, IPOPT / "
              "compiled solver, the same OCP, each in its own closed loop", ".1f")
    rep.note(f"compiled solver against IPOPT: p90 {ratio['p90']:.1f}x, p99 {ratio['p99']:.1f}x, max "
             f"{ratio['max']:.1f}x faster; closed-loop inputs within {du_x:.1e} of IPOPT's at every second, "
             f"costs within {100 * cost_x:.4f} %; the whole closed loop {nn_x['loop_s']:.2f} s against "
             f"{nn_c['loop_s']:.2f} s; the compiled row's loop three times: "
             f"{', '.join(f'{t:.2f}' for t in loops)} s for {duration} s, the median {per_56:.2f} s per "
             "56 minutes of Table 1's experiment")
    nn_s = pick("NN-MPC", "lifted, compiled, sequential starts")
    rep.ratio("sequential against parallel starts (compiled solver)", nn_s["median"] / nn_x["median"],
              "median tick, starts one after the other / starts on threads", ".2f")
    same_u = bool(np.array_equal(nn_s["u"], nn_x["u"]))
    rep.note(f"parallel starts (compiled solver): sequential / parallel p90 "
             f"{nn_s['p90'] / nn_x['p90']:.2f}x, p99 {nn_s['p99'] / nn_x['p99']:.2f}x, max "
             f"{nn_s['max'] / nn_x['max']:.2f}x; inputs identical: {same_u} (the loop's input delay is the "
             "measured tick, so a faster tick may move a pulse)")
    nn_1 = pick("NN-MPC", "lifted, single start")
    rep.ratio("price of the start heading for the target (NN-MPC)", nn_c["median"] / nn_1["median"],
              "median tick, chosen / single start", ".2f")
    rep.note(f"price of the start heading for the target: p90 {nn_c['p90'] / nn_1['p90']:.2f}x, max "
             f"{nn_c['max'] / nn_1['max']:.2f}x of the single start")
    ratio_nn = rep.ratio("paper-like against chosen, NN-MPC", nn_b["median"] / nn_c["median"],
                         "median tick, multiple shooting (paper-like) / lifted (chosen)", ".1f")
    rep.ratio("paper-like against chosen, linear MPC", li_b["median"] / li_c["median"],
              "median tick, multiple shooting (paper-like) / lifted (chosen)", ".1f")
    rep.ratio("CasADi derivatives against hand-written (NN-MPC, lifted)", nn_ad["median"] / nn_c["median"],
              "median tick, CasADi's derivatives / tcu_lib.control.lifted's", ".2f")
    rep.note(f"CasADi derivatives / hand-written: p90 {nn_ad['p90'] / nn_c['p90']:.2f}x, max "
             f"{nn_ad['max'] / nn_c['max']:.2f}x")
    if have_peer:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            peer_du, peer_dj = peer_agreement(nn)
        rep.note(f"do-mpc and the chosen MPC on the same OCP, first plans from 5 states: max |u difference| "
                 f"{peer_du:.1e}, stage costs within {peer_dj:.1e} relative")
        peer = pick("NN-MPC", PEER)
        ratio_peer_x = rep.ratio("do-mpc against the compiled solver (NN-MPC)",
                                 peer["median"] / nn_x["median"], "median tick, do-mpc / compiled solver",
                                 ".1f")
        rep.ratio("do-mpc against chosen (NN-MPC)", peer["median"] / nn_c["median"],
                  "median tick, do-mpc / lifted (chosen, IPOPT)", ".1f")
        rep.note(f"do-mpc against the compiled solver: p90 {peer['p90'] / nn_x['p90']:.1f}x, max "
                 f"{peer['max'] / nn_x['max']:.1f}x; against the chosen: p90 "
                 f"{peer['p90'] / nn_c['p90']:.1f}x, max {peer['max'] / nn_c['max']:.1f}x; closed-loop "
                 f"costs: do-mpc {peer['tracking']:.2f} + {peer['energy']:.2f}, chosen "
                 f"{nn_c['tracking']:.2f} + {nn_c['energy']:.2f}")
    qp_rows = {f: pick("linear MPC", f) for f in LINEAR_ONLY}
    qp_dev = {}
    for f, q in qp_rows.items():
        qp_dev[f] = max(abs(q["tracking"] / li_c["tracking"] - 1.0), abs(q["energy"] / li_c["energy"] - 1.0))
        rep.ratio(f"linear MPC, {f} against IPOPT", li_c["median"] / q["median"],
                  f"median tick, IPOPT (lifted) / {f}", ".2f")
        rep.note(f"linear MPC, {f}: median {q['median']:.2f} against IPOPT's {li_c['median']:.2f} ms; "
                 f"MPC.solve alone {q['solve_med']:.2f} against {li_c['solve_med']:.2f} ms; closed-loop "
                 f"costs within {100 * qp_dev[f]:.3f} % of IPOPT's")
    best_qp = min(qp_rows.values(), key=lambda q: q["median"])

    steps = []
    for mname, model in (("NNARX", nn), ("linear", LINEAR)):
        mpc = MPC(model)
        for T in (40.0, 60.0):
            up, down = (largest_feasible_step(mpc, T, d, tol=0.05).step for d in (1, -1))
            steps.append((mname, T, up, down))
    rep.table("Largest step the hard terminal equality allows (horizon 30 x 6 s)",
              ["model", "from [degC]", "up [K]", "down [K]"], steps, ["", ".0f", ".2f", ".2f"])

    checks = [("NN-MPC median <= 10 ms", nn_c["median"] <= 10.0),
              ("NN-MPC p90 <= 25 ms", nn_c["p90"] <= 25.0),
              ("NN-MPC max <= 300 ms", nn_c["max"] <= 300.0),
              ("NN-MPC no budget overrun", nn_c["overruns"] == 0),
              ("NN-MPC median >= 5x faster than paper-like", ratio_nn >= 5.0),
              ("linear MPC median <= 5 ms", li_c["median"] <= 5.0),
              (f"rho = {RHO:g} above the terminal multipliers of feasible solves",
               max(nn_c["lam_max"], li_c["lam_max"]) < RHO),
              *([] if quick else [  # quick: 300 s of costs, too short for a 0.1 % comparison
                  ("linear MPC on a QP solver: closed-loop costs within 0.1 % of IPOPT's",
                   max(qp_dev.values()) <= 1e-3)]),
              ("solver speed: NN-MPC (compiled solver) median <= 1 ms", nn_x["median"] <= 1.0),
              ("solver speed: NN-MPC (compiled solver) p99 <= 10 ms", nn_x["p99"] <= 10.0),
              ("solver speed: NN-MPC (compiled solver) max <= 30 ms", nn_x["max"] <= 30.0),
              ("solver speed: compiled solver's closed-loop costs within 0.1 % of IPOPT's", cost_x <= 1e-3),
              ("solver speed: a 56-minute NN-MPC experiment in <= 1 s (compiled solver, median of 3 loops)",
               per_56 <= 1.0),
              (f"solver speed: linear MPC on a QP solver median <= 0.3 ms ({best_qp['formulation']})",
               best_qp["median"] <= 0.3),
              *([("do-mpc solves the same OCP (first plans within 1e-5)", peer_du <= 1e-5),
                 ("solver speed: NN-MPC (compiled solver) median >= 30x faster than do-mpc",
                  ratio_peer_x >= 30.0)] if have_peer
                else [])]
    print()
    for name, ok in checks:
        rep.check(name, ok)
    rep.finish()

if __name__ == "__main__":
    main()
