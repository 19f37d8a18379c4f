"""NNARX, Section III-C/D (eqs. 6-11): matrices by hand, two routes that must agree, CasADi parity, training,
determinism, save/load and every error path.

Training data come from a small nonlinear thermal system defined here (not the study's TCU plant): a heater
wall and a fluid node at 6 s, with a Hammerstein heater nonlinearity (u_heat^1.5) and a cooling term
u_cool * (T - T_cw) whose gain grows with the temperature.
"""

import json
import math

import numpy as np
import pandas as pd
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from synthetic import nnarx_test_system as simulate_test_system

from tcu_lib import io
from tcu_lib.models import nnarx
from tcu_lib.models.nnarx import NNARX, state_from_history, state_space_matrices
from tcu_lib.models.nnarx import losses as nnarx_losses

DT = 6.0


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(1)
    train = [simulate_test_system(500, rng), simulate_test_system(400, rng)]
    val = simulate_test_system(400, rng)
    return train, val


@pytest.fixture(scope="module")
def fitted_model(data):
    """A random-weight model with non-trivial scaling (bias and scale fitted on the test data)."""
    return NNARX(seed=3).fit_scaling(data[0])


# ---- eq. (8): the fixed matrices --------------------------------------------------------------------------
def test_matrices_by_hand_N2_two_inputs():
    # x = [y_{k-1}, uh_{k-2}, uc_{k-2}, y_k, uh_{k-1}, uc_{k-1}]  (eq. 7 with N = 2)
    A, B_u, B_x, C = state_space_matrices(2, 1, 2)
    A_hand = np.array([[0, 0, 0, 1, 0, 0],
                       [0, 0, 0, 0, 1, 0],
                       [0, 0, 0, 0, 0, 1],
                       [0, 0, 0, 0, 0, 0],
                       [0, 0, 0, 0, 0, 0],
                       [0, 0, 0, 0, 0, 0]])
    B_u_hand = np.array([[0, 0], [0, 0], [0, 0], [0, 0], [1, 0], [0, 1]])
    B_x_hand = np.array([[0], [0], [0], [1], [0], [0]])
    C_hand = np.array([[0, 0, 0, 1, 0, 0]])
    # exact: 0/1 matrices
    for M, H in ((A, A_hand), (B_u, B_u_hand), (B_x, B_x_hand), (C, C_hand)):
        assert M.dtype == np.float64
        np.testing.assert_array_equal(M, H)


def test_matrices_by_hand_N3_one_input():
    # x = [y_{k-2}, u_{k-3}, y_{k-1}, u_{k-2}, y_k, u_{k-1}]
    A, B_u, B_x, C = state_space_matrices(3, 1, 1)
    A_hand = np.zeros((6, 6))
    A_hand[0, 2] = A_hand[1, 3] = A_hand[2, 4] = A_hand[3, 5] = 1
    np.testing.assert_array_equal(A, A_hand)
    np.testing.assert_array_equal(B_u, [[0], [0], [0], [0], [0], [1]])
    np.testing.assert_array_equal(B_x, [[0], [0], [0], [0], [1], [0]])
    np.testing.assert_array_equal(C, [[0, 0, 0, 0, 1, 0]])


@given(st.integers(1, 9), st.integers(1, 3), st.integers(1, 3), st.integers(0, 2**32 - 1))
@settings(max_examples=60, deadline=None)
def test_matrices_shift_the_history(N, n_y, n_u, seed):
    """A x_k + B_u u_k + B_x y_{k+1} is the state of the history shifted by one (eq. 7); C x_k = y_k."""
    rng = np.random.default_rng(seed)
    y = rng.standard_normal((N + 2, n_y))
    u = rng.standard_normal((N + 2, n_u))
    A, B_u, B_x, C = state_space_matrices(N, n_y, n_u)
    x_k = state_from_history(y[1:N + 1], u[0:N])  # y_{k-N+1..k}, u_{k-N..k-1} with k = N
    x_k1 = state_from_history(y[2:N + 2], u[1:N + 1])
    # exact: 0/1 matrices only copy entries
    np.testing.assert_array_equal(A @ x_k + B_u @ u[N] + B_x @ y[N + 1], x_k1)
    np.testing.assert_array_equal(C @ x_k, y[N])


@pytest.mark.parametrize("kwargs, field", [({"N": 0}, "N"), ({"N": 8, "n_y": 0}, "n_y"),
                                           ({"N": 8, "n_u": 1.5}, "n_u")])
def test_matrices_bad_arguments(kwargs, field):
    with pytest.raises(ValueError, match=f"{field} must be an integer"):
        state_space_matrices(**kwargs)


