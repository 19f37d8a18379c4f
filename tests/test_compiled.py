"""The compiled interior-point solver of the lifted NNARX problem (tcu_lib.control.compiled).

Reference routes: CasADi's automatic derivatives of the same problem written as single shooting (for the
condensed gradient and Hessian the C code builds by hand), and IPOPT at tol 1e-10 on the lifted NLP (for the
solutions). The model is the study's committed NNARX (models/nnarx.json), a real trained network.
"""

from __future__ import annotations

import shlex

import casadi as ca
import numpy as np
import pytest
from synthetic import nnarx_test_system

from tcu_lib import paths
from tcu_lib.control import MPC, compiled, largest_feasible_step, starts
from tcu_lib.control.compiled import CompiledSolver
from tcu_lib.control.ocp import OCP
from tcu_lib.control.starts import ParallelStarts
from tcu_lib.loop.references import BENCHMARK_STEPS
from tcu_lib.loop.simulate import run_closed_loop
from tcu_lib.models.linear import LinearModel
from tcu_lib.models.nnarx import NNARX
from tcu_lib.plant import TCUPlant

pytestmark = pytest.mark.slow
NP = 30


@pytest.fixture(scope="module")
def nn() -> NNARX:
    return NNARX.load(paths.MODELS / "nnarx.json")


@pytest.fixture(scope="module")
def pair(nn):
    """(IPOPT at tol 1e-10, compiled at the same tol) on the same model."""
    return MPC(nn, tol=1e-10), MPC(nn, tol=1e-10, solver="compiled")


class CountingIpopt:
    """The MPC's own IPOPT solver, counting its calls: the fallback of a failed compiled solve (a test that
    passes through the fallback would compare IPOPT with IPOPT)."""

    def __init__(self, solver):
        self.solver, self.calls = solver, 0

    def __call__(self, **kw):
        self.calls += 1
        return self.solver(**kw)

    def stats(self):
        return self.solver.stats()


def counting(mpc: MPC) -> CountingIpopt:
    mpc._ipopt_cold = CountingIpopt(mpc._ipopt_cold)
    return mpc._ipopt_cold


def _cases(nn, n: int, seed: int = 0):
    """(state, reference): steady states of the model between 35 and 70 degC, steps of up to +-12 K (some
    feasible, some beyond what the heater or cooler covers in 30 steps: relaxed terminal constraint)."""
    rng = np.random.default_rng(seed)
    mpc = MPC(nn)
    for _ in range(n):
        eq = mpc.equilibrium(float(rng.uniform(35.0, 70.0)))
        yield eq.x, float(np.clip(eq.y + rng.uniform(-12.0, 12.0), 32.0, 75.0))


def test_condensed_derivatives_equal_casadi_single_shooting(nn, pair):
    """Outputs, gradient and condensed Hessian of f + nu' c equal CasADi's AD of the single-shooting form
    (an independent route: the model's own CasADi f, no lifting) to 1e-9 relative to the largest entry (both
    exact; they differ by the order of float64 sums). Random inputs inside the bounds, random multipliers
    of +-100, heater-only bounds on a third of the inputs."""
    mpc = pair[1]
    m, ocp = mpc.m, mpc.ocp
    rng = np.random.default_rng(3)
    eq = mpc.equilibrium(50.0)
    for trial in range(3):
        x0 = np.tile([rng.uniform(40, 60), rng.uniform(0, 1), 0.0], m.N)
        lb, ub = np.zeros((NP, 2)), np.ones((NP, 2))
        lb[NP - m.N:] = ub[NP - m.N:] = eq.u  # the fixed terminal inputs of the lifted problem
        if trial == 2:
            ub[:, 1] = 0.0  # an absent cooler: fixed at 0
        U = np.where(ub > lb, rng.uniform(0.05, 0.95, (NP, 2)), lb)
        nu, r, wc = rng.standard_normal(m.N) * 100.0, 52.0, rng.uniform(0.5, 2.0)
        Y, g, W = mpc._solver_cold.derivatives(x0, r, U, nu, lb, ub, cost_weight=wc)
        free = np.flatnonzero((ub > lb).ravel())
        v = ca.SX.sym("v", free.size)
        flat = [v[int(np.searchsorted(free, k))] if k in free else ca.SX(U.ravel()[k]) for k in range(2 * NP)]
        Um = ca.reshape(ca.vertcat(*flat), 2, NP)
        xs = [ca.SX(x0)]
        for i in range(NP):
            xs.append(m.f(xs[-1], Um[:, i]))
        ys = [m.g(xi) for xi in xs]
        f = sum(wc * ((ys[i] - r) ** 2 + 50.0 * (Um[0, i] + Um[1, i])) for i in range(NP))
        c = ca.vertcat(*[xs[-1][j] for j in ocp.soft])
        L = f + ca.dot(nu, c)
        ref = ca.Function("ref", [v], [ca.vertcat(*ys[1:]), ca.gradient(f, v), ca.hessian(L, v)[0]])
        Y_ref, g_ref, W_ref = (np.array(a) for a in ref(U.ravel()[free]))
        np.testing.assert_allclose(Y, Y_ref.ravel(), atol=1e-11 * np.abs(Y_ref).max())
        np.testing.assert_allclose(g, g_ref.ravel(), atol=1e-9 * np.abs(g_ref).max())
        np.testing.assert_allclose(W, W_ref, atol=1e-9 * np.abs(W_ref).max())
        assert W.shape == (free.size, free.size)


