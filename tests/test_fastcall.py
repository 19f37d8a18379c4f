"""CasADi functions on numpy buffers (tcu_lib.control.fastcall): the plain call's numbers, to the bit.

Reference route: the same ``casadi.Function`` called the ordinary way (numpy -> DM -> numpy). Both run the
same compiled code on the same doubles, so equality is exact, not within a tolerance.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tcu_lib import paths
from tcu_lib.control import MPC
from tcu_lib.control.equilibrium import EquilibriumSolver
from tcu_lib.control.fastcall import BufferedFunction
from tcu_lib.control.prediction import PredictionModel
from tcu_lib.control.qp import CONIC_SOLVERS, qp_solver
from tcu_lib.loop.references import BENCHMARK_STEPS
from tcu_lib.loop.simulate import run_closed_loop
from tcu_lib.models.linear import LinearModel
from tcu_lib.models.nnarx import NNARX
from tcu_lib.plant import TCUPlant

LIN = LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01)  # as in tests/test_mpc.py


@pytest.fixture(scope="module")
def nn() -> NNARX:
    """The study's committed NNARX (a real trained network)."""
    return NNARX.load(paths.MODELS / "nnarx.json")


def _matrix_function() -> ca.Function:
    """A (2, 3) matrix input, a vector input and a scalar one; outputs of three shapes."""
    M, v, s = ca.SX.sym("M", 2, 3), ca.SX.sym("v", 3), ca.SX.sym("s")
    return ca.Function("mf", [M, v, s], [M @ v + s, ca.sin(M).T, ca.sumsqr(M) * s], ["M", "v", "s"],
                       ["Mv", "sinT", "q"])


def _plain(f: ca.Function, *args) -> list[np.ndarray]:
    out = f(*args)
    return [np.array(o).ravel(order="F") for o in (out if isinstance(out, tuple) else (out,))]


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3), min_size=10, max_size=10))
def test_positional_call_equals_the_plain_call(vals):
    """Matrix inputs are read column by column (a transposed copy would change every output)."""
    f = _matrix_function()
    fast = BufferedFunction(f)
    M, v, s = np.array(vals[:6]).reshape(2, 3), np.array(vals[6:9]), vals[9]
    got = fast(M, v, s)
    for a, b in zip(got, _plain(f, M, v, s), strict=True):
        assert np.array_equal(a, b)
    # a vector in either orientation, a scalar broadcast over a vector input
    assert np.array_equal(fast(M, v[None, :], s)[0], got[0])
    assert np.array_equal(fast(M, v[:, None], s)[0], got[0])
    assert np.array_equal(fast(M, 2.0, s)[0], _plain(f, M, 2.0 * np.ones(3), s)[0])


def test_outputs_are_copies():
    f = _matrix_function()
    fast = BufferedFunction(f)
    M = np.arange(6.0).reshape(2, 3)
    first = fast(M, np.ones(3), 1.0)[0]
    kept = first.copy()
    fast(-M, np.zeros(3), 0.0)
    assert np.array_equal(first, kept)  # the next call did not overwrite the returned array


def test_named_call_takes_defaults_like_the_plain_call():
    """An NLP solver called by name: the inputs left out take CasADi's defaults (lbx = -inf, lam_x0 = 0,
    ...) on every call, not the previous call's values; the statistics are those of the last call."""
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p")
    nlp = {"x": x, "p": p, "f": (x[0] - p) ** 2 + (x[1] + 1.0) ** 2, "g": x[0] + x[1]}
    opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes"}
    plain, fast = ca.nlpsol("s", "ipopt", nlp, opts), BufferedFunction(ca.nlpsol("s", "ipopt", nlp, opts))
    bounded = {"x0": [0.0, 0.0], "p": 3.0, "lbx": [0.0, 0.0], "ubx": [1.0, 1.0], "lbg": -1.0, "ubg": 1.0}
    free = {"x0": [0.0, 0.0], "p": 3.0}  # no bounds: the optimum is (3, -1)
    for args in (bounded, free):
        ref, got = plain(**args), fast(**args)
        assert set(got) == set(ref.keys())
        for k in ref:
            assert np.array_equal(np.array(ref[k]).ravel(), got[k], equal_nan=True), k
        assert fast.stats()["iter_count"] == plain.stats()["iter_count"]
        assert fast.stats()["success"]
    np.testing.assert_allclose(got["x"], [3.0, -1.0], atol=1e-7)