# ---- eqs. (6)-(10): state-space step vs regression form --------------------------------------------------
def test_state_from_history_and_initial_state_by_hand():
    N = 3
    rows = np.arange(10)
    df = pd.DataFrame({"t": DT * rows, "T_feed": 100.0 + rows, "u_heat": rows / 100.0,
                       "u_cool": rows / 1000.0})
    model = NNARX(N=N)
    k = 5
    x = model.initial_state(df, k).numpy()
    # z_i = [y_{k-N+i}; u_{k-N-1+i}], i = 1..3: y rows 3, 4, 5 and u rows 2, 3, 4
    hand = [103.0, 0.02, 0.002, 104.0, 0.03, 0.003, 105.0, 0.04, 0.004]
    np.testing.assert_array_equal(x, hand)
    assert model.nx == 9 and NNARX().nx == 24 and NNARX().dt == 6.0
    with pytest.raises(ValueError, match=r"k must be an integer in \[3, 9\]"):
        model.initial_state(df, 2)
    with pytest.raises(ValueError, match="same leading shape"):
        state_from_history(np.zeros(4), np.zeros((3, 2)))


def test_step_equals_regression_form(fitted_model):
    """One random trajectory: eta(x_k, u_k) == eq. (6) from lagged data; step() gives the shifted state."""
    model, N = fitted_model, fitted_model.N
    rng = np.random.default_rng(0)
    K = 40
    y = torch.from_numpy(rng.uniform(20.0, 80.0, (K, 1)))
    u = torch.from_numpy(rng.uniform(0.0, 1.0, (K, 2)))
    with torch.no_grad():
        for k in range(N, K - 1):
            x_k = state_from_history(y[k - N + 1:k + 1], u[k - N:k])
            y_lags = y[k - N + 1:k + 1].flip(0)  # y_k, ..., y_{k-N+1}
            u_lags = u[k - N:k + 1].flip(0)  # u_k, ..., u_{k-N}
            eta = model.eta(x_k, u[k])
            # same numbers in the same order, so equal to rounding (1e-12 degC on values of ~50 degC)
            torch.testing.assert_close(model.regression(y_lags, u_lags), eta, rtol=0, atol=1e-12)
            y_next = y.clone()
            y_next[k + 1] = eta
            torch.testing.assert_close(model.step(x_k, u[k]), state_from_history(y_next[k - N + 2:k + 2],
                                                                                u[k - N + 1:k + 1]),
                                       rtol=0, atol=1e-12)
            torch.testing.assert_close(model.output(x_k), y[k], rtol=0, atol=0)


def test_free_run_step_equals_free_run_regression(fitted_model):
    """40-step simulation with step() (matrices of eq. 8) vs a sliding window of eq. (6), batched."""
    model, N = fitted_model, fitted_model.N
    rng = np.random.default_rng(1)
    B, K = 5, 40
    y0 = torch.from_numpy(rng.uniform(20.0, 80.0, (B, N, 1)))
    u = torch.from_numpy(rng.uniform(0.0, 1.0, (B, N + K, 2)))
    with torch.no_grad():
        x0 = state_from_history(y0, u[:, :N])
        y_ss = model.simulate(x0, u[:, N:])
        ys = list(y0.unbind(1))
        for j in range(K):
            k = N + j
            y_lags = torch.stack(ys[-N:][::-1], 1)
            u_lags = u[:, k - N:k + 1].flip(1)
            ys.append(model.regression(y_lags, u_lags))
        y_reg = torch.stack(ys[N:], 1)
    # 40 recursions of float64 arithmetic in different orders: agreement to 1e-10 degC
    torch.testing.assert_close(y_ss, y_reg, rtol=0, atol=1e-10)
    assert y_ss.shape == (B, K, 1)


def test_predict_uses_measured_state(fitted_model, data):
    df = data[1]
    k, h = 20, 15
    y_hat = fitted_model.predict(df, k, h)
    with torch.no_grad():
        ref = fitted_model.simulate(fitted_model.initial_state(df, k),
                                    df[["u_heat", "u_cool"]].to_numpy()[k:k + h])[:, 0].numpy()
    np.testing.assert_array_equal(y_hat, ref)  # same computation
    with pytest.raises(ValueError, match="horizon must be an integer"):
        fitted_model.predict(df, len(df) - 3, 5)


