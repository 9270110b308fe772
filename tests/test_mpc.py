"""Tests of the MPC cores (controllers_fmu.mpc): safety, fallbacks, exactness, tracking, slack."""

from __future__ import annotations

import dataclasses
import math

import casadi  # noqa: F401 - a hard dependency of the exact reference (IPOPT): missing, the suite fails
import numpy as np
import pytest

from controllers_fmu.base import Measurement
from controllers_fmu.mpc import STATUS_DOC, LinearMpc, LpvMpc, MpcConfig, fastpath
from controllers_fmu.mpc.config import PAPER_W_FUEL
from controllers_fmu.mpc.problem import (
    ModelEvaluator,
    QpBuilder,
    forward_sensitivity,
    newton_correction,
    ocp_cost,
    rollout,
    split,
)
from controllers_fmu.mpc.synthetic import (
    ConstantModel,
    SyntheticKernelSpec,
    SyntheticSvmLpvModel,
    linearised_model,
    simulate_step,
)

U_MIN = np.array(MpcConfig().u_min)
U_MAX = np.array(MpcConfig().u_max)
METHODS = ("newton", "gauss_newton", "frozen")


@pytest.fixture(scope="module")
def lpv() -> SyntheticSvmLpvModel:
    return SyntheticSvmLpvModel(SyntheticKernelSpec(n_centers=400, seed=3))


def meas(x: np.ndarray, ref: float) -> Measurement:
    return Measurement(float(ref), float(x[0]), float(x[1]), float(x[2]), 1500.0)


def closed_loop(ctrl, plant, refs, x0=(150.0, 150.0, 250.0)):
    x = np.array(x0, dtype=float)
    xs, us, diags = [], [], []
    for r in refs:
        cmd = ctrl.step(meas(x, r))
        xs.append(x.copy())
        us.append(cmd.u)
        diags.append(cmd.diagnostics)
        x = simulate_step(plant, x, cmd.u)
    return np.array(xs), np.array(us), diags


def in_box(u: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(u)) and np.all(u >= U_MIN) and np.all(u <= U_MAX))


