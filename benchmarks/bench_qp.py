"""The linear MPC's QP (eq. 16 with eq. 4) on every QP solver of CasADi's ``conic`` interface and on ours.

Why the linear MPC's tick stayed above 0.3 ms on CasADi's QP solvers: this benchmark times the QP alone, with
the problem's constant matrices built once and handed to the solver directly on numpy buffers
(:class:`tcu_lib.control.fastcall.BufferedFunction`; hpipm by a plain call, as it returns wrong plans
behind a reused buffer), which is the least any route through CasADi can cost; beside them the compiled
interior-point solver of :mod:`tcu_lib.control.linear_qp`, which keeps the constant matrices between calls.
Problems: the 400 ticks of ``bench_mpc.py``'s linear closed loop (its model, plant seed 1, reference, on
``MPC(qp_solver="qpoases")``), each (state, reference, equilibrium) recorded and solved again here in the
loop's order, so that a solver that hot-starts from the previous problem does so as in the loop.

Rows, all in this process:

* ``MPC path (qpsol, qpOASES)``: the baseline, the call ``MPC(qp_solver="qpoases")`` makes each tick
  (CasADi's ``qpsol`` of the NLP: the matrices evaluated from the NLP's expressions every call; numpy
  buffers in and out);
* ``MPC path, plain call``: the same ``qpsol`` called the ordinary way (numpy -> DM -> numpy, as the MPC did
  before the buffers): the price of CasADi's conversions;
* ``compiled (linear_qp, MPC path)``: ``MPC(qp_solver="compiled")``'s solver as each tick calls it (a cold
  start from an all-zero guess, pushed into the box);
* ``condensed, <solver>``: the same condensed QP in the 60 inputs and 4 terminal slacks, with H and A
  evaluated once (H is constant; only the gradient and the terminal rows' bounds depend on the tick):
  qpOASES (active set), hpipm (interior point, dense; a plain call), DAQP (dual active set; H is only
  semidefinite, rank 30 in 60 inputs, so DAQP needs its proximal iterations, ``eps_prox`` 1e-4), OSQP and
  PROXQP (first-order / proximal; tolerances 1e-9);
* ``stagewise, hpipm``: the problem with the states as variables in HPIPM's stage order
  ``[x_0, u_0, x_1, u_1, ..., x_Np]`` (slacks as extra inputs of the last stage, the terminal rows as that
  stage's constraints), so that HPIPM's Riccati recursion exploits the horizon's structure.

Why qpOASES takes what it takes: in most of these solves the hot start changes no working set at all (qpOASES'
iteration count is its number of working-set changes), and still the call costs about as much as a solve
that changes several. CasADi's qpOASES interface hands the Hessian and the constraint matrix over at every
call and hot-starts qpOASES' ``SQProblem`` with them, which sets its factorisations up again from the new
matrices each time, although here both never change; a ``conic`` function has no call that passes only the
vectors of a QP whose matrices stay fixed. The benchmark prints how many solves changed no working set and
the time qpOASES' own statistics report inside qpOASES, against the whole call.

Columns: median / p90 / max time per solve [ms], iterations (median / max; qpOASES: working-set changes;
n/a where the interface reports none), solves reported successful, the largest deviation of
eq. (16)'s objective (stage cost plus l1 penalty, evaluated by ``OCP.evaluate`` at the returned plan)
relative to IPOPT's at tol 1e-10 from the same problem, and the largest residual of the soft terminal rows
:math:`|x_{N_p} - x^{eq} - (s^+ - s^-)|` with :math:`x_{N_p}` simulated from the returned inputs (a plan
that cheats on the terminal constraint would look cheap).

Run: ``.venv/bin/python benchmarks/bench_qp.py [--quick]`` (about a minute; ``--quick``: the first 100 ticks).
Prints a Markdown table and the ratios against the baseline row and records them (:mod:`tcu_lib.perf`,
``benchmarks/results/``; ``--no-record`` or ``--quick``: print only).
"""

from __future__ import annotations

import argparse
import time

import casadi as ca
import numpy as np
from bench_mpc import LINEAR, REFERENCE

from tcu_lib import perf
from tcu_lib.control import MPC
from tcu_lib.control.cost import stage_cost
from tcu_lib.control.fastcall import BufferedFunction
from tcu_lib.control.qp import quiet_stdout
from tcu_lib.loop.simulate import run_closed_loop
from tcu_lib.plant import TCUPlant