# ---- CasADi export --------------------------------------------------------------------------------------
def test_casadi_parity_values_and_jacobians(fitted_model):
    import casadi as ca

    model = fitted_model
    fns = model.to_casadi()
    assert set(fns) == {"eta", "f", "g"}
    x_s, u_s = ca.SX.sym("x", model.nx), ca.SX.sym("u", 2)
    jac = {name: ca.Function(f"J{name}", [x_s, u_s], [ca.jacobian(fns[name](x_s, u_s), x_s),
                                                      ca.jacobian(fns[name](x_s, u_s), u_s)])
           for name in ("eta", "f")}
    rng = np.random.default_rng(2)
    n = 200
    # states in plant units: temperatures 10..90 degC, inputs in [0, 1] (a bit wider than the training data)
    x = np.empty((n, model.nx))
    x[:, 0::3] = rng.uniform(10.0, 90.0, (n, model.N))
    x[:, 1::3] = rng.uniform(0.0, 1.0, (n, model.N))
    x[:, 2::3] = rng.uniform(0.0, 1.0, (n, model.N))
    u = rng.uniform(0.0, 1.0, (n, 2))
    xt, ut = torch.from_numpy(x), torch.from_numpy(u)
    with torch.no_grad():
        eta_t, f_t, g_t = model.eta(xt, ut).numpy(), model.step(xt, ut).numpy(), model.output(xt).numpy()
    Jeta_x, Jeta_u = torch.func.vmap(torch.func.jacrev(model.eta, argnums=(0, 1)))(xt, ut)
    Jf_x, Jf_u = torch.func.vmap(torch.func.jacrev(model.step, argnums=(0, 1)))(xt, ut)
    err = {"eta": 0.0, "f": 0.0, "g": 0.0, "Jeta": 0.0, "Jf": 0.0}
    for i in range(n):
        err["eta"] = max(err["eta"], np.abs(np.asarray(fns["eta"](x[i], u[i])).ravel() - eta_t[i]).max())
        err["f"] = max(err["f"], np.abs(np.asarray(fns["f"](x[i], u[i])).ravel() - f_t[i]).max())
        err["g"] = max(err["g"], np.abs(np.asarray(fns["g"](x[i])).ravel() - g_t[i]).max())
        jx, ju = (np.asarray(J) for J in jac["eta"](x[i], u[i]))
        err["Jeta"] = max(err["Jeta"], np.abs(jx - Jeta_x[i].detach().numpy()).max(),
                          np.abs(ju - Jeta_u[i].detach().numpy()).max())
        jx, ju = (np.asarray(J) for J in jac["f"](x[i], u[i]))
        err["Jf"] = max(err["Jf"], np.abs(jx - Jf_x[i].detach().numpy()).max(),
                        np.abs(ju - Jf_u[i].detach().numpy()).max())
    # Both evaluate the same float64 expression with sums in a different order: rounding only, ~1e-14 on
    # values of ~50 degC; 1e-10 (the required bound) leaves four orders of margin.
    assert max(err.values()) < 1e-10, err
    # a structurally meaningful check too: f copies the shifted entries exactly
    Jx = np.asarray(jac["f"](x[0], u[0])[0])
    A = state_space_matrices(model.N)[0]
    np.testing.assert_array_equal(Jx[:-3], A[:-3])


# ---- eq. (13): losses, two routes -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def subsequences(data, fitted_model):
    arrays = fitted_model._arrays(data[0], "train")
    return nnarx.sample_subsequences(arrays, 12, 50, np.random.default_rng(5))


@pytest.mark.parametrize("washout", [8, 20])
def test_free_run_loss_matches_step_simulation(fitted_model, subsequences, washout):
    model, sub, N = fitted_model, subsequences, fitted_model.N
    with torch.no_grad():
        x_N = state_from_history(sub.y[:, 1:N + 1], sub.u[:, 0:N])  # state at row k = N
        y_sim = model.simulate(x_N, sub.u[:, N:-1])  # y_{N+1} .. y_{L-1}
        err = (y_sim - sub.y[:, N + 1:]) / model.y_scale
        ref = torch.mean(err[:, washout - N:] ** 2)
        fast = nnarx.free_run_loss(model, sub, washout)
    # same model, two implementations (matrices of eq. 8 in degC vs windows in scaled units): rounding only
    torch.testing.assert_close(fast, ref, rtol=1e-12, atol=0)


def test_one_step_loss_matches_eta_on_measured_states(fitted_model, subsequences):
    model, sub, N = fitted_model, subsequences, fitted_model.N
    L = sub.y.shape[1]
    with torch.no_grad():
        terms = []
        for k in range(N, L - 1):
            x_k = state_from_history(sub.y[:, k - N + 1:k + 1], sub.u[:, k - N:k])
            terms.append(((model.eta(x_k, sub.u[:, k]) - sub.y[:, k + 1]) / model.y_scale) ** 2)
        ref = torch.mean(torch.stack(terms, 1))
        fast = nnarx.one_step_loss(model, sub)
    torch.testing.assert_close(fast, ref, rtol=1e-12, atol=0)  # rounding only


