"""The Chebyshev form of the SVM-LPV model (controllers_fmu/lpv/chebyshev.py) and its identification
(ChebLpvProblem): derivatives, the fixed evaluation order, the deterministic solve, the cancellation
factor that told the RBF optimum from a well-posed model."""

from __future__ import annotations

import numpy as np
import pytest

from controllers_fmu.lpv import ChebLpvProblem, cancellation_factor, fit_svm_lpv
from controllers_fmu.lpv import synthetic as syn
from controllers_fmu.lpv.chebyshev import ChebKernel, basis_values, cheb_tables, total_degree_indices
from controllers_fmu.lpv.svm import det_cholesky_solve


@pytest.fixture(scope="module")
def data():
    U = syn.aprbs(800, seed=2)
    X = syn.simulate_true(U, noise_std=0.002, seed=3)
    return X, U


@pytest.fixture(scope="module")
def model(data):
    X, U = data
    return ChebLpvProblem(X[:-1], U, X[1:], max_degree=3).fit([1e5, 1e5, 1e5], 3, decay=4.0)


def test_total_degree_basis_is_ordered_and_nested():
    d4 = total_degree_indices(2, 4)
    assert len(d4) == 15 and np.array_equal(d4[:10], total_degree_indices(2, 3))
    assert np.all(np.diff(d4.sum(1)) >= 0)
    assert len(total_degree_indices(3, 3)) == 20


def test_tables_are_chebyshev_polynomials_and_their_derivatives():
    x = 0.37
    T, D, D2 = cheb_tables(x, 6, 2)
    for n in range(7):
        assert T[n] == pytest.approx(np.cos(n * np.arccos(x)), abs=1e-14)
    h = 1e-6
    Tp, Tm = cheb_tables(x + h, 6)[0], cheb_tables(x - h, 6)[0]
    np.testing.assert_allclose(D, (np.array(Tp) - Tm) / (2 * h), atol=1e-7)
    Dp, Dm = cheb_tables(x + h, 6, 1)[1], cheb_tables(x - h, 6, 1)[1]
    np.testing.assert_allclose(D2, (np.array(Dp) - Dm) / (2 * h), atol=1e-6)


def test_value_gradient_and_hessian_contraction(model):
    k = model.kernel
    u = np.array([42.0, 3.5, 85.0])
    v, g, h = k.vec_grad_hess(u)
    eps = 1e-5
    for j in range(3):
        du = np.zeros(3)
        du[j] = eps
        np.testing.assert_allclose((k.vec(u + du) - k.vec(u - du)) / (2 * eps), g[:, j], atol=1e-7 * np.abs(g).max())
        gp, gm = k.vec_and_grad(u + du)[1], k.vec_and_grad(u - du)[1]
        np.testing.assert_allclose((gp - gm) / (2 * eps), h[:, :, j], atol=1e-6 * max(np.abs(h).max(), 1.0))
    vl, gl, cache = k.eval_lists(u.tolist(), True)
    assert vl == v.tolist() and np.array_equal(np.array(gl).reshape(21, 3), g)
    om = np.random.default_rng(0).normal(size=21)
    np.testing.assert_allclose(k.hess_contract(cache, om), np.einsum("q,qab->ab", om, h), rtol=1e-12, atol=1e-12)


def test_every_sum_runs_term_after_term(model):
    """The documented order (the C MPC's): v_q = ((b_0 W_0q + b_1 W_1q) + b_2 W_2q) + ..., bit for bit."""
    k = model.kernel
    rng = np.random.default_rng(1)
    for _ in range(20):
        u = [rng.uniform(10, 80), rng.uniform(-2, 11), rng.uniform(70, 100)]
        b = basis_values(np.array([[(u[0] - k.p_offset[0]) / k.p_scale[0], (u[1] - k.p_offset[1]) / k.p_scale[1]]]),
                         k.degrees)[0]
        acc = b[0] * k.w[0]
        for j in range(1, b.size):
            acc = acc + b[j] * k.w[j]
        assert np.array_equal(acc, k.vec(u)) and np.array_equal(acc, k.vec_batch(np.array([u[:2]]))[0])


def test_speed_slice_is_the_model_at_that_speed():
    rng = np.random.default_rng(3)
    deg = total_degree_indices(3, 2)
    w = rng.normal(size=(len(deg), 21))
    from controllers_fmu.lpv import SvmLpvModel

    m = SvmLpvModel(deg.astype(float), 0.0, [45.0, 4.5, 1750.0], [35.0, 6.5, 750.0], [0, 1, 3], w[:, :9], w[:, 9:18],
                    w[:, 18:], {"exogenous": ["speed_rpm"], "u_min": [10, -2, 70, 1000], "u_max": [80, 11, 100, 2500]},
                    basis="chebyshev")
    s = m.at_speed(2100.0)
    u = np.array([50.0, 2.0, 90.0])
    np.testing.assert_allclose(s.kernel.vec(u), m.kernel.vec([*u, 2100.0]), rtol=1e-13, atol=1e-13)
    assert isinstance(m.u_kernel().scaled(m.exogenous_factors([2100.0])), ChebKernel)


def test_deterministic_solve_is_accurate():
    rng = np.random.default_rng(4)
    A = rng.normal(size=(40, 40))
    H = A @ A.T + 1e-3 * np.eye(40)
    b = rng.normal(size=(40, 2))
    x = det_cholesky_solve(H, b)
    np.testing.assert_allclose(H @ x, b, atol=1e-9)
    with pytest.raises(np.linalg.LinAlgError):
        det_cholesky_solve(-np.eye(3), np.ones(3))


def test_decay_penalises_the_high_degrees(data):
    X, U = data
    prob = ChebLpvProblem(X[:-1], U, X[1:], max_degree=3)
    pen = prob.penalty(3, 10.0)
    assert pen.size == prob.n_basis(3) * prob.nz and pen.max() == 1000.0 and pen.min() == 1.0
    hi = prob.degrees[: prob.n_basis(3)].sum(1) == 3
    w_plain = np.abs(prob.fit([1e2] * 3, 3, 1.0).WA[hi]).max()
    w_decay = np.abs(prob.fit([1e2] * 3, 3, 1e3).WA[hi]).max()
    assert w_decay < 0.1 * w_plain
    with pytest.raises(ValueError, match="decay"):
        prob.fit([1e2] * 3, 3, 0.5)


def test_cancellation_factor_tells_a_wide_rbf_from_the_chebyshev_form(data, model):
    """The measure the issue asked for: a wide RBF kernel (its optimum on the engine's data) cancels by
    orders of magnitude more than the Chebyshev form of the same data."""
    X, U = data
    rbf = fit_svm_lpv(X[:-1], U, X[1:], gamma=1e7, sigma=30.0, n_centers=100)
    c_rbf, c_cheb = cancellation_factor(rbf, X, U), cancellation_factor(model, X, U)
    assert c_cheb < 1e3 and c_rbf > 1e3 * c_cheb, (c_rbf, c_cheb)