#: conic solvers of the condensed problem and their options (silent; tight tolerances where they have them)
CONDENSED = {
    "qpoases": {"printLevel": "none"},
    "hpipm": {},
    "daqp": {"daqp": {"eps_prox": 1e-4}},
    "osqp": {"osqp": {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 100000}},
    "proxqp": {},
}


def recorded_problems(n: int) -> tuple[MPC, list[tuple[np.ndarray, float, object]]]:
    """The linear MPC of bench_mpc and (state, reference, equilibrium) of its first n closed-loop ticks."""
    mpc = MPC(LINEAR, qp_solver="qpoases")
    probs = []
    solve = mpc.solve

    def recording(x, r, **kw):
        sol = solve(x, r, **kw)
        probs.append((np.array(x, dtype=float), float(r), sol.equilibrium))
        return sol

    mpc.solve = recording  # type: ignore[method-assign]
    run_closed_loop(TCUPlant(seed=1, T0=40.0), mpc, REFERENCE, int(REFERENCE.duration))
    mpc.solve = solve  # type: ignore[method-assign]
    return mpc, probs[:n]


def condensed_data(mpc: MPC):
    """H, A (CasADi DM, evaluated once) and a function p -> (gradient at w = 0, constraints at w = 0)."""
    nlp = mpc.ocp.nlp
    w, p = nlp["x"], nlp["p"]
    H, grad = ca.hessian(nlp["f"], w)
    zero = ca.DM.zeros(w.shape)
    at_zero = ca.Function("at_zero", [p], [ca.substitute(grad, w, zero), ca.substitute(nlp["g"], w, zero)])
    # H and A are constant for the stage-cost weight w = 1 (the MPC's): any other parameters will do
    p1 = mpc.ocp.param(np.zeros(mpc.m.nx), 0.0, np.zeros(mpc.m.nx), mpc.rho, 1.0)
    A = ca.jacobian(nlp["g"], w)
    return ca.DM(ca.Function("H", [p], [H])(p1)), ca.DM(ca.Function("A", [p], [A])(p1)), at_zero