@pytest.mark.parametrize("terminal", ["soft", "hard"])
def test_compiled_reaches_ipopts_optimum(nn, pair, terminal):
    """From 12 states and references, both solvers started from the same cold guess reach the same optimum:
    objective within 1e-7 relative, the first input within 1e-4, the same terminal verdict. Measured:
    objectives within 2e-9 relative; the compiled solver's is the lower one where they differ (IPOPT stops
    on its scaled tolerance a little earlier). A hard case that is infeasible fails in both."""
    ipopt, comp = pair
    agreed = 0
    for x, r in _cases(nn, 12):
        ref = ipopt.solve(x, r, initial="cold", terminal=terminal)
        sol = comp.solve(x, r, initial="cold", terminal=terminal)
        if not ref.success:  # an infeasible hard problem: the compiled solver fails, then IPOPT too
            assert terminal == "hard" and not sol.success
            assert not comp._solver_cold.stats()["success"] and sol.starts == ("cold", "cold/ipopt")
            continue
        assert sol.success and sol.starts == ("cold",)  # the compiled solve itself, no IPOPT fallback
        assert sol.nlp_objective == pytest.approx(ref.nlp_objective, rel=1e-7)
        np.testing.assert_allclose(sol.u0, ref.u0, atol=1e-4)
        assert sol.terminal_relaxed == ref.terminal_relaxed
        assert np.all(sol.u_plan >= 0.0) and np.all(sol.u_plan <= 1.0)
        np.testing.assert_allclose(sol.y_plan, ref.y_plan, atol=1e-3)
        agreed += 1
    assert agreed >= 6


def test_multipliers_of_the_fixed_inputs_are_ipopts(nn, pair):
    """The bound multipliers of the inputs the terminal state fixes (the last N stages, lb = ub = u_eq) are
    minus the gradient of the Lagrangian in them, as IPOPT reports them: after the shift of the plan they
    warm-start the bound multipliers of a free input (left at 0 they cost about 2 iterations per warm solve
    in bench_mpc's closed loop). From 8 cold solves at tol 1e-10, within 1e-6 of the largest multiplier
    (measured: 2e-10 relative where the plans agree to 1e-10; a few 1e-6 on a degenerate plan)."""
    ipopt, comp = pair
    V, N = comp.ocp.V, nn.N
    for x, r in _cases(nn, 8, seed=4):
        ref = ipopt.solve(x, r, initial="cold")
        sol = comp.solve(x, r, initial="cold")
        assert ref.success and sol.success and sol.starts == ("cold",)
        lam_ref, lam = V.get(ref.lam_x, "U")[:, NP - N:], V.get(sol.lam_x, "U")[:, NP - N:]
        scale = float(np.abs(lam_ref).max())
        assert scale > 1.0  # the fixed inputs do carry multipliers (the energy cost alone gives lam)
        np.testing.assert_allclose(lam, lam_ref, rtol=0.0, atol=1e-6 * scale)