def test_hand_written_bptt_equals_autograd(fitted_model, subsequences):
    """The custom backward of the free run gives autograd's gradients (all five weight arrays)."""
    model = fitted_model
    ys, us = nnarx_losses._scaled(model, subsequences)
    grads = []
    for fn in (nnarx_losses._free_run_scaled, nnarx_losses._free_run_reference):
        model.zero_grad()
        value = fn(model, ys, us, 12)
        value.backward()
        grads.append([value.detach()] + [p.grad.clone() for p in model.parameters()])
    model.zero_grad()
    for a, b in zip(*grads, strict=True):
        # identical sums in a different order: relative rounding ~1e-15; 1e-11 leaves margin
        torch.testing.assert_close(a, b, rtol=1e-11, atol=1e-14)


def test_hand_written_bptt_equals_autograd_two_outputs():
    """The same with two outputs and one input: the windows of the recurrence hold N n_y interleaved outputs
    (a window view that slid by one entry instead of n_y would pass the single-output test above)."""
    model = NNARX(N=3, hidden=5, n_y=2, n_u=1, seed=2)
    g = torch.Generator().manual_seed(0)
    ys = torch.rand(7, 30, 2, generator=g, dtype=torch.float64)
    us = torch.rand(7, 30, 1, generator=g, dtype=torch.float64)
    results = []
    for fn in (nnarx_losses._free_run_scaled, nnarx_losses._free_run_reference):
        model.zero_grad()
        value, y_hat = fn(model, ys, us, 5, return_predictions=True)
        value.backward()
        results.append([y_hat.detach(), value.detach()] + [p.grad.clone() for p in model.parameters()])
    model.zero_grad()
    for a, b in zip(*results, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-11, atol=1e-14)  # as above: the same sums reordered


def _indexed_free_run(drive, Y0, W_y, U0, b0, G):
    """The free run and its backward as first written, every step indexing the tensors (the reference of
    the test below: the per-step views of losses.py must do the same arithmetic)."""
    P, S, hidden = drive.shape
    N, n_y = Y0.shape[1], Y0.shape[2]
    Yfull = torch.empty(S, N + P, n_y, dtype=drive.dtype)
    Yfull[:, :N] = Y0
    Hs = torch.empty(P, S, hidden, dtype=drive.dtype)
    for j in range(P):
        torch.addmm(drive[j], Yfull[:, j:j + N].reshape(S, N * n_y), W_y.T, out=Hs[j])
        torch.tanh_(Hs[j])
        Yfull[:, N + j] = torch.addmm(b0, Hs[j], U0.T)
    D = 1.0 - Hs * Hs
    buf = torch.zeros(N + P, S, n_y, dtype=Hs.dtype)
    dPre, GY = torch.empty_like(Hs), torch.empty(P, S, n_y, dtype=Hs.dtype)
    for j in range(P - 1, -1, -1):
        gy = torch.add(G[j], buf[N + j], out=GY[j])
        torch.mul(gy @ U0, D[j], out=dPre[j])
        buf[j:j + N] += (dPre[j] @ W_y).view(S, N, n_y).transpose(0, 1)
    return Yfull, Hs, dPre, GY


@pytest.mark.parametrize(("n_y", "n_u"), [(1, 2), (2, 1), (3, 2)])
def test_free_run_loops_are_the_indexed_loops_to_the_bit(n_y, n_u):
    """The forward recurrence and the backward's loop give the bits of the per-step indexing form."""
    model = NNARX(N=4, hidden=6, n_y=n_y, n_u=n_u, seed=1)
    g = torch.Generator().manual_seed(1)
    ys = torch.rand(9, 40, n_y, generator=g, dtype=torch.float64)
    us = torch.rand(9, 40, n_u, generator=g, dtype=torch.float64)
    P = 40 - 1 - model.N
    Y0 = ys[:, 1:model.N + 1]
    G = torch.rand(P, 9, n_y, generator=g, dtype=torch.float64)
    with torch.no_grad():  # plain tensors, as the backward sees them
        drive, W_y = nnarx_losses._free_run_drive(model, us, P)
        Yfull, Hs, dPre, GY = _indexed_free_run(drive, Y0, W_y, model.U0, model.b0, G)
        new_Yfull, new_Hs = nnarx_losses._free_run_forward(drive, Y0, W_y, model.U0, model.b0)
    assert torch.equal(new_Yfull, Yfull) and torch.equal(new_Hs, Hs)

    class Ctx:  # what autograd hands the backward: the tensors its forward saved
        saved_tensors = (Yfull, Hs, W_y, model.U0.detach())
    with torch.no_grad():
        d_drive, _, d_W_y, d_U0, d_b0 = nnarx_losses._FreeRun.backward(Ctx(), G.transpose(0, 1))
    assert torch.equal(d_drive, dPre)
    windows = nnarx_losses._windows(Yfull, model.N)[:, :P].transpose(0, 1).reshape(P * 9, -1)
    assert torch.equal(d_W_y, dPre.reshape(P * 9, -1).T @ windows) and torch.equal(d_b0, GY.sum(dim=(0, 1)))