def stagewise(mpc: MPC):
    """Eq. (16) with the states as variables in HPIPM's stage order; returns (H, A, at_zero, bounds, plan,
    options) with ``bounds(x0) -> (lbx, ubx)``, ``plan(w) -> condensed w`` (inputs and slacks) and the
    stage sizes as the interface's options."""
    m, Np, nx, nu = mpc.m, mpc.horizon, mpc.m.nx, 2
    p = ca.SX.sym("p", mpc.ocp.np_)
    r, x_eq, rho, wc = p[nx], p[nx + 1:2 * nx + 1], p[2 * nx + 1], p[2 * nx + 2]
    X = [ca.SX.sym(f"x{k}", nx) for k in range(Np + 1)]
    U = [ca.SX.sym(f"u{k}", nu) for k in range(Np)]
    sp, sm = ca.SX.sym("sp", nx), ca.SX.sym("sm", nx)
    v, g, cost = [], [], 0
    for k in range(Np):
        v += [X[k], U[k]] + ([sp, sm] if k == Np - 1 else [])
        cost += stage_cost(m.g(X[k]), U[k], r, mpc.lam)  # eq. (14)
        g.append(m.f(X[k], U[k]) - X[k + 1])  # gap_k
    g.append(m.f(X[Np - 1], U[Np - 1]) - x_eq - sp + sm)  # the last stage's rows: x_Np - x_eq = s+ - s-
    v.append(X[Np])
    # the constraint order HPIPM reads: gap_0 .. gap_{Np-1}, then the rows of stage Np-1
    w, gv = ca.vertcat(*v), ca.vertcat(*g)
    f = wc * cost + rho * (ca.sum1(sp) + ca.sum1(sm))
    H, grad = ca.hessian(f, w)
    zero = ca.DM.zeros(w.shape)
    p1 = mpc.ocp.param(np.zeros(nx), 0.0, np.zeros(nx), mpc.rho, 1.0)
    Hn = ca.DM(ca.Function("H", [p], [H])(p1))
    An = ca.DM(ca.Function("A", [p], [ca.jacobian(gv, w)])(p1))
    at_zero = ca.Function("at_zero", [p], [ca.substitute(grad, w, zero), ca.substitute(gv, w, zero)])
    opts = {"N": Np, "nx": [nx] * (Np + 1), "nu": [nu] * (Np - 1) + [nu + 2 * nx, 0],
            "ng": [0] * (Np - 1) + [nx, 0]}
    stage = nx + nu

    def bounds(x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = [], []
        for k in range(Np):
            lo += list(x0) if k == 0 else [-np.inf] * nx  # x_0 = x (16b) as equal bounds
            hi += list(x0) if k == 0 else [np.inf] * nx
            lo += [0.0] * nu  # (16d)
            hi += list(m.u_max)
        lo += [0.0] * 2 * nx + [-np.inf] * nx  # slacks >= 0, x_Np free
        hi += [np.inf] * 3 * nx
        return np.array(lo), np.array(hi)

    def plan(wv: np.ndarray) -> np.ndarray:
        Uv = np.concatenate([wv[k * stage + nx:k * stage + stage] for k in range(Np)])
        s = wv[Np * stage:Np * stage + 2 * nx]
        return np.concatenate([Uv, s])

    return Hn, An, at_zero, bounds, plan, opts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the first 100 ticks")
    args = perf.add_arguments(ap).parse_args()
    n = 100 if args.quick else 400
    rep = perf.Report("qp", "The linear MPC's QP alone, on CasADi's QP solvers and on the compiled one", args,
                      record=not args.quick)
    mpc, probs = recorded_problems(n)
    ocp = mpc.ocp
    params = [ocp.param(x, r, eq.x, mpc.rho, 1.0) for x, r, eq in probs]
    bounds = [ocp.bounds(False, eq) for _, _, eq in probs]
    ref = MPC(LINEAR, tol=1e-10)
    J_ref = np.array([ref.solve(x, r, x_eq=eq, initial="cold").nlp_objective for x, r, eq in probs])

    sp, sm = ocp.V.slices["sp"], ocp.V.slices["sm"]

    def objective(w: np.ndarray, k: int) -> tuple[float, float]:
        """(objective of eq. 16, largest residual of the soft terminal rows) of the plan w."""
        _, x_N, stage, penalty = ocp.evaluate(w, params[k])
        res = np.array(x_N).ravel() - probs[k][2].x - (w[sp] - w[sm])
        return float(stage) + float(penalty), float(np.abs(res).max())

    rows = []

    def record(label: str, times: list[float], ok: list[bool], J: list[tuple[float, float]],
               iters: list[int]) -> None:
        t = 1e3 * np.array(times)
        obj, res = np.array(J).T
        dev = np.abs(obj - J_ref) / (1.0 + np.abs(J_ref))
        rows.append({"row": label, "median": np.median(t), "p90": np.percentile(t, 90), "max": t.max(),
                     "it_med": float(np.median(iters)), "it_max": int(np.max(iters)),
                     "ok": int(np.sum(ok)), "dev": float(np.nanmax(np.where(np.isfinite(dev), dev, np.inf))),
                     "res": float(np.nanmax(np.where(np.isfinite(res), res, np.inf)))})
        print(f"  {label:32s} median {rows[-1]['median']:.3f} ms", flush=True)

    # baseline: the MPC's own qpsol of the NLP, as each tick calls it (numpy buffers); then the same qpsol
    # called the plain way, on a solver of its own (its own memory, never called yet)
    for label, qp in (("MPC path (qpsol, qpOASES)", MPC(LINEAR, qp_solver="qpoases")._solver_cold),
                      ("MPC path, plain call", MPC(LINEAR, qp_solver="qpoases")._solver_cold.function),
                      ("compiled (linear_qp, MPC path)", MPC(LINEAR, qp_solver="compiled")._solver_cold)):
        times, ok, J, iters = [], [], [], []
        with quiet_stdout():  # qpOASES' banner at the plain function's first solve
            for k, (lbx, ubx) in enumerate(bounds):
                t0 = time.perf_counter()
                sol = qp(x0=np.zeros(ocp.V.n), p=params[k], lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0)
                times.append(time.perf_counter() - t0)
                st = qp.stats()
                ok.append(bool(st["success"]))
                iters.append(int(st["iter_count"]))
                J.append(objective(np.array(sol["x"]).ravel(), k))
        record(label, times, ok, J, iters)

    H, A, at_zero = condensed_data(mpc)
    qpoases_inside, qpoases_changes = np.array([np.nan]), np.array([-1])  # set by the qpOASES row below
    Hn, An = np.array(H), np.array(A)  # full matrices, zero outside the patterns the solvers are built with
    data = [[np.array(v).ravel() for v in at_zero(pk)] for pk in params]
    for name, opts in CONDENSED.items():
        with quiet_stdout():
            conic = ca.conic(f"bench_{name}", name, {"h": H.sparsity(), "a": A.sparsity()},
                             {"print_time": False, "error_on_fail": False, **opts})
            S, h, a = (conic, H, A) if name == "hpipm" else (BufferedFunction(conic), Hn, An)
            times, ok, J, iters, inside = [], [], [], [], []
            for k, ((q, c0), (lbx, ubx)) in enumerate(zip(data, bounds, strict=True)):
                t0 = time.perf_counter()
                out = S(h=h, a=a, g=q, lbx=lbx, ubx=ubx, lba=-c0, uba=-c0)
                times.append(time.perf_counter() - t0)
                st = S.stats()
                ok.append(bool(st["success"]))
                iters.append(int(st.get("iter_count", -1)))
                # the plugin's own time, summed over the calls of this buffer's memory (CasADi 3.8)
                if name == "qpoases" and st.get("n_call_solver") != k + 1:
                    raise RuntimeError(f"bench_qp: {name}'s statistics do not sum over the calls "
                                       f"(n_call_solver {st.get('n_call_solver')} at call {k + 1}): the time "
                                       f"inside it is unknown")
                inside.append(float(st.get("t_wall_solver", np.nan)))
                J.append(objective(np.array(out["x"]).ravel(), k))
        record(f"condensed, {name}", times, ok, J, iters)
        if name == "qpoases":  # where qpOASES' time goes (module notes)
            qpoases_inside = 1e3 * np.diff(inside, prepend=0.0)
            qpoases_changes = np.array(iters)

    Hs, As, at_zero_s, bounds_s, plan, opts = stagewise(mpc)
    times, ok, J, statuses, iters = [], [], [], {}, []
    with quiet_stdout():
        S = ca.conic("bench_hpipm_stages", "hpipm", {"h": Hs.sparsity(), "a": As.sparsity()},
                     {"print_time": False, "error_on_fail": False, **opts})
        for k, (x, _, _) in enumerate(probs):
            q, c0 = (np.array(v).ravel() for v in at_zero_s(params[k]))
            lbx, ubx = bounds_s(x)
            t0 = time.perf_counter()
            out = S(h=Hs, a=As, g=q, lbx=lbx, ubx=ubx, lba=-c0, uba=-c0)
            times.append(time.perf_counter() - t0)
            st = S.stats()
            ok.append(bool(st["success"]))
            key = (str(st.get("return_status")), int(st.get("iter_count", -1)))
            statuses[key] = statuses.get(key, 0) + 1
            iters.append(key[1])
            J.append(objective(plan(np.array(out["x"]).ravel()), k))
    record("stagewise, hpipm", times, ok, J, iters)

    def its(r: dict) -> tuple:  # iterations median and max, "n/a" where the interface reports none
        return (r["it_med"], r["it_max"]) if r["it_max"] >= 0 else ("n/a", "n/a")

    rep.table(f"The linear MPC's QP alone ({n} closed-loop problems, one process)",
              ["solver", "median [ms]", "p90 [ms]", "max [ms]", "iterations median", "iterations max",
               f"successful (of {n})", "max rel. objective deviation from IPOPT",
               "max terminal residual [K]"],
              [(r["row"], r["median"], r["p90"], r["max"], *its(r), r["ok"], r["dev"], r["res"])
               for r in rows],
              ["", ".3f", ".3f", ".2f", "g", "d", "d", ".1e", ".1e"])
    call = next((r["median"] for r in rows if r["row"] == "condensed, qpoases"), float("nan"))
    rep.note(f"qpOASES (condensed): working-set changes 0 in {int((qpoases_changes == 0).sum())} of {n} "
             f"solves; time inside qpOASES median {np.median(qpoases_inside):.3f} ms of the call's "
             f"{call:.3f} ms (its own statistics)")
    rep.note("stagewise hpipm, (status, iterations): solves: "
             + ", ".join(f"{k}: {v}" for k, v in sorted(statuses.items(), key=lambda kv: -kv[1])))
    base = rows[0]["median"]
    for r in rows[1:]:
        rep.ratio(f"{r['row']} against the MPC path", base / r["median"],
                  f"median per solve, {rows[0]['row']} / {r['row']}", ".3g")
    rep.finish()

if __name__ == "__main__":
    main()