@pytest.mark.parametrize("solver", CONIC_SOLVERS)
def test_qp_solver_equals_the_plain_call_along_a_closed_loop(solver):
    """A buffer keeps its memory and work memory between calls (hpipm's conic returns other plans behind a
    reused buffer: module notes), a plain call gets fresh work memory. The problems of 100
    closed-loop ticks, with reference steps, solved by ``MPC(qp_solver=...)``'s solver and again, in the
    same order, by a plain twin with its own memory: the same numbers to the bit."""
    mpc = MPC(LIN, qp_solver=solver)
    calls: list[tuple[dict, dict, int]] = []
    inner = mpc._solver_cold

    class Recording:
        def __call__(self, **args):
            out = inner(**args)
            calls.append(({k: np.array(v, dtype=float) for k, v in args.items()},
                          {k: np.array(v).ravel() for k, v in out.items()}, inner.stats()["iter_count"]))
            return out

        def stats(self):
            return inner.stats()

    mpc._solver_cold = Recording()
    run_closed_loop(TCUPlant(seed=1, T0=40.0), mpc, BENCHMARK_STEPS, 300)
    # a failing solve in the middle (the hard terminal equality 40 K away: infeasible), then the rest: what
    # a failure leaves in the buffer must not reach the next solve
    eq = mpc.equilibrium(80.0)
    lbx, ubx = mpc.ocp.bounds(True, eq)
    x = np.array([40.0, 40.0])
    mpc._solver_cold(x0=np.zeros(mpc.ocp.V.n), p=mpc.ocp.param(x, 80.0, eq.x, mpc.rho, 1.0), lbx=lbx,
                     ubx=ubx, lbg=0.0, ubg=0.0)
    assert not inner.stats()["success"]
    run_closed_loop(TCUPlant(seed=2, T0=45.0), mpc, BENCHMARK_STEPS, 300)
    assert len(calls) == 101
    twin = qp_solver("twin", solver, mpc.ocp.nlp).function  # a plain Function with its own memory
    for n, (args, got, iters) in enumerate(calls):
        ref = twin(**args)
        assert twin.stats()["success"] == (n != 50)
        for k in ("x", "f", "lam_x", "lam_g"):
            assert np.array(ref[k]).ravel().tobytes() == got[k].tobytes(), k
        assert iters == twin.stats()["iter_count"]
    # the routing: qpOASES on a buffer, hpipm on the plain call (module notes)
    assert isinstance(inner._call, BufferedFunction) == (solver == "qpoases")


def test_prediction_model_on_numpy_equals_casadi(nn):
    """f, g (both models) and eta (the NNARX, the study's committed network) to the bit."""
    m = PredictionModel(LIN)
    x, u = np.array([41.5, 39.25]), np.array([0.3, 0.0])
    assert m.f_of(x, u).tobytes() == np.array(m.f(x, u)).ravel().tobytes()
    assert m.y_of(x) == float(m.g(x))
    f, y = m.f_and_y(x, u)
    assert f.tobytes() == m.f_of(x, u).tobytes() and y == m.y_of(x)
    with pytest.raises(ValueError, match="only an NNARX has eta"):
        m.steady_residual(40.0, u)
    m = PredictionModel(nn)
    rng = np.random.default_rng(5)
    for _ in range(20):
        y, u = rng.uniform(30.0, 70.0), rng.uniform(0.0, 1.0, 2)
        x = m.x_of(y, u) + rng.normal(0.0, 1.0, m.nx)
        assert m.f_of(x, u).tobytes() == np.array(m.f(x, u)).ravel().tobytes()
        assert m.y_of(x) == float(m.g(x))
        f, y_x = m.f_and_y(x, u)  # the MPC's check of the model: f and g in one function
        assert f.tobytes() == m.f_of(x, u).tobytes() and y_x == m.y_of(x)
        assert m.steady_residual(y, u) == float(m.eta(m.x_of(y, u), u)) - y


def test_equilibrium_and_plan_evaluation_equal_plain_calls(nn):
    """Eq. (15) on its SQP solvers and Newton polish through buffers against the same solver with plain
    CasADi calls, from 12 references (reachable or not); the MPC's evaluation of a plan against
    ``OCP.evaluate`` called the plain way: the same bytes."""
    fast = EquilibriumSolver(nn, nlp_solver="sqp")
    plain = EquilibriumSolver(nn, nlp_solver="sqp")
    assert fast._sqp is not None
    plain._sqp = (fast._sqp[0].function, fast._sqp[1].function)  # the same Functions, called plainly
    plain._h = fast._h.function
    for r in np.linspace(20.0, 95.0, 12):
        a, b = fast.solve(r), plain.solve(r)
        for k in ("x", "u"):
            assert getattr(a, k).tobytes() == getattr(b, k).tobytes(), (r, k)
        assert (a.y, a.cost, a.gap, a.reachable) == (b.y, b.cost, b.gap, b.reachable)
    mpc = MPC(nn)
    x = mpc.equilibrium(45.0).x
    for r in (45.0, 52.0, 38.0):
        sol = mpc.solve(x, r)
        p = mpc.ocp.param(x, r, sol.equilibrium.x, mpc.rho, 1.0)
        y, x_N, stage, pen = (np.array(v).ravel() for v in mpc.ocp.evaluate(sol.w, p))
        assert sol.y_plan.tobytes() == y.tobytes() and sol.x_terminal.tobytes() == x_N.tobytes()
        assert (sol.objective, sol.penalty) == (float(stage[0]), float(pen[0]))