def test_sampler_windows_and_weights():
    """Windows are slices of the data; experiments are drawn in proportion to their number of windows."""
    lengths = (60, 150)
    exps = [(np.arange(n, dtype=float)[:, None] + 1000 * i, np.zeros((n, 2)) + i)
            for i, n in enumerate(lengths)]
    sub = nnarx.sample_subsequences(exps, 4000, 51, np.random.default_rng(0))
    for e, s, y in zip(sub.experiment, sub.start, sub.y[:, :, 0].numpy(), strict=True):
        np.testing.assert_array_equal(y, exps[e][0][s:s + 51, 0])
    windows = np.array([10, 100])
    p = windows[0] / windows.sum()
    frac = np.mean(sub.experiment == 0)
    # binomial standard deviation sqrt(p(1-p)/n) = 0.0046: 4 sigma
    assert abs(frac - p) < 4 * math.sqrt(p * (1 - p) / 4000)
    assert sub.start[sub.experiment == 0].max() <= 9 and sub.start[sub.experiment == 1].max() <= 99
    assert sub.start[sub.experiment == 1].max() == 99  # the last window is reachable
    with pytest.raises(ValueError, match="shorter than length=200"):
        nnarx.sample_subsequences(exps, 3, 200, np.random.default_rng(0))


# ---- stability residual ---------------------------------------------------------------------------------
def test_stability_residual_analytic_and_numpy():
    model = NNARX(seed=0)
    with torch.no_grad():
        model.U0.zero_()
        model.U0[0, :2] = torch.tensor([3.0, 4.0])  # ||U0||_2 = 5
        model.U1.zero_()
        model.U1[:, :10] = 2.0 * torch.eye(10)  # ||U1||_2 = 2
    # nu = 5 * 2 - 1/sqrt(8), exact up to rounding
    assert model.stability_residual() == pytest.approx(10.0 - 1.0 / math.sqrt(8.0), rel=1e-14)
    model = NNARX(seed=4)
    U0, U1 = model.U0.detach().numpy(), model.U1.detach().numpy()
    ref = np.linalg.norm(U0, 2) * np.linalg.norm(U1, 2) - 1.0 / math.sqrt(8.0)
    assert model.stability_residual() == pytest.approx(ref, rel=1e-12)  # LAPACK SVD twice, rounding only


def test_stability_penalty_shape():
    pen = lambda v: float(nnarx.stability_penalty(torch.tensor(v, dtype=torch.float64)))
    assert pen(-0.04) == pytest.approx(0.0, abs=1e-18)  # zero at nu = -clearance by construction
    # slopes: omega_plus = 8e-4 far above, omega_minus = 1e-7 far below (softplus saturated, rel. 1e-6)
    assert (pen(3.0) - pen(2.0)) == pytest.approx(8e-4, rel=1e-6)
    assert (pen(-3.0) - pen(-4.0)) == pytest.approx(1e-7, rel=1e-6)


# ---- training ---------------------------------------------------------------------------------------------
SMALL = {"n_train": 16, "n_val": 8, "seq_len": 40, "progress": False}


@pytest.mark.parametrize("mode", ["free_run", "one_step"])
def test_one_epoch_lowers_the_training_loss(data, mode):
    train, val = data
    result = nnarx.train({"N": 8, "hidden": 10}, train, val, loss_mode=mode, max_epochs=1, seed=11, **SMALL)
    initial = NNARX(seed=11).fit_scaling(train)  # the same initial weights and scaling
    with torch.no_grad():
        before = float(nnarx.loss(initial, result.train_subsequences, mode))
        after = float(nnarx.loss(result.model, result.train_subsequences, mode))
    assert before == pytest.approx(result.history["train_loss"][0], rel=1e-12)  # same numbers, recomputed
    assert after < before
    assert result.stopped == "max_epochs" and result.best_epoch == 1


def test_same_seed_same_weights_other_seed_differs(data):
    train, val = data
    runs = [nnarx.train(None, train, val, max_epochs=5, seed=s, **SMALL) for s in (7, 7, 8)]
    for a, b in zip(runs[0].model.parameters(), runs[1].model.parameters(), strict=True):
        assert torch.equal(a, b)  # bit-identical (1 thread, deterministic algorithms)
    assert runs[0].history == runs[1].history
    assert runs[0].settings["train_windows"] == runs[1].settings["train_windows"]
    assert not torch.equal(runs[0].model.U1, runs[2].model.U1)


