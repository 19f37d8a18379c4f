"""The compiled NN-MPC solver (tcu_lib.control.compiled) against IPOPT at identical states.

bench_mpc.py runs each solver in its own closed loop; there the two loops part as soon as one tick picks
another local optimum of the nonconvex NNARX problem, and every later tick compares different states. Here
IPOPT's MPC (the study's default) drives the benchmark's closed loop, and at every tick two compiled-solver
MPCs solve at the same state with the same reference:

* ``same start``: warm-started from IPOPT's previous solution (the same primal-dual point IPOPT starts
  from), so any difference is the solvers';
* ``own chain``: warm-started from its own previous solution, as in its own closed loop.

Printed: how often the plans agree (max |u difference| <= 1e-6); where they do not, whether the costs
are equal (to 1e-9 relative: the problem has flat directions) or which solver found the lower one; the
iteration counts of the ticks solved by one warm solve (both solvers), with the compiled solver's stalled
warm starts (``/cold`` retries) and IPOPT fallbacks. NNARX and plant as in bench_mpc.py (1500 epochs,
seed 0; plant seed 1).

Run: ``.venv/bin/python benchmarks/bench_compiled.py [--quick]`` (about 1 minute; ``--quick``: 300 epochs,
900 s, not recorded). Prints a Markdown table and records it (:mod:`tcu_lib.perf`, ``benchmarks/results/``;
``--no-record``: print only).
"""

from __future__ import annotations

from collections import Counter

import numpy as np
from bench_mpc import REFERENCE, nnarx_model, quick_settings

from tcu_lib import perf
from tcu_lib.control import MPC
from tcu_lib.loop.simulate import run_closed_loop
from tcu_lib.plant import TCUPlant

WARM = ("shifted+dual",)


def twin_run(model, duration: int) -> list[dict]:
    """IPOPT drives the loop; per tick the two compiled MPCs solve alongside (module docstring)."""
    ipopt, same, own = MPC(model), MPC(model, solver="compiled"), MPC(model, solver="compiled")
    rows: list[dict] = []
    solve = ipopt.solve

    def alongside(x, r, **kw):
        same._warm = ipopt._warm  # the warm start IPOPT is about to use (None after a failure)
        s_same, s_own = same.solve(x, r, **kw), own.solve(x, r, **kw)
        s_ip = solve(x, r, **kw)
        rows.append({"ipopt": s_ip, "same": s_same, "own": s_own})
        return s_ip

    ipopt.solve = alongside  # type: ignore[method-assign]
    run_closed_loop(TCUPlant(seed=1, T0=40.0), ipopt, REFERENCE, duration, delay="measured", budget_s=3.0)
    return rows


def summary(rows: list[dict], key: str) -> dict:
    """Agreement with IPOPT and iteration counts of the compiled MPC ``key`` ("same" or "own")."""
    agree = lower = higher = level = 0
    gaps = []
    for row in rows:
        a, b = row["ipopt"], row[key]
        gap = (b.nlp_objective - a.nlp_objective) / (1.0 + abs(a.nlp_objective))
        if float(np.max(np.abs(a.u_plan - b.u_plan))) <= 1e-6:
            agree += 1
        elif abs(gap) <= 1e-9:  # another plan of the same cost (the problem has flat directions)
            level += 1
        elif gap < 0.0:
            lower += 1
        else:
            higher += 1
        if abs(gap) > 1e-9:
            gaps.append(b.nlp_objective / a.nlp_objective - 1.0)
    warm = [(r["ipopt"].iterations, r[key].iterations) for r in rows
            if r["ipopt"].starts == WARM and r[key].starts == WARM]
    it_ip, it_c = (np.array(v) for v in zip(*warm, strict=True))
    starts = Counter(s for r in rows for s in r[key].starts)
    return {"ticks": len(rows), "agree": agree, "lower": lower, "higher": higher, "level": level,
            "gap": 100.0 * float(np.mean(gaps)) if gaps else 0.0, "warm": len(warm),
            "ip_med": np.median(it_ip), "ip_mean": it_ip.mean(), "c_med": np.median(it_c),
            "c_mean": it_c.mean(), "c_max": it_c.max(), "same_count": int((it_ip == it_c).sum()),
            "stalled": sum(n for s, n in starts.items() if s.endswith("/cold")),
            "ipopt_fallbacks": sum(n for s, n in starts.items() if s.endswith("/ipopt"))}


def main() -> None:
    args, duration, epochs = quick_settings(__doc__.splitlines()[0])
    rep = perf.Report("compiled", "The compiled NN-MPC solver against IPOPT at identical states", args,
                      record=not args.quick)
    model = nnarx_model(epochs, rep.note)
    rows = twin_run(model, duration)
    table = []
    for key, label in (("same", "IPOPT's previous solution"), ("own", "its own previous solution")):
        s = summary(rows, key)
        table.append((label, s["agree"], s["level"], s["lower"], s["higher"], s["gap"], s["warm"],
                      s["ip_med"], s["ip_mean"], s["c_med"], s["c_mean"], s["c_max"], s["same_count"],
                      s["stalled"], s["ipopt_fallbacks"]))
    rep.table(f"Compiled solver against IPOPT at IPOPT's closed-loop states ({len(rows)} ticks)",
              ["compiled warm start", "plans agree (1e-6)", "other plan, same cost (1e-9)",
               "compiled lower cost", "compiled higher cost", "mean cost difference there [%]",
               "ticks with one warm solve", "IPOPT iterations median", "IPOPT mean", "compiled median",
               "compiled mean", "compiled max", "same count", "stalled warm starts", "IPOPT fallbacks"],
              table, ["", "d", "d", "d", "d", "+.3f", "d", ".0f", ".2f", ".0f", ".2f", "d", "d", "d", "d"])
    rep.finish()

if __name__ == "__main__":
    main()