def test_largest_feasible_step_is_the_same(nn, pair):
    """The feasibility problem (cost weight 0, rho = 1: no objective scaling) gives the same largest
    steps by bisection as IPOPT, within the bisection's 0.05 K."""
    ipopt, comp = pair
    comp = MPC(comp.model, tol=1e-10, solver="compiled")
    fallback = counting(comp)
    for T, d in ((45.0, 1), (60.0, -1)):
        a = largest_feasible_step(ipopt, T, d, tol=0.05).step
        b = largest_feasible_step(comp, T, d, tol=0.05).step
        assert abs(a - b) <= 0.05 + 1e-9
    assert fallback.calls == 0  # every feasibility solve by the compiled solver itself


def test_heater_only_model_keeps_the_cooler_at_zero(nn):
    """An NNARX without cooling input (u_cool absent): the compiled solver keeps it at its bound and agrees
    with IPOPT."""
    heat_only = NNARX.load(paths.MODELS / "nnarx.json")
    heat_only.absent_inputs = (heat_only.input_names[1],)
    ipopt, comp = MPC(heat_only, tol=1e-10), MPC(heat_only, tol=1e-10, solver="compiled")
    fallback = counting(comp)
    for x, r in list(_cases(nn, 4, seed=5)):
        ref, sol = ipopt.solve(x, r, initial="cold"), comp.solve(x, r, initial="cold")
        assert ref.success and sol.success
        # free inputs: the absent cooler's bounds are [0, 0]; the last N: u_eq (the equilibrium's, ~1e-15)
        assert np.all(sol.u_plan[:NP - heat_only.N, 1] == 0.0)
        assert np.all(sol.u_plan[NP - heat_only.N:, 1] == comp.equilibrium(r).u[1])
        assert sol.nlp_objective == pytest.approx(ref.nlp_objective, rel=1e-7)
    assert fallback.calls == 0


def test_closed_loop_matches_ipopt_and_stays_compiled(nn):
    """600 s of the benchmark's closed loop (two reference changes, the multi-start and the dual warm start
    in the path): the same closed-loop costs as IPOPT to 0.1 % (the issue's bar; measured 1e-5) and inputs
    within 1e-3 of IPOPT's at every second (measured 1e-5: the solvers stop at slightly different points
    and the modulator never flips a pulse here); no solve needed the IPOPT fallback."""
    logs = {}
    for solver in ("ipopt", "compiled"):
        mpc = MPC(nn, solver=solver)
        starts: list[str] = []
        step = mpc.step

        def recording_step(x, r, _step=step, _mpc=mpc, _starts=starts):
            u = _step(x, r)
            if _mpc.last is not None:
                _starts.extend(_mpc.last.starts)
            return u

        mpc.step = recording_step  # type: ignore[method-assign]
        logs[solver] = run_closed_loop(TCUPlant(seed=1, T0=40.0), mpc, BENCHMARK_STEPS, 600)
        if solver == "compiled":
            assert starts and not any(s.endswith("/ipopt") for s in starts)
    a, b = logs["compiled"], logs["ipopt"]
    assert (a.fallback == 0).all()
    late_a, late_b = a[a.t >= 300], b[b.t >= 300]
    for col in ("u_heat", "u_cool"):
        np.testing.assert_allclose(a[col], b[col], atol=1e-3)
    track = [((d.T_feed - d.r) ** 2).mean() for d in (late_a, late_b)]
    energy = [(50.0 * (d.u_heat + d.u_cool)).mean() for d in (late_a, late_b)]
    assert track[0] == pytest.approx(track[1], rel=1e-3)
    assert energy[0] == pytest.approx(energy[1], rel=1e-3)


def test_a_failed_compiled_solve_is_repeated_with_ipopt(nn, monkeypatch):
    """When the compiled solver stops without converging (here: an iteration limit of 1), the MPC solves the
    same problem with IPOPT from the same guess; the solution is IPOPT's and says so in its starts."""
    mpc = MPC(nn, solver="compiled")
    mpc._solver_cold.opts[1] = 1.0
    x, r = next(_cases(nn, 1, seed=2))
    sol = mpc.solve(x, r, initial="cold")
    assert mpc._solver_cold.stats()["return_status"] == "Maximum_Iterations_Exceeded"
    assert sol.success and sol.starts == ("cold", "cold/ipopt")
    ref = MPC(nn).solve(x, r, initial="cold")
    assert sol.nlp_objective == pytest.approx(ref.nlp_objective, rel=1e-6)