# ---------------------------------------------------------------- reference predictions (tests only)
def affine_frozen(v: np.ndarray, x0: np.ndarray, horizon: int, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact affine prediction for frozen (A, B, c): x(k+i) = a_i + M_i u, i = 1..Np.

    Recursion P_i = A P_{i-1} + [B | c + d], P_0 = [0 | x0], P_i = [M_i | a_i].
    Returns (a (Np, 3), M (Np, 3, 3)).
    """
    a_m, b_m, c_v = split(v)
    e = np.empty((3, 4))
    e[:, :3] = b_m
    e[:, 3] = c_v + d
    p = np.zeros((3, 4))
    p[:, 3] = x0
    out = np.empty((horizon, 3, 4))
    for i in range(horizon):
        p = a_m @ p + e
        out[i] = p
    return out[:, :, 3], out[:, :, :3]


def affine_newton(
    v: np.ndarray, g: np.ndarray, hs: np.ndarray, x0: np.ndarray, u0: np.ndarray, horizon: int, d: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First- and second-order prediction about u0 including the dependence of A, B, c on u (through p).

    x_i = A(u) x_{i-1} + B(u) u + c(u) + d,
    D_i = dx_i/du = A D_{i-1} + B + [dA/du_k x_{i-1} + dB/du_k u + dc/du_k]_k,
    x(k+i) ~= x_i(u0) + D_i (u - u0) = a_i + M_i u with a_i = x_i - D_i u0; and the second
    derivatives S_i = d2 x_i / du2 (Np, 3, 3, 3) [r, k, l]:

    S_i[:, k, l] = A_kl x_{i-1} + A_k D_{i-1}[:, l] + A_l D_{i-1}[:, k] + A S_{i-1}[:, k, l]
                   + B_kl u + B_k e_l + B_l e_k + c_kl
    (subscripts: derivatives with respect to u_k, u_l; e_k unit vector).
    """
    a_m, b_m, c_v = split(v)
    ga = g[:9].reshape(3, 3, 3).transpose(0, 2, 1)  # [r, k, c] = dA[r, c]/du_k
    gb = g[9:18].reshape(3, 3, 3).transpose(0, 2, 1)
    gc = g[18:21]  # [r, k]
    ha = hs[:9].reshape(3, 3, 3, 3).transpose(0, 2, 3, 1)  # [r, k, l, c]
    hb = hs[9:18].reshape(3, 3, 3, 3).transpose(0, 2, 3, 1)
    hc = hs[18:21]  # [r, k, l]
    const_k = gb @ u0 + gc  # [r, k]
    # B_k e_l + B_l e_k: gb[r, k, l] + gb[r, l, k]
    const_kl = hb @ u0 + hc + gb + gb.transpose(0, 2, 1)
    w = b_m @ u0 + c_v + d
    x = x0
    dmat = np.zeros((3, 3))
    smat = np.zeros((3, 3, 3))
    xs = np.empty((horizon, 3))
    ms = np.empty((horizon, 3, 3))
    ss = np.empty((horizon, 3, 3, 3))
    for i in range(horizon):
        ad = ga @ dmat  # [r, k, l] = sum_c dA[r,c]/du_k D[c, l]
        smat = ha @ x + ad + ad.transpose(0, 2, 1) + np.tensordot(a_m, smat, axes=(1, 0)) + const_kl
        dmat = a_m @ dmat + b_m + ga @ x + const_k
        x = a_m @ x + w
        xs[i] = x
        ms[i] = dmat
        ss[i] = smat
    aff = xs - ms @ u0
    return aff, ms, ss


# ---------------------------------------------------------------- derivatives / fast path
def test_kernel_evaluator_matches_model_and_finite_differences(lpv):
    ev = ModelEvaluator(lpv)
    assert ev.kernel is not None and list(np.flatnonzero(ev.sched_mask)) == [0, 1]
    u = np.array([37.0, 3.3, 88.0])
    x0 = np.zeros(3)
    a, b, c = lpv.matrices(lpv.scheduling(x0, u))
    v = ev.vec(x0, u)
    np.testing.assert_allclose(v, np.concatenate([a.ravel(), b.ravel(), c]), rtol=1e-9, atol=1e-9)
    v2, g, hfun = ev.vec_grad_hessfn(x0, u)
    _, _, hs = ev.kernel.vec_grad_hess(u)
    gf = np.zeros((21, 3))
    for j in range(3):
        e = np.eye(3)[j] * 1e-5
        gf[:, j] = (ev.vec(x0, u + e) - ev.vec(x0, u - e)) / 2e-5
    np.testing.assert_allclose(g, gf, atol=1e-6 * (1 + np.abs(gf).max()))
    om = np.random.default_rng(0).normal(size=21)
    np.testing.assert_allclose(hfun(om), np.einsum("q,qkl->kl", om, hs), atol=1e-9)


def test_fast_path_matches_numpy_reference(lpv):
    cfg = MpcConfig()
    ev = ModelEvaluator(lpv)
    x0 = np.array([180.0, 140.0, 320.0])
    u0 = np.array([33.0, 4.0, 80.0])
    up = np.array([35.0, 5.0, 85.0])
    d = np.array([1.0, 0.0, -5.0])
    v, g, hs = ev.kernel.vec_grad_hess(u0)
    sq = fastpath.ScalarQp(cfg.w_torque, cfg.w_nox, cfg.w_fuel, cfg.w_du, cfg.w_slack_quadratic,
                           cfg.w_slack_linear, cfg.nox_min_ppm, cfg.nox_max_ppm, cfg.u_min, cfg.u_max, cfg.horizon)
    qb = QpBuilder(cfg)
    for gg in (None, g):
        xs, ds = forward_sensitivity(v, gg, x0, u0, cfg.horizon, d)
        xl, dl, h, f3, const, rows, an, j, s, used = sq.linearise(
            v.tolist(), None if gg is None else gg.ravel().tolist(), x0.tolist(), u0.tolist(), d.tolist(), 200.0,
            up.tolist())
        np.testing.assert_allclose(np.array(xl), xs, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(np.array(dl).reshape(-1, 3, 3), ds, rtol=1e-12, atol=1e-9)
        # QP data (condensed in the same pass) against the numpy builder
        qp = qb.build(xs[1:], ds[1:], u0, 200.0, up)
        qs = sq.qp(h, f3, const, rows, an)
        for name in ("H", "f", "A", "bupper", "blower"):
            np.testing.assert_allclose(getattr(qs, name), getattr(qp, name), rtol=1e-12, atol=1e-9)
        assert math.isclose(qs.const, qp.const, rel_tol=1e-12) and not used
        # the merit is the true cost (with the held bias) of u0
        jr, sr, _ = ocp_cost(cfg, ev, x0, u0, up, 200.0, d)
        assert math.isclose(j, jr, rel_tol=1e-12) and math.isclose(s, sr, abs_tol=1e-9)
        # input 2 (VGT) does not move this model's scheduling: the shortcut for its column is exact
        sq2 = fastpath.ScalarQp(cfg.w_torque, cfg.w_nox, cfg.w_fuel, cfg.w_du, cfg.w_slack_quadratic,
                                cfg.w_slack_linear, cfg.nox_min_ppm, cfg.nox_max_ppm, cfg.u_min, cfg.u_max,
                                cfg.horizon, scheduled=(True, True, False))
        out2 = sq2.linearise(v.tolist(), None if gg is None else gg.ravel().tolist(), x0.tolist(), u0.tolist(),
                             d.tolist(), 200.0, up.tolist())
        np.testing.assert_allclose(np.array(out2[1]), np.array(dl), rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(out2[2], h, rtol=1e-13)
    # a second-order term enters H, f and const as the expansion about u0 (when H + term is positive definite)
    term = [0.01, 0.002, 0.0, 0.002, 0.03, 0.0, 0.0, 0.0, 0.0]
    h2, f2, c2, used = fastpath.add_hessian_term(h, f3, const, term, u0.tolist())
    assert used
    np.testing.assert_allclose(np.array(h2) - h, term, atol=1e-15)
    uq = np.array([30.0, 6.0, 90.0])
    q_old = 0.5 * uq @ np.reshape(h, (3, 3)) @ uq + np.dot(f3, uq) + const
    q_new = 0.5 * uq @ np.reshape(h2, (3, 3)) @ uq + np.dot(f2, uq) + c2
    dq = uq - u0
    assert math.isclose(q_new - q_old, 0.5 * dq @ np.reshape(term, (3, 3)) @ dq, rel_tol=1e-9)
    assert not fastpath.add_hessian_term(h, f3, const, [-1e3] + [0.0] * 8, u0.tolist())[3]
    # exact second derivatives of the prediction (reference recursion) vs the adjoint
    _, mats, ss = affine_newton(v, g, hs, x0, u0, cfg.horizon, d)
    np.testing.assert_allclose(mats, ds[1:], atol=1e-9)
    mu = np.random.default_rng(1).normal(size=(cfg.horizon, 3))
    ref = np.einsum("ir,irkl->kl", mu, ss)
    np.testing.assert_allclose(newton_correction(v, g, hs, xs, ds, u0, mu), ref, atol=1e-9)
    mu2 = mu.copy()
    mu2[:, 1] = 0.0
    om, t = fastpath.newton_terms(v.tolist(), g.ravel().tolist(), [list(r) for r in xs], [list(r.ravel()) for r in ds],
                                  u0.tolist(), [(m[0], m[2]) for m in mu2])
    tt = np.array(t).reshape(3, 3)
    np.testing.assert_allclose(ev.kernel.hess_contract(ev.kernel.vec_grad_cache(u0)[2], np.array(om)) + tt + tt.T,
                               np.einsum("ir,irkl->kl", mu2, ss), atol=1e-9)
    # frozen affine prediction is exact for frozen matrices
    aff, m0 = affine_frozen(v, x0, cfg.horizon, d)
    np.testing.assert_allclose(aff + m0 @ up, rollout(v, x0, up, cfg.horizon, d), atol=1e-9)


# ---------------------------------------------------------------- safety
@pytest.mark.parametrize("method", METHODS)
def test_commands_finite_and_in_box(lpv, method):
    rng = np.random.default_rng(7)
    ctrl = LpvMpc(lpv, MpcConfig(scheduling_method=method))
    for _ in range(60):
        x = np.array([rng.uniform(-100, 700), rng.uniform(60, 350), rng.uniform(0, 2500)])
        cmd = ctrl.step(meas(x, rng.uniform(-50, 700)))
        assert in_box(cmd.u)
        assert all(math.isfinite(v) for v in cmd.diagnostics.values())
        assert int(cmd.diagnostics["solver_status"]) in STATUS_DOC


@pytest.mark.parametrize("field", ["torque_ref_Nm", "torque_Nm", "p_man_kPa", "nox_ppm", "speed_rpm"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_measurement_raises(lpv, field, bad):
    ctrl = LpvMpc(lpv)
    kw = dict(torque_ref_Nm=200.0, torque_Nm=150.0, p_man_kPa=150.0, nox_ppm=250.0, speed_rpm=1500.0)
    kw[field] = bad
    with pytest.raises(ValueError, match=field):
        ctrl.step(Measurement(**kw))
    lin = LinearMpc(linearised_model())
    with pytest.raises(ValueError):
        lin.step(Measurement(**kw))


def _garbage_solvers():
    def raises(qp, tol):
        raise RuntimeError("injected")

    def nan(qp, tol):
        return np.full(4, np.nan), 0.0, 1, None

    def out_of_box(qp, tol):
        return np.array([500.0, 50.0, 0.0, 0.0]), 0.0, 1, None

    def infeasible(qp, tol):
        return np.zeros(4), 0.0, -1, None

    def wrong_shape(qp, tol):
        return np.zeros(2), 0.0, 1, None

    return [raises, nan, out_of_box, infeasible, wrong_shape]


@pytest.mark.parametrize("solver", _garbage_solvers(), ids=lambda f: f.__name__)
def test_fallback_on_injected_solver_failure(lpv, solver):
    u_init = (30.0, 4.0, 90.0)
    for ctrl in (LpvMpc(lpv, MpcConfig(u_init=u_init), qp_solver=solver),
                 LinearMpc(linearised_model(), MpcConfig(u_init=u_init), qp_solver=solver)):
        for _ in range(3):
            cmd = ctrl.step(meas(np.array([150.0, 150.0, 250.0]), 250.0))
            assert cmd.diagnostics["solver_status"] == 3
            np.testing.assert_array_equal(cmd.u, np.array(u_init))  # previous move held
            assert in_box(cmd.u)


def test_fallback_after_first_iteration_and_model_failure(lpv):
    calls = {"n": 0}
    from controllers_fmu.mpc.problem import daqp_solve

    def second_fails(qp, tol):
        calls["n"] += 1
        if calls["n"] % 2 == 0:
            raise RuntimeError("injected")
        return daqp_solve(qp, tol)

    ctrl = LpvMpc(lpv, MpcConfig(u_init=(10.0, 11.0, 70.0)), qp_solver=second_fails)
    cmd = ctrl.step(meas(np.array([150.0, 150.0, 250.0]), 350.0))  # big move: needs > 1 QP
    assert cmd.diagnostics["solver_status"] == 2 and cmd.diagnostics["iterations"] >= 2
    assert in_box(cmd.u)

    class NanModel:
        def scheduling(self, x, u):
            return np.asarray(u)[:2]

        def matrices(self, p):
            return np.full((3, 3), np.nan), np.eye(3), np.zeros(3)

    class RaisingModel(NanModel):
        def matrices(self, p):
            raise FloatingPointError("injected")

    for model in (NanModel(), RaisingModel()):
        c2 = LpvMpc(model, MpcConfig(u_init=(20.0, 1.0, 75.0)))
        cmd = c2.step(meas(np.array([150.0, 150.0, 250.0]), 200.0))
        assert cmd.diagnostics["solver_status"] == 4
        np.testing.assert_array_equal(cmd.u, [20.0, 1.0, 75.0])


def test_u_init_outside_box_is_clipped(lpv):
    ctrl = LpvMpc(lpv, MpcConfig(u_init=(500.0, -40.0, 0.0)), qp_solver=_garbage_solvers()[0])
    cmd = ctrl.step(meas(np.array([150.0, 150.0, 250.0]), 200.0))
    np.testing.assert_array_equal(cmd.u, [80.0, -2.0, 70.0])


# ---------------------------------------------------------------- optimality
def test_newton_agrees_with_ipopt_over_closed_loop(lpv):
    from controllers_fmu.mpc.suboptimality import compare_fast_exact

    rng = np.random.default_rng(0)
    refs = np.repeat(rng.uniform(60, 360, 4), 12)
    # the default weights: a mildly non-convex NLP with one optimum per cycle
    rep = compare_fast_exact(lpv, lambda x, u: simulate_step(lpv, x, u), refs, np.array([150.0, 150.0, 250.0]))
    s = rep.summary()
    assert s["exact_nonzero_status"] == 0
    assert set(np.unique(rep.status_fast)) <= {0.0, 1.0} and s["fast_nonzero_status"] <= 2  # rare cap hits
    assert s["rel_gap_max"] < 1e-5  # cost within 1e-5 relative of IPOPT at every cycle
    assert s["du_fuel_mg_max"] < 0.1 and s["du_soi_deg_max"] < 0.1 and s["du_vgt_pct_max"] < 0.1
    assert s["cost_gap_min"] > -1e-4  # IPOPT never meaningfully better or worse than tolerance


def test_newton_agrees_with_ipopt_with_heavy_torque_weight(lpv):
    """With a heavy torque weight (1.0, the paper's w_fuel) the NLP has several local minima at
    reference steps: SQP and IPOPT may land in different ones on a few cycles, in
    either direction; elsewhere they agree to solver tolerance."""
    from controllers_fmu.mpc.suboptimality import compare_fast_exact

    rng = np.random.default_rng(0)
    refs = np.repeat(rng.uniform(60, 360, 4), 12)
    cfg = MpcConfig(w_torque=1.0, w_fuel=PAPER_W_FUEL, w_slack_quadratic=100.0, w_slack_linear=1e4)
    rep = compare_fast_exact(lpv, lambda x, u: simulate_step(lpv, x, u), refs, np.array([150.0, 150.0, 250.0]), cfg)
    s = rep.summary()
    assert s["exact_nonzero_status"] == 0
    assert s["rel_gap_median"] < 1e-6
    assert np.mean(np.asarray(rep.rel_gap) > 1e-4) < 0.1  # different local minima on < 10 % of cycles
    assert s["rel_gap_max"] < 1e-2


# ---------------------------------------------------------------- cold start, non-convex region (issue 14, item 5)
@pytest.fixture(scope="module")
def shipped():
    """The shipped 1500 rpm SVM-LPV model, a fast and an exact (IPOPT) controller on it."""
    from pathlib import Path

    from controllers_fmu.lpv import SvmLpvModel
    from controllers_fmu.mpc.exact import ExactLpvMpc

    path = Path(__file__).resolve().parents[1] / "controllers_fmu" / "artifacts" / "svm_lpv_1500rpm.npz"
    model = SvmLpvModel.load(path)
    return model, ExactLpvMpc(model, MpcConfig())


def _global_optimum(exact, x, ref, u_prev, d):
    """The best IPOPT solution from every corner of the box and from u_prev: the reference the fast
    method is held to (true cost, exact rollout)."""
    import itertools

    cfg = exact.cfg
    best = (math.inf, None)
    for start in [*itertools.product(*zip(cfg.u_min, cfg.u_max, strict=True)), tuple(u_prev)]:
        u, _s, _c, status, _t = exact.solve(x, ref, u_prev, d, np.array(start))
        if status == 0:
            j = ocp_cost(cfg, exact.evaluator, x, u, u_prev, ref, d)[0]
            best = min(best, (j, u), key=lambda t: t[0])
    return best


def _fresh_step(model, cfg, x, u_prev, ref, d):
    """One step of a fresh controller (as after a reset or an FMU start) from the given previous move
    and bias estimate."""
    ctrl = LpvMpc(model, cfg)
    ctrl.u_prev = np.array(u_prev, dtype=float)
    ctrl.d = np.array(d, dtype=float)
    return ctrl.step(meas(np.array(x), ref))


#: Issue 14's cold-start example at 1500 rpm: x, u(k-1), torque reference. The first QP step runs
#: SOI from its upper bound to its lower one (clipped); the old test then declared convergence after
#: 2 QPs at (63.5, -1.1, 93.3), 1.1 % above the optimum (65.19, 1.70, 92.81).
COLD = ((123.1, 117.8, 130.3), (36.49, 11.0, 92.83), 313.3)

#: Points where one SQP run stops at a local minimum far above the global one, and the second starts
#: reach the global one (default NOx limit, NOx bias estimate only): found on the shipped model by
#: ``python benchmarks/find_mpc_points.py`` (kind non_convex; one run 37-83 % above there). The points
#: belong to the model: re-find them when it is re-identified (issue 14's, 15's and the RBF model's
#: points no longer are non-convex on the Chebyshev model of issue 27).
#: Rows: x, u(k-1), torque reference, NOx bias estimate.
NON_CONVEX = (
    ((436.844, 230.022, 739.856), (18.8826, 8.5607, 97.7486), 230.459, -274.1811),
    ((181.44, 113.452, 819.994), (72.5321, 6.0978, 80.9636), 248.932, 194.2274),
    ((291.127, 230.157, 51.818), (37.3742, 10.8242, 98.3342), 339.977, -132.8646),
    ((285.941, 251.703, 578.661), (33.057, 9.2667, 80.2413), 174.748, -211.1549),
)


def test_cold_start_does_not_accept_a_clipped_step(shipped):
    model, exact = shipped
    x, up, ref = COLD
    j_opt, u_opt = _global_optimum(exact, np.array(x), ref, np.array(up), np.zeros(3))
    cmd = _fresh_step(model, MpcConfig(), x, up, ref, np.zeros(3))
    assert cmd.diagnostics["solver_status"] == 0
    j = ocp_cost(exact.cfg, exact.evaluator, np.array(x), cmd.u, np.array(up), ref, np.zeros(3))[0]
    # a step-length test stopped 1.1e-2 above; the verified optimum (KKT residual below KKT_TOL) is
    # at the best IPOPT start to within IPOPT's own tolerance
    assert (j - j_opt) / j_opt < 1e-7
    np.testing.assert_allclose(cmd.u, u_opt, atol=2e-3)
    # stopped short by the cap after the same 2 QPs, it says so
    cmd2 = _fresh_step(model, MpcConfig(max_iterations=2), x, up, ref, np.zeros(3))
    assert cmd2.diagnostics["iterations"] == 2 and cmd2.diagnostics["solver_status"] == 1


@pytest.mark.parametrize("point", NON_CONVEX, ids=lambda p: f"nox{p[0][2]:.0f}")
def test_non_convex_region_finds_the_global_minimum(shipped, point):
    model, exact = shipped
    x, up, ref, d_nox = point
    d = np.array([0.0, 0.0, d_nox])
    j_opt, u_opt = _global_optimum(exact, np.array(x), ref, np.array(up), d)
    cmd = _fresh_step(model, MpcConfig(), x, up, ref, d)
    j = ocp_cost(exact.cfg, exact.evaluator, np.array(x), cmd.u, np.array(up), ref, d)[0]
    assert cmd.diagnostics["solver_status"] == 0
    assert (j - j_opt) / j_opt < 1e-7
    np.testing.assert_allclose(cmd.u, u_opt, atol=2e-3)
    # the problem really is non-convex there: one SQP run (no second start) stops at the other minimum
    class OneStart(LpvMpc):
        def _second_starts(self, run):
            return []

    one = OneStart(model, MpcConfig())
    one.u_prev, one.d = np.array(up), d.copy()
    j1 = ocp_cost(exact.cfg, exact.evaluator, np.array(x), one.step(meas(np.array(x), ref)).u, np.array(up), ref, d)[0]
    # 37-83 % above on the Chebyshev model (14-17 % on the model of issue 14, 8.5 % on issue 15's)
    assert (j1 - j_opt) / j_opt > 0.05


def test_frozen_scheduling_is_a_suboptimal_fixed_point(lpv):
    """The frozen iteration ignores dA/du etc.: measurably worse than the exact NLP, but close."""
    from controllers_fmu.mpc.suboptimality import compare_fast_exact

    refs = np.full(15, 250.0)
    rep = compare_fast_exact(lpv, lambda x, u: simulate_step(lpv, x, u), refs, np.array([150.0, 150.0, 250.0]),
                             MpcConfig(scheduling_method="frozen", max_iterations=30))
    s = rep.summary()
    assert s["cost_gap_min"] > -1e-4
    assert s["rel_gap_max"] < 2e-2
    assert s["rel_gap_median"] > 1e-6  # not the optimum


def test_linear_mpc_solution_is_the_qp_optimum():
    """On a linear model the OCP is a QP: compare with a brute-force grid search of the true cost."""
    model = linearised_model()
    cfg = MpcConfig(bias_states=(False, False, False))
    ctrl = LinearMpc(model, cfg)
    x0 = np.array([120.0, 140.0, 300.0])
    cmd = ctrl.step(meas(x0, 260.0))
    ev = ModelEvaluator(model)
    up = np.array(cfg.u_mid)
    j_opt = ocp_cost(cfg, ev, x0, cmd.u, up, 260.0)[0]
    rng = np.random.default_rng(0)
    for _ in range(300):
        u = cmd.u + rng.normal(scale=[0.5, 0.2, 0.5])
        u = np.clip(u, U_MIN, U_MAX)
        assert ocp_cost(cfg, ev, x0, u, up, 260.0)[0] >= j_opt - 1e-7


# ---------------------------------------------------------------- closed-loop behaviour
def test_tracking_constant_reference_on_linear_plant():
    """Tracking weights (no fuel/NOx reward), exact linear model: settles on the reference."""
    plant = linearised_model()
    cfg = MpcConfig(w_fuel=0.0, w_nox=0.0, bias_states=(False, False, False))
    _, _, _ = closed_loop(LinearMpc(plant, cfg), plant, [200.0] * 5)
    xs, _, _ = closed_loop(LinearMpc(plant, cfg), plant, [200.0] * 120)
    assert abs(xs[-1, 0] - 200.0) < 0.01 * 200.0


def test_bias_estimator_removes_offset_from_model_mismatch():
    """Plant gains 15 % above the model: without the estimate a steady offset stays, with it the
    closed loop lands on the same steady torque as the matched loop."""
    model = linearised_model()
    plant = linearised_model(gain_scale=1.15)
    base = dict(w_fuel=0.0, w_nox=0.0)
    off = closed_loop(LinearMpc(model, MpcConfig(**base, bias_states=(False, False, False))), plant, [200.0] * 150)[0]
    on = closed_loop(LinearMpc(model, MpcConfig(**base, bias_states=(True, False, True))), plant, [200.0] * 150)[0]
    err_off = abs(off[-1, 0] - 200.0)
    err_on = abs(on[-1, 0] - 200.0)
    assert err_on < 0.01 * 200.0
    assert err_off > 3.0 * err_on


def test_lpv_mpc_tracks_with_tracking_weights(lpv):
    cfg = MpcConfig(w_fuel=0.0, w_nox=0.0, bias_states=(False, False, False))
    xs, _, diags = closed_loop(LpvMpc(lpv, cfg), lpv, [220.0] * 80)
    assert abs(xs[-1, 0] - 220.0) < 0.01 * 220.0
    assert all(d["solver_status"] == 0 for d in diags)


def test_nox_soft_constraint_active_and_slack(lpv):
    """NOx limit below what the move would like: predictions stay <= limit + slack (slack ~0 when a
    feasible move exists); an unreachable limit gives slack > 0 and still a prediction <= limit + s."""
    for limit, expect_slack in ((200.0, False), (5.0, True)):
        cfg = MpcConfig(nox_max_ppm=limit, w_fuel=0.0, w_nox=0.0, bias_states=(False, False, False))
        ctrl = LpvMpc(lpv, cfg)
        x = np.array([150.0, 150.0, 250.0])
        for _ in range(40):
            cmd = ctrl.step(meas(x, 330.0))
            plan = ctrl.predicted_plan()
            s = cmd.diagnostics["slack_ppm"]
            assert plan is not None and np.all(plan[:, 2] <= limit + s + 1e-3)
            x = simulate_step(lpv, x, cmd.u)
        if expect_slack:
            assert s > 1.0
        else:
            assert s < 1e-3
            assert x[2] <= limit + 1.0  # the plant (= model) obeys it too
    # the unconstrained controller would exceed 200 ppm here (so the test above is not vacuous)
    free = LpvMpc(lpv, MpcConfig(nox_max_ppm=1e4, w_fuel=0.0, w_nox=0.0, bias_states=(False, False, False)))
    xs, _, _ = closed_loop(free, lpv, [330.0] * 40)
    assert xs[-1, 2] > 220.0


def test_deterministic_and_reset(lpv):
    refs = [120.0] * 10 + [300.0] * 15 + [200.0] * 10
    runs = []
    for _ in range(2):
        ctrl = LpvMpc(lpv)
        runs.append(closed_loop(ctrl, lpv, refs)[1])
    np.testing.assert_array_equal(runs[0], runs[1])
    ctrl.reset()
    np.testing.assert_array_equal(closed_loop(ctrl, lpv, refs)[1], runs[0])


# ---------------------------------------------------------------- config / API
def test_config_validation():
    MpcConfig()
    for bad in (dict(horizon=0), dict(w_torque=-1.0), dict(w_du=(0.1, 0.0, 0.1)), dict(u_min=(80.0, -2.0, 70.0)),
                dict(scheduling_method="magic"), dict(max_iterations=0), dict(bias_gain=0.0),
                dict(nox_min_ppm=600.0), dict(w_slack_quadratic=0.0)):
        with pytest.raises(ValueError):
            dataclasses.replace(MpcConfig(), **bad)


def test_linear_mpc_rejects_lpv_model(lpv):
    with pytest.raises(ValueError):
        LinearMpc(lpv)
    lin = LinearMpc(ConstantModel(np.eye(3) * 0.5, np.eye(3), np.zeros(3)))
    assert lin.is_linear


def test_diagnostics_keys(lpv):
    cmd = LpvMpc(lpv).step(meas(np.array([150.0, 150.0, 250.0]), 200.0))
    assert set(cmd.diagnostics) == {"solve_time_ms", "t_model_ms", "t_build_ms", "t_solve_ms", "solver_status",
                                    "slack_ppm", "cost", "iterations"}
    d = cmd.diagnostics
    assert d["solve_time_ms"] >= d["t_model_ms"] + d["t_build_ms"] + d["t_solve_ms"] - 1e-9


def test_works_through_the_project_svm_lpv_and_arx_classes(lpv):
    """Same commands when the kernel form is wrapped in controllers_fmu.lpv.SvmLpvModel / ArxModel."""
    import controllers_fmu.lpv as lpv_mod

    kf = lpv.kernel_form()
    m = lpv_mod.SvmLpvModel(kf["centers"], kf["sigma"], kf["p_offset"], kf["p_scale"], kf["p_index"],
                            kf["WA"], kf["WB"], kf["Wc"])
    assert ModelEvaluator(m).kernel is not None  # exact kernel fast path accepted
    refs = [100.0] * 5 + [300.0] * 5
    np.testing.assert_allclose(closed_loop(LpvMpc(m), lpv, refs)[1], closed_loop(LpvMpc(lpv), lpv, refs)[1], atol=1e-8)
    lin = linearised_model()
    arx = lpv_mod.ArxModel(lin.A, lin.B, lin.c)
    np.testing.assert_allclose(closed_loop(LinearMpc(arx), lin, refs)[1], closed_loop(LinearMpc(lin), lin, refs)[1],
                               atol=1e-10)


def test_state_round_trip_continues_identically(lpv):
    """get_state/set_state (used by the FMU state): a restored controller repeats the original."""
    import json

    ctrl = LpvMpc(lpv)
    x = np.array([150.0, 150.0, 250.0])
    for r in (100.0, 200.0, 200.0):
        ctrl.step(meas(x, r))
    saved = json.loads(json.dumps(ctrl.get_state()))
    a = [ctrl.step(meas(x, r)).u for r in (250.0, 120.0)]
    ctrl.step(meas(x, 300.0))
    ctrl.set_state(saved)
    b = [ctrl.step(meas(x, r)).u for r in (250.0, 120.0)]
    np.testing.assert_array_equal(np.array(a), np.array(b))


# ---------------------------------------------------------------- the kept evaluation (issue 30, item 1)
def test_the_kept_evaluation_is_the_evaluation_and_is_forgotten_when_it_may_differ(shipped):
    """ModelEvaluator keeps kernel-form evaluations by u: the same u with the same kernel gives the same
    lists without evaluating; a new kernel object, a Hessian request or a signed zero evaluates again;
    keep_only forgets all but one."""
    model, _exact = shipped
    ev = ModelEvaluator(model)
    calls = []
    real = ev.kernel.eval_lists
    ev.kernel.eval_lists = lambda ul, grad: (calls.append(tuple(ul)), real(ul, grad))[1]
    u, x0 = [41.5, 3.25, 88.0], [200.0, 150.0, 300.0]
    v1, g1, _ = ev.eval_lists(x0, u, True, False)
    v2, g2, h2 = ev.eval_lists([1.0, 2.0, 3.0], list(u), True, False)  # x0 plays no part in a kernel form
    assert len(calls) == 1 and (v2, g2, h2) == (v1, g1, None) and v2 is v1
    assert ev.eval_lists(x0, u, True, True)[2] is not None and len(calls) == 2  # the Hessian: evaluated
    assert ev.eval_lists(x0, [41.5, 0.0, 88.0], True, False) and ev.eval_lists(x0, [41.5, -0.0, 88.0], True, False)
    assert len(calls) == 4  # a zero component is never kept (-0.0 == 0.0 as a key)
    ev.keep_only(u)
    assert list(ev._memo) == [tuple(u)]
    ev.kernel = ev.kernel.scaled(np.ones(ev.kernel.n_centers))  # another kernel object (a new speed slice)
    ev.kernel.eval_lists = lambda ul, grad: (calls.append(tuple(ul)), real(ul, grad))[1]
    ev.eval_lists(x0, u, True, False)
    assert len(calls) == 5


def test_the_kept_evaluation_changes_no_command(shipped):
    """300 closed-loop cycles on the shipped model, with the evaluator keeping its last move's evaluation
    and with it forgetting everything each cycle: the same commands and diagnostics, bit for bit."""
    model, _exact = shipped
    ctrls = [LpvMpc(model, MpcConfig()), LpvMpc(model, MpcConfig())]
    ctrls[1].evaluator.keep_only = lambda u: ctrls[1].evaluator._memo.clear()
    rng = np.random.default_rng(30)
    hits = 0
    for k in range(300):
        m = Measurement(float(rng.uniform(60, 350)), float(rng.uniform(80, 350)), float(rng.uniform(120, 260)),
                        float(rng.uniform(50, 600)), 1500.0)
        a, b = (c.step(m) for c in ctrls)
        assert (a.fuel_mg, a.soi_deg_atdc, a.vgt_pct_open) == (b.fuel_mg, b.soi_deg_atdc, b.vgt_pct_open), k
        da, db = ({kk: v for kk, v in c.diagnostics.items() if not kk.endswith("_ms")} for c in (a, b))
        assert da == db, k
        hits += tuple(ctrls[0].u_prev.tolist()) in ctrls[0].evaluator._memo
    assert hits > 250  # the last move's evaluation is kept on nearly every cycle