def test_training_beats_persistence_and_keeps_best_checkpoint(data):
    """A short free-run training predicts 31 steps (3 min) far better than holding the last measurement."""
    train, val = data
    result = nnarx.train(None, train, val, n_train=32, n_val=16, seq_len=40, max_epochs=400, lr=1e-2,
                         seed=0, progress=False)
    sub = result.val_subsequences
    N = result.model.N
    with torch.no_grad():
        ours = float(nnarx.free_run_loss(result.model, sub))
    hold = (sub.y[:, N + 1:] - sub.y[:, N:N + 1]) / result.model.y_scale  # y_hat_{k+j} = y_N
    persistence = float(torch.mean(hold ** 2))
    assert ours < persistence / 10, (ours, persistence)
    h = result.history
    assert result.best_epoch == int(np.argmin(h["val_loss"])) + 1
    assert ours == pytest.approx(min(h["val_loss"]), rel=1e-12)  # the best checkpoint is the one returned
    frame = result.to_frame()
    assert len(frame) == 400 and "val_free_run_rmse_degC" in frame


def test_tolerance_stops_training(data):
    train, val = data
    result = nnarx.train(None, train, val, max_epochs=50, tol=10.0, seed=0, **SMALL)
    assert result.stopped == "tolerance" and len(result.history["epoch"]) == 1


@pytest.mark.parametrize("kwargs, match", [
    ({"loss_mode": "teacher"}, "loss_mode must be one of"),
    ({"washout": 3}, r"washout must be an integer in \[N=8"),
    ({"seq_len": 9}, "seq_len must be an integer >= N"),
    ({"seq_len": 600}, "shorter than length=600"),
    ({"lr": -1.0}, "lr must be a finite number"),
    ({"optimizer": "sgd"}, "optimizer must be"),
    ({"stability_regularizer": "yes"}, "stability_regularizer must be"),
])
def test_train_bad_arguments(data, kwargs, match):
    train, val = data
    with pytest.raises(ValueError, match=match):
        nnarx.train(None, train, val, **{**SMALL, **kwargs})


def test_train_bad_config_and_data(data):
    train, val = data
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['layers'\]"):
        nnarx.train({"layers": 2}, train, val, **SMALL)
    bad = train[0].drop(columns="u_cool")
    with pytest.raises(ValueError, match=r"train_experiments\[0\]: missing column\(s\) \['u_cool'\]"):
        nnarx.train(None, [bad], val, **SMALL)
    bad = val.copy()
    bad.loc[7, "T_feed"] = np.nan
    with pytest.raises(ValueError, match=r"val_experiment\[0\], column 'T_feed': 1 NaN/inf value\(s\), first "
                                         r"at row 7"):
        nnarx.train(None, train, bad, **SMALL)
    bad = train[1].copy()
    bad.loc[3:, "t"] += 1.0
    with pytest.raises(ValueError, match=r"train_experiments\[1\]: column 't', row 3: step of 7 s"):
        nnarx.train(None, [train[0], bad], val, **SMALL)
    # the same input range check as the linear model's (tcu_lib.data.experiments): a percent log is refused
    bad = train[0].copy()
    bad.loc[5, "u_heat"] = 60.0
    with pytest.raises(ValueError, match=r"train_experiments\[0\], column 'u_heat': inputs must lie in "
                                         r"\[0, 1\], found 60 at row 5 \(percent\?\)"):
        nnarx.train(None, [bad], val, **SMALL)


def test_stability_regularizer_lowers_the_residual(data):
    train, val = data
    common = dict(max_epochs=60, seed=2, **SMALL)
    plain = nnarx.train(None, train, val, **common)
    reg = nnarx.train(None, train, val, stability_regularizer={"omega_plus": 1.0}, **common)
    assert reg.history["stability_residual"][-1] < plain.history["stability_residual"][-1]
    assert reg.history["objective"][0] > reg.history["train_loss"][0]  # the penalty is in the objective
    # only checkpoints with nu < 0 are eligible
    assert reg.summary["stability_residual"] < 0 and reg.history["stability_residual"][reg.best_epoch - 1] < 0
    assert plain.history["stability_residual"][-1] > 0  # without the penalty the condition is not met here
    # ssnet's example weights (omega_plus = 8e-4) are too weak to reach nu < 0 in a few epochs
    with pytest.warns(UserWarning, match="no epoch had a negative stability residual"):
        weak = nnarx.train(None, train, val, stability_regularizer=True, **{**common, "max_epochs": 5})
    assert weak.best_epoch == 5


# ---- save / load ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def trained(data):
    train, val = data
    return nnarx.train(None, train, val, max_epochs=3, seed=1, **SMALL)