def test_a_stalled_warm_solve_starts_again_cold_and_stays_compiled(nn):
    """A warm solve that stops (here: the stall test after 1 iteration without a tenfold drop of the
    optimality error, provoked by a warm start at barrier parameter 0.1 instead of 1e-9, or an iteration
    limit of 1) is solved again from the same plan with cold multipliers by the compiled solver, not by
    IPOPT; its optimum is the warm-started one's."""
    x, r = next(_cases(nn, 1, seed=5))
    ref = MPC(nn, solver="compiled")
    first = ref.solve(x, r, initial="cold")
    # the next tick: the model's own step under the first input, the measured output 0.3 K off the
    # prediction (a disturbance), so that the shifted plan and its multipliers need a few iterations
    x1 = np.array(ref.m.f(x, first.u0)).ravel()
    x1[-3] += 0.3
    want = ref.solve(x1, r)
    assert want.starts == ("shifted+dual",) and want.iterations > 1
    # entries of the option vector of csrc/nnarx_ip.c: 1 max_iter, 2 mu_init, 6 stall_iters
    cases = (({2: 0.1, 6: 1.0}, "ip_warm_start_stalled"), ({1: 1.0}, "Maximum_Iterations_Exceeded"))
    for opts, status in cases:
        mpc = MPC(nn, solver="compiled")
        fallback = counting(mpc)
        mpc.solve(x, r, initial="cold")
        for k, v in opts.items():
            mpc._solver_warm.opts[k] = v
        sol = mpc.solve(x1, r)
        assert mpc._solver_warm.stats()["return_status"] == status
        assert sol.success and sol.starts == ("shifted+dual", "shifted+dual/cold") and fallback.calls == 0
        assert sol.nlp_objective == pytest.approx(want.nlp_objective, rel=1e-7)


def test_same_input_same_bytes(nn, pair):
    """Two solves of one problem give identical bytes (no state carried between calls)."""
    comp = MPC(nn, solver="compiled")
    fallback = counting(comp)
    x, r = next(_cases(nn, 1, seed=4))
    a = comp.solve(x, r, initial="cold")
    comp.solve(*next(_cases(nn, 1, seed=6)), initial="cold")
    b = comp.solve(x, r, initial="cold")
    assert a.u_plan.tobytes() == b.u_plan.tobytes() and a.w.tobytes() == b.w.tobytes()
    assert fallback.calls == 0


@pytest.mark.parametrize("window", [8, 5])
def test_builds_with_and_without_avx2_give_the_same_bytes(nn, window, tmp_path, monkeypatch):
    """The short-vector loops (the Hessian's kernel, K and K^-1 J') have a four-double (AVX) and a two-double
    variant; with no fused multiply-add both sum every entry in the same order, so cold and warm solves give
    identical bytes (primal and dual). The study's NNARX (N = 8 terminal rows, a multiple of both widths) and
    an untrained one with N = 5 (a part-filled last group of right-hand sides in either width). Skipped on a
    CPU without AVX2, where only one variant can run."""
    if not compiled.cpu_flags():
        pytest.skip("this CPU has no AVX2: only the two-double kernel runs here")
    if window != nn.N:
        data = nnarx_test_system(600, np.random.default_rng(0))
        nn = NNARX(N=window, hidden=6, seed=0, dt=6.0).fit_scaling([data], input_bounds=(0.0, 1.0))
    monkeypatch.setenv("TCU_CACHE_DIR", str(tmp_path))
    base = tuple(f for f in compiled.CFLAGS if f != "-mavx2")
    results = []
    for flags in (base, (*base, "-mavx2")):
        monkeypatch.setattr(compiled, "CFLAGS", flags)
        monkeypatch.setattr(compiled, "_lib", None)  # load the build of these flags
        mpc = MPC(nn, solver="compiled")
        fallback = counting(mpc)
        sols = []
        for x, r in _cases(nn, 3, seed=7):
            sols.append(mpc.solve(x, r, initial="cold"))
            x1 = np.array(mpc.m.f(x, sols[-1].u0)).ravel()  # the next tick, 0.3 K off the prediction
            x1[-3] += 0.3
            sols.append(mpc.solve(x1, r))  # warm
        assert sum(s.iterations for s in sols[1::2]) >= 3
        assert fallback.calls == 0 and all(s.success for s in sols)
        results.append(b"".join(s.w.tobytes() + s.lam_x.tobytes() + s.lam_g.tobytes() for s in sols))
    assert len(list(tmp_path.glob("nnarx_ip-*.so"))) == 2
    assert results[0] == results[1]