def test_errors_name_the_function_and_the_input():
    f = _matrix_function()
    fast = BufferedFunction(f)
    M = np.zeros((2, 3))
    with pytest.raises(ValueError, match=r"mf: takes 3 inputs \['M', 'v', 's'\], got 2"):
        fast(M, np.zeros(3))
    with pytest.raises(ValueError, match=r"mf: input 'M' has shape \(2, 3\), got an array of shape \(3, 2\)"):
        fast(M.T, np.zeros(3), 0.0)
    with pytest.raises(ValueError, match=r"mf: input 'v' has shape \(3, 1\), got an array of shape \(2,\)"):
        fast(M, np.zeros(2), 0.0)
    with pytest.raises(ValueError, match=r"mf: unknown input\(s\) \['w'\]"):
        fast(M=M, w=1.0)
    with pytest.raises(ValueError, match="either by position or by name"):
        fast(M, v=np.zeros(3))
    with pytest.raises(ValueError, match=r"mf: input 'v' must be numbers, got None"):
        fast(M, None, 0.0)
    with pytest.raises(ValueError, match=r"mf: input 's' must be numbers, got '1.5'"):
        fast(M=M, v=np.zeros(3), s="1.5")
    x = ca.SX.sym("x", 3)
    sparse = ca.Function("sp", [x], [ca.diag(x)])
    with pytest.raises(ValueError, match=r"output 'o0' of 'sp' is sparse \(3 of 9 entries\)"):
        BufferedFunction(sparse)
    D = ca.SX.sym("D", ca.Sparsity.diag(3))
    fd = BufferedFunction(ca.Function("fd", [D], [D @ np.ones(3)], ["D"], ["y"]))
    with pytest.raises(ValueError, match=r"fd: input 'D' is sparse \(3 of 9 entries\); the value has "
                                         r"nonzeros outside its pattern"):
        fd(np.ones((3, 3)))


def test_a_sparse_input_takes_the_full_matrix():
    """A lower-triangular pattern (not symmetric, so a row-major pick of the nonzeros would take the wrong
    entries) and a numpy matrix that is zero above the diagonal: the plain call's numbers."""
    pattern = ca.Sparsity.lower(3)
    L, v = ca.SX.sym("L", pattern), ca.SX.sym("v", 3)
    f = ca.Function("fl", [L, v], [L @ v, ca.sum1(ca.sum2(L))], ["L", "v"], ["Lv", "s"])
    fast = BufferedFunction(f)
    M = np.tril(np.arange(1.0, 10.0).reshape(3, 3))
    vec = np.array([1.0, -2.0, 0.5])
    nonzeros = [M[r, c] for c in range(3) for r in range(c, 3)]  # CasADi's order: column by column
    for a, b in zip(fast(M, vec), _plain(f, ca.DM(pattern, nonzeros), vec), strict=True):
        assert np.array_equal(a, b)
    np.testing.assert_array_equal(fast(M, vec)[0], M @ vec)
    assert fast(L=M, v=vec)["s"][0] == M.sum()


def test_a_failed_evaluation_raises_as_the_plain_call_does():
    """An infeasible NLP with ``error_on_fail``: the plain call raises RuntimeError, so does the buffer."""
    x = ca.SX.sym("x")
    nlp = {"x": x, "f": x ** 2, "g": x}
    opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "error_on_fail": True}
    args = {"x0": 0.0, "lbx": 0.0, "ubx": 1.0, "lbg": 2.0, "ubg": 3.0}  # x in [0, 1] and x in [2, 3]
    with pytest.raises(RuntimeError, match="nlpsol process failed"):
        ca.nlpsol("inf", "ipopt", nlp, opts)(**args)
    with pytest.raises(RuntimeError, match="nlpsol process failed"):
        BufferedFunction(ca.nlpsol("inf", "ipopt", nlp, opts))(**args)