def test_save_load_round_trip(trained, data, tmp_path):
    csv = tmp_path / "train.csv"
    data[0][0].to_csv(csv, index=False)
    path = trained.save(tmp_path / "models", data_files=[csv])
    assert path == tmp_path / "models" / "nnarx.json"
    loaded = NNARX.load(tmp_path / "models")
    for name in ("W1", "U1", "b1", "U0", "b0", "y_bias", "y_scale", "u_bias", "u_scale"):
        # float64 written with repr round-trips exactly
        assert torch.equal(getattr(loaded, name), getattr(trained.model, name)), name
    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.uniform(20.0, 60.0, (10, 24)))
    u = torch.from_numpy(rng.uniform(0.0, 1.0, (10, 2)))
    with torch.no_grad():
        assert torch.equal(loaded.step(x, u), trained.model.step(x, u))
    doc = json.loads(path.read_text())
    assert doc["seed"] == 1 and doc["training"]["max_epochs"] == 3
    assert doc["data_files"][0]["sha256"] == io.sha256_file(csv)
    assert doc["stability_residual"] == pytest.approx(trained.model.stability_residual(), rel=0)
    # same model -> same bytes
    again = loaded.save(tmp_path / "again.json", data_files=[csv], training={**trained.settings,
                                                                              "summary": trained.summary})
    assert again.read_bytes() == path.read_bytes()
    assert NNARX.load(path, expected={"N": 8, "hidden": 10}).N == 8


def _write(path, doc):
    path.write_text(json.dumps(doc))
    return path


@pytest.fixture()
def saved(trained, tmp_path):
    path = trained.model.save(tmp_path / "m.json")
    return path, json.loads(path.read_text())