def test_cpu_flags_read_avx2_from_cpuinfo(monkeypatch):
    monkeypatch.setattr(compiled.platform, "machine", lambda: "x86_64")
    assert compiled.cpu_flags("processor : 0\nflags\t\t: fpu sse2 avx avx2 fma\n") == ("-mavx2",)
    assert compiled.cpu_flags("flags\t\t: fpu sse2 avx avx512f\n") == ()
    monkeypatch.setattr(compiled.platform, "machine", lambda: "aarch64")
    assert compiled.cpu_flags("flags : avx2\n") == ()


def test_the_cache_key_names_the_compiler(tmp_path, monkeypatch):
    """Another compiler (here a wrapper script that reports another version) builds its own library: the
    name of the cached file changes with the compiler's --version line, not only with source and flags."""
    gcc = shlex.join(compiled.compiler())
    first = compiled.library_path()
    identity = compiled.compiler_identity(compiled.compiler())
    assert identity.startswith(f"{gcc}: ") and identity.endswith("(exit 0)")
    other = tmp_path / "othercc"
    other.write_text(f'#!/bin/sh\n[ "$1" = --version ] && echo "othercc 99.1" && exit 0\nexec {gcc} "$@"\n')
    other.chmod(0o755)
    monkeypatch.setenv("CC", str(other))
    assert compiled.compiler_identity((str(other),)).startswith(f"{other}: othercc 99.1")
    assert compiled.library_path() != first and compiled.library_path().parent == first.parent
    monkeypatch.setenv("CC", gcc)
    assert compiled.library_path() == first


def test_a_compiler_with_arguments_builds_its_own_library(tmp_path, monkeypatch):
    """CC with arguments (split like a shell would): the arguments reach the compiler's command line (an
    unknown option makes the build fail and is named in the error), a valid one builds a library of its
    own (the arguments are part of the cache key); an empty CC, or one with an unbalanced quote, is refused
    with its value named."""
    gcc = compiled.compiler()
    monkeypatch.setenv("TCU_CACHE_DIR", str(tmp_path))
    plain = compiled.library_path()
    monkeypatch.setenv("CC", f"{shlex.join(gcc)} --no-such-option-here")
    assert compiled.compiler() == (*gcc, "--no-such-option-here")
    with pytest.raises(RuntimeError, match=r"building nnarx_ip.c failed \(.*--no-such-option-here"):
        compiled.build()
    monkeypatch.setenv("CC", f"{shlex.join(gcc)} -g0")
    built = compiled.build()
    assert built.exists() and built != plain and built.parent == tmp_path
    monkeypatch.setenv("CC", "")
    with pytest.raises(RuntimeError, match="needs a C compiler: '' was not found on PATH"):
        compiled.compiler()
    monkeypatch.setenv("CC", "gcc '-O2")
    with pytest.raises(RuntimeError, match="CC=\"gcc '-O2\" is not a command line"):
        compiled.compiler()


def test_nonfinite_state_and_model_output_are_refused_before_the_solver(pair):
    """A NaN in the state, and a finite but absurd state whose stage cost overflows (the same check of the
    model at the state as the IPOPT path's): no solve is made."""
    comp = pair[1]
    x = comp.equilibrium(50.0).x.copy()
    x[-3] = np.nan
    assert comp.solve(x, 50.0).status == "nonfinite_state"
    bad = comp.solve(np.full_like(x, 1e200), 50.0)
    assert not bad.success and bad.status == "nonfinite_model_output" and bad.n_solves == 0
    good = comp.solve(comp.equilibrium(50.0).x, 51.0)
    assert good.success and good.n_solves >= 1


