"""The MPC optimal control problem of paper eq. (19)-(21): prediction, condensed QP, true cost.

Everything here is plain numpy and shared by the fast controllers
(:mod:`.controller`) and the exact reference (:mod:`.exact`); the kernel model
(value, gradient, Hessian contraction) is ``RbfKernel`` of ``lpv/kernel.py``.

Notation: one move u (3,) held over the horizon (Nc = 1), slack s >= 0,
decision z = [u, s] (4,). The prediction over i = 1..Np is written affine
in u, x(k+i) ~= a_i + M_i u, either exactly for frozen matrices (the
frozen-scheduling QP) or as a first-order expansion about an iterate u_j
including the dependence of A, B, c on u through p (Gauss-Newton QP).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ..lpv.kernel import RbfKernel, kernel_from_form
from .config import MpcConfig

#: daqp's infinity.
INF = 1e30


class ModelEvaluator:
    """Evaluates (A, B, c) of any StateSpaceModel at (x0, u), optionally with d/du.

    Uses the model's kernel form when it has one (exact, analytic derivative,
    checked against ``model.matrices`` at construction); else
    ``model.matrices(model.scheduling(x0, u))`` with forward differences for the
    derivative (skipped for inputs that do not change p). The scheduling is
    evaluated at (x0, u) and held over the horizon: exact for the SVM-LPV model
    (p built from FQ and SOI of the held move) and for linear models (empty p).
    """

    def __init__(self, model: Any, check_kernel: bool = True) -> None:
        self.model = model
        #: kernel-form evaluations by u: (kernel, v, dv/du or None); see :meth:`eval_lists`
        self._memo: dict[tuple[float, float, float], tuple[Any, list[float], list[float] | None]] = {}
        self.kernel: RbfKernel | None = None
        kf_fn = getattr(model, "kernel_form", None)
        if callable(kf_fn):
            kern = kernel_from_form(kf_fn())
            if not check_kernel or self._kernel_matches(kern):
                self.kernel = kern
        self.linear = self._is_linear()
        self.sched_mask = self._sched_mask()

    def _sched_mask(self) -> np.ndarray:
        """Which inputs move the scheduling vector p (True) [3]."""
        if self.kernel is not None:
            mask = np.zeros(3, dtype=bool)
            mask[self.kernel.p_index] = True
            return mask
        if self.linear:
            return np.zeros(3, dtype=bool)
        x = np.array([200.0, 150.0, 300.0])
        u = np.array([45.0, 4.5, 85.0])
        p0 = np.asarray(self.model.scheduling(x, u))
        mask = np.zeros(3, dtype=bool)
        for j in range(3):
            up = u.copy()
            up[j] += 1.0
            mask[j] = not np.array_equal(np.asarray(self.model.scheduling(x, up)), p0)
        return mask

    def _is_linear(self) -> bool:
        if self.kernel is not None:
            return False
        p = np.asarray(self.model.scheduling(np.zeros(3), np.array([45.0, 4.5, 85.0])))
        return p.size == 0

    def _kernel_matches(self, kern: RbfKernel) -> bool:
        rng = np.random.default_rng(12345)
        x = np.array([200.0, 150.0, 300.0])
        for _ in range(3):
            u = np.array([rng.uniform(10, 80), rng.uniform(-2, 11), rng.uniform(70, 100)])
            a, b, c = self.model.matrices(self.model.scheduling(x, u))
            ref = np.concatenate([np.ravel(a), np.ravel(b), np.ravel(c)])
            v = kern.vec(u)
            if not np.allclose(v, ref, rtol=1e-6, atol=1e-8 * (1.0 + np.abs(ref).max())):
                return False
        return True

    def vec(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """[vec(A), vec(B), c] (21,)."""
        if self.kernel is not None:
            return self.kernel.vec(u)
        a, b, c = self.model.matrices(self.model.scheduling(x0, u))
        return np.concatenate([np.ravel(a), np.ravel(b), np.ravel(c)]).astype(float)

    def vec_grad_hess(self, x0: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(v, dv/du, d2v/du2 or None). The Hessian is analytic for a kernel form, else None."""
        if self.kernel is not None:
            return self.kernel.vec_grad_hess(u)
        v, g = self.vec_and_grad(x0, u)
        return v, g, None

    def eval_lists(
        self, x0: np.ndarray | list[float], u: np.ndarray | list[float], grad: bool, hess: bool
    ) -> tuple[list[float], list[float] | None, Callable[[list[float]], list[float]] | None]:
        """Fast path for the controller: (v 21 floats, dv/du 63 floats or None, hess-contraction or None).

        The contraction maps omega (21 floats) to sum_q omega_q d2v_q/du2 (9 floats, row-major);
        available for a kernel form only (else None: Gauss-Newton Hessian).
        """
        if self.kernel is not None:
            kern = self.kernel
            ul = u if isinstance(u, list) else u.tolist()
            key = (ul[0], ul[1], ul[2])
            if not hess:  # v and dv/du at a u evaluated before, with this kernel: the same values
                hit = self._memo.get(key)
                if hit is not None and hit[0] is kern and (hit[2] is not None or not grad):
                    return hit[1], hit[2], None
            vl, gl, cache = kern.eval_lists(ul, grad or hess)
            if 0.0 not in key:  # (a signed zero would match its opposite)
                self._memo[key] = (kern, vl, gl)
            hfun = (lambda om: kern.hess_contract_lists(cache, om)) if hess else None
            return vl, gl, hfun
        x0 = np.asarray(x0, dtype=float)
        u = np.asarray(u, dtype=float)
        if grad or hess:
            v, g = self.vec_and_grad(x0, u)
            return v.tolist(), g.ravel().tolist(), None
        return self.vec(x0, u).tolist(), None, None

    def keep_only(self, u: list[float]) -> None:
        """Forget the remembered evaluations but the one at ``u`` (the controller's last move, where its
        next cycle starts: the model there need not be evaluated again)."""
        m = self._memo
        key = (u[0], u[1], u[2])
        hit = m.get(key)
        m.clear()
        if hit is not None:
            m[key] = hit

    def vec_grad_hessfn(
        self, x0: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, Callable[[np.ndarray], np.ndarray] | None]:
        """(v, dv/du, omega -> sum_q omega_q d2v_q/du2) for a kernel form; (v, dv/du, None) otherwise."""
        if self.kernel is not None:
            kern = self.kernel
            v, g, cache = kern.vec_grad_cache(u)
            return v, g, lambda omega: kern.hess_contract(cache, omega)
        v, g = self.vec_and_grad(x0, u)
        return v, g, None

    def vec_and_grad(self, x0: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(v (21,), dv/du (21, 3))."""
        if self.kernel is not None:
            return self.kernel.vec_and_grad(u)
        v = self.vec(x0, u)
        g = np.zeros((21, 3))
        if self.linear:
            return v, g
        p0 = np.asarray(self.model.scheduling(x0, u))
        for j in range(3):
            h = 1e-6 * max(1.0, abs(float(u[j])))
            up = u.copy()
            up[j] += h
            if np.array_equal(np.asarray(self.model.scheduling(x0, up)), p0):
                continue
            g[:, j] = (self.vec(x0, up) - v) / h
        return v, g


def split(v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, c) from the 21-vector [vec_rowmajor(A), vec_rowmajor(B), c]."""
    return v[:9].reshape(3, 3), v[9:18].reshape(3, 3), v[18:21]


def rollout(v: np.ndarray, x0: np.ndarray, u: np.ndarray, horizon: int, d: np.ndarray) -> np.ndarray:
    """Predicted states x(k+1..k+Np) (Np, 3) for matrices v held and move u held (eq. 20)."""
    a, b, c = split(v)
    w = b @ u + c + d
    xs = np.empty((horizon, 3))
    x = x0
    for i in range(horizon):
        x = a @ x + w
        xs[i] = x
    return xs


#: kron(A, I3) in row-major vec form as a linear map of vec(A): KRON_A_I3 @ vec(A) = vec(kron(A, I3)).
_KRON_A_I3 = np.zeros((81, 9))
for _r in range(3):
    for _c in range(3):
        for _k in range(3):
            _KRON_A_I3[(_r * 3 + _k) * 9 + (_c * 3 + _k), _r * 3 + _c] = 1.0


_IDX_RC = np.array([[3 * r + c for c in range(3)] for r in range(3) for _k in range(3)])
_IDX_K = np.array([[k] * 3 for _r in range(3) for k in range(3)])


def forward_sensitivity(
    v: np.ndarray, g: np.ndarray | None, x0: np.ndarray, u0: np.ndarray, horizon: int, d: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """States x_0..x_Np and sensitivities D_i = dx_i/du (D_0 = 0) for the held move u0, in one recursion.

    With z_i = [x_i; vec(D_i); 1] (13,), z_i = Phi z_{i-1} where (eq. 20 differentiated in u)
        x_i = A x_{i-1} + B u0 + c + d,
        D_i = A D_{i-1} + [dA/du_k x_{i-1}]_k + B + [dB/du_k u0 + dc/du_k]_k.
    ``g = None`` gives the frozen-scheduling sensitivities (D_i = sum_j A^j B).
    Returns (xs (Np+1, 3), Ds (Np+1, 3, 3)).
    """
    a_m = v[:9].reshape(3, 3)
    b_m = v[9:18].reshape(3, 3)
    phi = np.zeros((13, 13))
    phi[:3, :3] = a_m
    phi[3:12, 3:12] = (_KRON_A_I3 @ v[:9]).reshape(9, 9)
    phi[:3, 12] = b_m @ u0 + v[18:21] + d
    phi[12, 12] = 1.0
    if g is None:
        phi[3:12, 12] = v[9:18]
    else:
        # [dA/du_k x]_k: row (r, k), col c = dA[r, c]/du_k = g[3 r + c, k]
        phi[3:12, :3] = g[_IDX_RC, _IDX_K]
        # [dB/du_k u0]_r = sum_c g[9 + 3 r + c, k] u0_c
        phi[3:12, 12] = (b_m + u0 @ g[9:18].reshape(3, 3, 3) + g[18:21]).ravel()
    zs = np.empty((horizon + 1, 13))
    zs[0, :3] = x0
    zs[0, 3:12] = 0.0
    zs[0, 12] = 1.0
    for i in range(horizon):
        np.matmul(phi, zs[i], out=zs[i + 1])
    return zs[:, :3], zs[:, 3:12].reshape(horizon + 1, 3, 3)


def newton_correction(
    v: np.ndarray,
    g: np.ndarray,
    hs: np.ndarray | Callable[[np.ndarray], np.ndarray],
    xs: np.ndarray,
    ds: np.ndarray,
    u0: np.ndarray,
    mu: np.ndarray,
) -> np.ndarray:
    """sum_i mu_i' d2x_i/du2 (3, 3) by a second-order adjoint (no second-order state sensitivities).

    d2x_i/du2 obeys S_i = A S_{i-1} + R_i with forcing R_i[:, k, l] = A_kl x_{i-1} + A_k D_{i-1}[:, l]
    + A_l D_{i-1}[:, k] + B_kl u + B_k e_l + B_l e_k + c_kl. Hence sum_i mu_i' S_i = sum_j eta_j' R_j with
    eta_Np = mu_Np, eta_j = mu_j + A' eta_{j+1}. xs, ds from :func:`forward_sensitivity`; mu (Np, 3).
    ``hs`` is d2v/du2 (21, 3, 3) or a function omega -> sum_q omega_q d2v_q/du2 (for instance
    ``RbfKernel.hess_contract`` of ``lpv/kernel.py`` bound to its cache).
    """
    n = mu.shape[0]
    a_t = v[:9].reshape(3, 3).T
    eta = np.empty((n, 3))
    e = mu[n - 1]
    eta[n - 1] = e
    for j in range(n - 2, -1, -1):
        e = mu[j] + a_t @ e
        eta[j] = e
    esum = eta.sum(0)
    omega = np.empty(21)
    omega[:9] = (eta.T @ xs[:n]).ravel()  # sum_j eta_j x_{j-1}'  -> weights of d2 vec(A)
    omega[9:18] = np.outer(esum, u0).ravel()  # -> weights of d2 vec(B)
    omega[18:21] = esum  # -> weights of d2 c
    h = hs(omega) if callable(hs) else (omega @ hs.reshape(21, 9)).reshape(3, 3)
    y = (eta.T @ ds[:n].reshape(n, 9)).reshape(9, 3)  # Y[(r, c), l] = sum_j eta_jr D_{j-1}[c, l]
    t2 = g[:9].T @ y  # [k, l] = sum_rc dA[r, c]/du_k Y[(r, c), l]
    t3 = (esum @ g[9:18].reshape(3, 9)).reshape(3, 3).T  # [k, l] = sum_r esum_r dB[r, l]/du_k
    t = t2 + t3
    return h + t + t.T


class QpData:
    """Condensed QP  min 0.5 z'Hz + f'z + const  s.t. blower <= [I; A] z <= bupper  (daqp layout)."""

    __slots__ = ("H", "f", "const", "A", "bupper", "blower", "sense")

    def __init__(self, h: np.ndarray, f: np.ndarray, const: float, a: np.ndarray, bu: np.ndarray,
                 bl: np.ndarray) -> None:
        self.H = h
        self.f = f
        self.const = const
        self.A = a
        self.bupper = bu
        self.blower = bl
        self.sense = np.zeros(bu.size, dtype=np.int32)


class QpBuilder:
    """Builds the condensed QP of eq. (19)-(21) from an affine prediction x(k+i) = a_i + M_i u."""

    def __init__(self, cfg: MpcConfig) -> None:
        self.cfg = cfg
        self.np_ = cfg.horizon
        self.wdu = np.array(cfg.w_du, dtype=float)
        self._2wdu = 2.0 * self.wdu
        self._wvec = np.tile([2.0 * cfg.w_torque, 2.0 * cfg.w_nox], cfg.horizon)
        self._f0 = np.array([0.0, 0.0, 0.0, cfg.w_slack_linear])
        self.umin = np.array(cfg.u_min, dtype=float)
        self.umax = np.array(cfg.u_max, dtype=float)
        h0 = np.zeros((4, 4))
        h0[:3, :3] = 2.0 * np.diag(self.wdu)
        h0[0, 0] += 2.0 * cfg.horizon * cfg.w_fuel
        h0[3, 3] = 2.0 * cfg.w_slack_quadratic
        self._h0 = h0
        n = cfg.horizon
        a = np.zeros((2 * n, 4))
        a[:n, 3] = 1.0  # lower NOx rows: NOx_i + s >= nox_min
        a[n:, 3] = -1.0  # upper NOx rows: NOx_i - s <= nox_max
        self._a0 = a
        bu = np.full(4 + 2 * n, INF)
        bl = np.full(4 + 2 * n, -INF)
        bu[:3] = self.umax
        bl[:3] = self.umin
        bl[3] = 0.0
        self._bu0 = bu
        self._bl0 = bl

    def build(
        self,
        xs: np.ndarray,
        ds: np.ndarray,
        u0: np.ndarray,
        torque_ref: float,
        u_prev: np.ndarray,
        lo: np.ndarray | None = None,
        hi: np.ndarray | None = None,
    ) -> QpData:
        """QP data from the prediction about u0: x(k+i) ~= xs_i + ds_i (u - u0), i = 1..Np.

        ``xs`` (Np, 3), ``ds`` (Np, 3, 3) (rows torque and NOx are used);
        ``lo``/``hi`` optionally tighten the input box.
        """
        cfg = self.cfg
        n = self.np_
        mr = ds[:, ::2, :].reshape(2 * n, 3)  # rows [T_1, NOx_1, T_2, NOx_2, ...]
        e = xs[:, ::2].ravel() - mr @ u0  # affine offsets
        e[::2] -= torque_ref
        we = self._wvec * e
        h = self._h0.copy()
        h[:3, :3] += (mr.T * self._wvec) @ mr
        f = self._f0.copy()
        f[:3] = we @ mr - self._2wdu * u_prev
        const = 0.5 * float(we @ e) + float(self.wdu @ (u_prev * u_prev))
        mn = mr[1::2]
        an = e[1::2]
        a = self._a0.copy()
        a[:n, :3] = mn
        a[n:, :3] = mn
        bu = self._bu0.copy()
        bl = self._bl0.copy()
        bl[4 : 4 + n] = cfg.nox_min_ppm - an
        bu[4 + n :] = cfg.nox_max_ppm - an
        if lo is not None:
            bl[:3] = lo
        if hi is not None:
            bu[:3] = hi
        return QpData(h, f, const, a, bu, bl)

    def adjoint_weights(self, xs: np.ndarray, torque_ref: float, lam_rows: np.ndarray | None) -> np.ndarray:
        """mu_i (Np, 3) of the Lagrangian's second-order term sum_i mu_i' d2x_i/du2.

        mu_i = [2 w_T (T_i - T_ref), 0, 2 w_NOx NOx_i + lam_lower_i + lam_upper_i] at the
        linearisation point (xs = x_1..x_Np); lam_rows are daqp's multipliers of the NOx rows
        (Lagrangian J + lam' g, daqp sign convention).
        """
        cfg = self.cfg
        n = self.np_
        mu = np.zeros((n, 3))
        mu[:, 0] = (2.0 * cfg.w_torque) * (xs[:, 0] - torque_ref)
        mu[:, 2] = (2.0 * cfg.w_nox) * xs[:, 2]
        if lam_rows is not None:
            mu[:, 2] += lam_rows[:n] + lam_rows[n:]
        return mu


def daqp_solve(qp: QpData, primal_tol: float) -> tuple[np.ndarray, float, int, np.ndarray | None]:
    """Solve with daqp (dual active set, Arnström et al. 2022).

    Returns (z, objective including const, exitflag (1 optimal, 2 soft-optimal, < 0 failure),
    multipliers lam (daqp sign: > 0 upper bound active, < 0 lower bound active; H z + f + [I; A]' lam = 0)).
    """
    import daqp  # local import: the module stays importable without daqp

    z, fval, flag, info = daqp.solve(qp.H, qp.f, qp.A, qp.bupper, qp.blower, qp.sense, primal_tol=primal_tol)
    lam = info.get("lam") if isinstance(info, dict) else None
    return np.asarray(z, dtype=float), float(fval) + qp.const, int(flag), lam


#: Type of a QP solve function (tests inject faulty ones): (qp, primal_tol) -> (z, fval, flag, lam).
QpSolver = Callable[[QpData, float], tuple[np.ndarray, float, int, np.ndarray | None]]


def ocp_cost(
    cfg: MpcConfig,
    evaluator: ModelEvaluator,
    x0: np.ndarray,
    u: np.ndarray,
    u_prev: np.ndarray,
    torque_ref: float,
    d: np.ndarray | None = None,
) -> tuple[float, float, np.ndarray]:
    """True (nonlinear) OCP cost of eq. (19) for move u, with the optimal slack for that u.

    For fixed u the best slack is the largest NOx violation (the slack terms grow with s),
    so J(u) = stage cost + w_s2 s^2 + w_s1 s with s = max(0, NOx_i - max, min - NOx_i).
    Returns (J, s, predicted states (Np, 3)).
    """
    d = np.zeros(3) if d is None else d
    u = np.asarray(u, dtype=float)
    xs = rollout(evaluator.vec(x0, u), x0, u, cfg.horizon, d)
    et = xs[:, 0] - torque_ref
    nox = xs[:, 2]
    s = max(0.0, float(np.max(nox - cfg.nox_max_ppm)), float(np.max(cfg.nox_min_ppm - nox)))
    du = u - u_prev
    j = (
        cfg.w_torque * float(et @ et)
        + cfg.w_nox * float(nox @ nox)
        + cfg.horizon * cfg.w_fuel * float(u[0]) ** 2
        + float(np.dot(cfg.w_du, du * du))
        + cfg.w_slack_quadratic * s * s
        + cfg.w_slack_linear * s
    )
    return j, s, xs