def test_load_corrupt_and_truncated_files(saved):
    path, _ = saved
    text = path.read_text()
    path.write_text(text[: len(text) // 2])
    with pytest.raises(ValueError, match=r"m.json: not valid JSON .*corrupt or truncated"):
        NNARX.load(path)
    path.write_bytes(b"\x00\xff garbage")
    with pytest.raises(ValueError, match="not valid JSON"):
        NNARX.load(path)
    with pytest.raises(ValueError, match="no such model file"):
        NNARX.load(path.parent / "missing.json")


def test_load_truncated_weights(saved):
    path, doc = saved
    doc2 = json.loads(json.dumps(doc))
    doc["weights"]["U1"][3] = doc["weights"]["U1"][3][:-2]  # a ragged row
    with pytest.raises(ValueError, match=r"field 'weights.U1' is not a numeric array of shape \[10, 24\]"):
        NNARX.load(_write(path, doc))
    doc2["weights"]["U1"] = doc2["weights"]["U1"][:9]  # a missing row
    with pytest.raises(ValueError, match=r"field 'weights.U1' has shape \[9, 24\], expected \[10, 24\]"):
        NNARX.load(_write(path, doc2))


def test_load_other_architecture(saved):
    path, doc = saved
    doc["architecture"]["N"] = 4  # weights still of N = 8
    with pytest.raises(ValueError, match=r"field 'weights.U1' has shape \[10, 24\], expected \[10, 12\]"):
        NNARX.load(_write(path, doc))
    path2 = NNARX(N=4, hidden=6).save(path.parent / "small.json")
    with pytest.raises(ValueError, match=r"small.json: field 'architecture.N' is 4, expected 8"):
        NNARX.load(path2, expected={"N": 8})
    doc = json.loads(path2.read_text())
    doc["architecture"]["hidden"] = "ten"
    with pytest.raises(ValueError, match=r"field 'architecture.hidden' is 'ten', expected an integer"):
        NNARX.load(_write(path2, doc))


def test_load_wrong_kind_version_checksum_scaling(saved):
    path, doc = saved
    for edit, match in [
        (lambda d: d.update(kind="tcu_lib.ssid.LinearModel"), r"field 'kind' is 'tcu_lib.ssid.LinearModel'"),
        (lambda d: d.update(format_version=2), r"field 'format_version' is 2, expected 1"),
        (lambda d: d["weights"]["b0"].__setitem__(0, d["weights"]["b0"][0] + 1e-9), "field 'weights_sha256'"),
        (lambda d: d["scaling"].__setitem__("y_scale", [-1.0]), r"field 'scaling.y_scale' must be > 0"),
        (lambda d: d.pop("weights"), "field 'weights' is missing"),
        (lambda d: d["architecture"].update(dt=-1.0),
         r"field 'architecture.dt' is -1.0, expected a sampling period > 0 s"),
    ]:
        d = json.loads(json.dumps(doc))
        edit(d)
        with pytest.raises(ValueError, match=match):
            NNARX.load(_write(path, d))
    _write(path, [1, 2, 3])
    with pytest.raises(ValueError, match="must be a JSON object"):
        NNARX.load(path)


def test_model_argument_errors():
    with pytest.raises(ValueError, match="hidden must be an integer >= 1"):
        NNARX(hidden=0)
    with pytest.raises(ValueError, match="x must have last dimension 24"):
        NNARX().step(torch.zeros(23), torch.zeros(2))
    with pytest.raises(ValueError, match="u must have last dimension 2"):
        NNARX().eta(torch.zeros(24), torch.zeros(3))
    with pytest.warns(UserWarning, match="column 'u_cool' is constant"):
        df = pd.DataFrame({"t": DT * np.arange(5), "T_feed": np.arange(5.0), "u_heat": np.linspace(0, 1, 5),
                           "u_cool": np.zeros(5)})
        model = NNARX().fit_scaling(df)
    assert float(model.u_scale[1]) == 1.0 and float(model.y_bias[0]) == 2.0 and float(model.y_scale[0]) == 2.0
    model.fit_scaling(df, input_bounds=(0.0, [1.0, 0.5]))  # exact: midpoints and half ranges of the bounds
    assert model.u_bias.tolist() == [0.5, 0.25] and model.u_scale.tolist() == [0.5, 0.25]
    with pytest.raises(ValueError, match="input_bounds must be finite with hi > lo"):
        model.fit_scaling(df, input_bounds=(1.0, 0.0))
    with pytest.raises(ValueError, match=r"input_bounds must be \(lo, hi\)"):
        model.fit_scaling(df, input_bounds=(0.0, [1.0, 1.0, 1.0]))


@pytest.mark.slow
def test_training_leaves_torch_s_global_random_state_alone(data):
    """train() draws from its own generators only: the global torch RNG is the same before and after."""
    train, val = data
    torch.manual_seed(123)
    before = torch.random.get_rng_state().clone()
    nnarx.train(None, train, val, **SMALL)
    assert torch.equal(torch.random.get_rng_state(), before)


def test_both_model_loaders_say_the_same_for_a_missing_file(tmp_path):
    """NNARX.load and LinearModel.load raise the same ValueError for a missing file."""
    from tcu_lib.models.linear import LinearModel

    for load in (NNARX.load, LinearModel.load):
        with pytest.raises(ValueError, match=r"missing\.json: no such model file"):
            load(tmp_path / "missing.json")


def test_an_input_zero_in_all_data_is_absent_and_the_mpc_keeps_it_at_zero(tmp_path):
    """A heater-only unit's data: u_cool = 0 in every row. fit_scaling records it as absent (with
    input_bounds too: the bounds do not make it present), u_max is 0 for it, the record survives the file,
    and the NN-MPC's plans never cool, even from above the target (the heater can only stop)."""
    from tcu_lib.control import MPC

    df = simulate_test_system(300, np.random.default_rng(0)).assign(u_cool=0.0)
    m = NNARX(N=2, hidden=3, seed=0).fit_scaling([df], input_bounds=(0.0, 1.0))
    assert m.absent_inputs == ("u_cool",) and m.u_max.tolist() == [1.0, 0.0]
    assert NNARX(N=2, hidden=3, seed=0).fit_scaling([simulate_test_system(300, np.random.default_rng(0))]
                                                     ).absent_inputs == ()
    path = m.save(tmp_path / "nn.json")
    assert NNARX.load(path).absent_inputs == ("u_cool",)
    doc = json.loads(path.read_text())
    doc["scaling"]["absent_inputs"] = ["u_steam"]
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"field 'scaling\.absent_inputs' must be a list of input names"):
        NNARX.load(path)
    mpc = MPC(m, horizon=10)
    y = float(df.T_feed.iloc[50])
    x = np.array([y, 0.0, 0.0, y, 0.0, 0.0])  # N = 2 window at rest
    sol = mpc.solve(x, y - 5.0)
    assert np.max(np.abs(sol.u_plan[:, 1])) < 1e-12  # the bounds [0, 0], up to IPOPT's round-off
    assert mpc.step(x, y - 5.0)[1] == 0.0  # the applied input: snapped onto the bound


def test_the_model_period_is_a_parameter(tmp_path):
    """dt of the NNARX survives its file, and an MPC with it ticks every dt seconds; the MPC refuses a
    period that is not a whole number of plant seconds, with the value in the message."""
    from tcu_lib.control import MPC

    m = NNARX(N=2, hidden=3, seed=0, dt=12.0)
    assert NNARX.load(m.save(tmp_path / "nn.json")).dt == 12.0 and MPC(m, horizon=5).period_s == 12.0
    with pytest.raises(ValueError, match=r"MPC: model\.dt is the controller period, a whole number of "
                                         r"seconds >= 1 .* got 2\.5"):
        MPC(NNARX(N=2, hidden=3, seed=0, dt=2.5), horizon=5)
    with pytest.raises(ValueError, match=r"NNARX: dt must be a sampling period > 0 s, got 0"):
        NNARX(N=2, hidden=3, dt=0)