def test_build_is_cached_and_atomic(tmp_path, monkeypatch):
    """The library is built once into the cache folder ($TCU_CACHE_DIR), under a name from the source's
    hash; a rebuild replaces it by rename and leaves no temporary file."""
    monkeypatch.setenv("TCU_CACHE_DIR", str(tmp_path))
    path = compiled.build()
    assert path.parent == tmp_path and path.name.startswith("nnarx_ip-") and path.exists()
    mtime = path.stat().st_mtime_ns
    assert compiled.build() == path and path.stat().st_mtime_ns == mtime  # cached: not rebuilt
    compiled.build(force=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_errors_name_the_parameter(nn, tmp_path, monkeypatch):
    lin = LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01)
    with pytest.raises(ValueError, match=r"MPC: solver must be one of \('ipopt', 'compiled'\), got 'fast'"):
        MPC(nn, solver="fast")
    with pytest.raises(ValueError, match="solver='compiled' solves the lifted NNARX problem only.*linear"):
        MPC(lin, solver="compiled")
    with pytest.raises(ValueError, match="lifted NNARX problem only.*'multiple_shooting'"):
        MPC(nn, formulation="multiple_shooting", solver="compiled")
    ocp = OCP(MPC(nn).m, NP, 50.0, "multiple_shooting")
    with pytest.raises(ValueError, match="CompiledSolver: only the lifted NNARX problem"):
        CompiledSolver(ocp)
    with pytest.raises(ValueError, match="CompiledSolver: max_iter must be an integer >= 1, got 0"):
        CompiledSolver(MPC(nn).ocp, max_iter=0)
    with pytest.raises(ValueError, match="CompiledSolver: stall_iters must be an integer >= 1, got 2.5"):
        CompiledSolver(MPC(nn).ocp, stall_iters=2.5)  # type: ignore[arg-type]

    class Short(compiled.Layout):  # a Layout that disagrees with the C side (an entry forgotten)
        def __init__(self, N: int, Np: int):
            super().__init__(N, Np)
            self.n -= 1

    with monkeypatch.context() as mp:
        mp.setattr(compiled, "Layout", Short)
        with pytest.raises(RuntimeError, match=r"Layout has \d+ entries, csrc/nnarx_ip.c reads \d+: the two"):
            CompiledSolver(MPC(nn).ocp)
    comp = MPC(nn, solver="compiled")._solver_cold
    bad = np.tile([np.nan, 0.0, 0.0], 8)
    with pytest.raises(ValueError, match="outputs are not finite along the plan"):
        comp.derivatives(bad, 50.0, np.zeros((NP, 2)), np.zeros(8), np.zeros((NP, 2)), np.ones((NP, 2)))
    monkeypatch.setenv("TCU_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("CC", "no-such-compiler-here")
    with pytest.raises(RuntimeError, match="needs a C compiler: 'no-such-compiler-here' was not found"):
        compiled.build(force=True)


def _target_change(nn, seed: int):
    """(x, r, x1, r1): a state and reference, and the next tick's state after a change of the reference."""
    x, r = next(_cases(nn, 1, seed=seed))
    mpc = MPC(nn, solver="compiled", parallel_starts=False)
    first = mpc.solve(x, r)
    x1 = np.array(mpc.m.f(x, first.u0)).ravel()
    return x, r, x1, float(np.clip(r + (6.0 if r < 50.0 else -6.0), 32.0, 75.0))


@pytest.mark.parametrize("seed", [0, 3, 7])
def test_parallel_starts_choose_what_the_sequential_starts_choose(nn, seed):
    """At the first tick (cold guess, plan toward the target) and after a target change (shifted plan, cold
    guess, plan toward the target) the starts run at once on the solver's copies; the MPC takes them in
    its own order, so plan, starts and iterations are those of the starts one after the other, to the bit.
    The copies did the solving (their statistics are filled), not the MPC's own cold solver."""
    x, r, x1, r1 = _target_change(nn, seed)
    seq = MPC(nn, solver="compiled", parallel_starts=False)
    par = MPC(nn, solver="compiled", parallel_starts=True)
    for xk, rk, want in ((x, r, ("cold", "toward_target")), (x1, r1, ("shifted", "cold", "toward_target"))):
        a, b = seq.solve(xk, rk), par.solve(xk, rk)
        assert a.starts == b.starts == want
        assert a.u_plan.tobytes() == b.u_plan.tobytes() and a.w.tobytes() == b.w.tobytes()
        assert a.iterations == b.iterations and a.start == b.start
    assert all(s.stats()["iter_count"] > 0 for s in par._parallel._solvers)
    assert par._solver_cold.stats() == {}  # never called: the guesses' rollouts use its outputs() only
    assert par._parallel._pending and all(f.done() for f in par._parallel._pending)  # all taken


def test_parallel_starts_keep_the_closed_loop_bytes(nn):
    """600 s of the benchmark's closed loop (first tick, two target changes) with and without parallel
    starts: the same log to the bit, apart from the measured times."""
    logs = [run_closed_loop(TCUPlant(seed=1, T0=40.0), MPC(nn, solver="compiled", parallel_starts=par),
                            BENCHMARK_STEPS, 600) for par in (False, True)]
    cols = [c for c in logs[0].columns if c not in ("solve_time", "ipopt_time")]
    assert logs[0][cols].equals(logs[1][cols])


def test_parallel_starts_fail_over_to_ipopt_in_order(nn):
    """Every compiled start fails (iteration limit 1 on all copies): each is solved again by IPOPT from its
    own guess right after it, as without parallel starts, and the same plan wins."""
    x, r, x1, r1 = _target_change(nn, 1)
    seq = MPC(nn, solver="compiled", parallel_starts=False)
    par = MPC(nn, solver="compiled", parallel_starts=True)
    seq.solve(x, r)
    par.solve(x, r)
    seq._solver_cold.opts[1] = 1.0
    for s in par._parallel._solvers:
        s.opts[1] = 1.0
    a, b = seq.solve(x1, r1), par.solve(x1, r1)
    want = ("shifted", "shifted/ipopt", "cold", "cold/ipopt", "toward_target", "toward_target/ipopt")
    assert a.starts == b.starts == want
    assert a.u_plan.tobytes() == b.u_plan.tobytes()


def test_parallel_starts_left_unused_finish_in_the_background(nn):
    """With no time left after the first start (max_wall_time 1e-9 s) the other starts are not taken, as
    without parallel starts, and the tick does not wait for them; the next solve on the copies waits until
    they have returned, and gives the sequential path's plan again."""
    x, r, x1, r1 = _target_change(nn, 2)
    x2 = np.array(MPC(nn).m.f(x1, np.zeros(2))).ravel()
    r2 = float(np.clip(r1 + (5.0 if r1 < 50.0 else -5.0), 32.0, 75.0))
    sols: dict[bool, list] = {}
    for par in (False, True):
        mpc = MPC(nn, solver="compiled", parallel_starts=par, max_wall_time=1e-9)
        mpc.solve(x, r)
        sols[par] = [mpc.solve(x1, r1), mpc.solve(x2, r2)]
        if par:
            mpc._parallel.wait()
            assert all(s.stats()["iter_count"] > 0 for s in mpc._parallel._solvers)
    for a, b in zip(sols[False], sols[True], strict=True):
        assert a.starts == b.starts == ("shifted",)
        assert a.u_plan.tobytes() == b.u_plan.tobytes()


def test_parallel_starts_errors_name_the_parameter(nn):
    with pytest.raises(ValueError, match=r"MPC: parallel_starts needs solver='compiled'"):
        MPC(nn, parallel_starts=True)
    with pytest.raises(ValueError, match=r"MPC: parallel_starts must be True, False or None, got 'yes'"):
        MPC(nn, solver="compiled", parallel_starts="yes")  # type: ignore[arg-type]
    ocp = MPC(nn).ocp
    with pytest.raises(ValueError, match=r"ParallelStarts: width must be an integer >= 2, got 1"):
        ParallelStarts(lambda: CompiledSolver(ocp), width=1)
    pool = ParallelStarts(lambda: CompiledSolver(ocp), width=2)
    with pytest.raises(ValueError, match=r"at most 2 starts with unique labels, got \['a', 'a'\]"):
        pool.run([("a", {}), ("a", {})])
    with pytest.raises(ValueError, match=r"at most 2 starts with unique labels, got \['a', 'b', 'c'\]"):
        pool.run([("a", {}), ("b", {}), ("c", {})])
    pool.close()


def test_parallel_starts_by_default_on_two_cpus_unless_turned_off(nn, monkeypatch):
    """The default: on for the compiled solver when the process may use two CPUs or more, off with one CPU,
    with TCU_PARALLEL_STARTS=0 (the sweep's workers) and on IPOPT."""
    monkeypatch.delenv(starts.PARALLEL_ENV, raising=False)
    monkeypatch.setattr(starts, "available_cpus", lambda: 2)
    assert MPC(nn, solver="compiled")._parallel is not None
    assert MPC(nn)._parallel is None
    monkeypatch.setenv(starts.PARALLEL_ENV, "0")
    assert MPC(nn, solver="compiled")._parallel is None
    assert MPC(nn, solver="compiled", parallel_starts=True)._parallel is not None  # an explicit choice wins
    monkeypatch.delenv(starts.PARALLEL_ENV)
    monkeypatch.setattr(starts, "available_cpus", lambda: 1)
    assert MPC(nn, solver="compiled")._parallel is None
