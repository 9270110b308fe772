"""SVM-LPV (LS-SVM) state-space model, after Rizvi et al. (2015) and Norouzi et al. (2022), Sec. 4.1.

Model (paper eq. 4, plus an affine term, see below)::

    x(k+1) = A(p(k)) x(k) + B(p(k)) u(k) + c(p(k))

with x = [torque_Nm, p_man_kPa, nox_ppm], u = [fuel_mg, soi_deg_atdc,
vgt_pct_open] and the scheduling vector p = u[p_index] (default FQ and SOI,
as in the paper).

Exogenous scheduling (the full-range model, beyond the paper): measured signals that are
not decisions, such as ``speed_rpm``, may join p. They are appended to u,
``u_ext = [fuel_mg, soi_deg_atdc, vgt_pct_open, *exogenous]`` (names in ``meta["exogenous"]``),
and p_index indexes u_ext (p = [FQ, SOI, n] is ``p_index = (0, 1, 3)``); only the first three
columns enter the regressor. With the exogenous values fixed (speed is measured and held over
an MPC horizon) the kernel factorises, ``k_j(p) = k_j(p_u) exp(-(ps_n - c_jn)² / (2σ))``, so
:meth:`SvmLpvModel.at_exogenous` returns an exact model scheduled on u alone, with the speed
factor folded into the weights: every consumer of the u-only kernel form (the MPC, its IPOPT
reference) runs on it unchanged.

Identification (paper eqs. 5-17). With the scaled signals
``xs = (x - x_off)/x_scale``, ``us = (u - u_off)/u_scale``,
``ps = (p - p_offset)/p_scale`` and the regressor ``z = [xs, us, w0]``
(``w0`` a constant: the affine term, see below), the LS-SVM primal
``min ½||W||² + ½ Σ_j e(j)ᵀ γ e(j)`` s.t. ``y(j) = W Φ(j)ᵀ + e(j)`` has the
dual (paper eqs. 13-15)::

    (Ω + γ_i⁻¹ I) α_i = Y_i          for each state row i,
    Ω_jk = K(p_j, p_k) (z_j · z_k),  K(p, q) = exp(-||p - q||² / (2σ))  (paper eq. 14-15)

With γ diagonal the N·n_x system of paper eq. 16 decouples into n_x
systems of size N that share Ω: we Cholesky-factor ``Ω + γ_i⁻¹ I`` once
per distinct γ_i and never build the Kronecker system. The matrices follow
from paper eq. 17, ``A_s(p) = Σ_j α_j xs_jᵀ K(p_j, p)`` and likewise B and
c; they are converted back to physical units and stored as

    vec_rowmajor(A) = k(p) @ WA,  vec_rowmajor(B) = k(p) @ WB,  c = k(p) @ Wc,
    k_j(p) = exp(-||ps - centers_j||² / (2σ)),

the kernel form evaluated (value, derivatives, batches) by :mod:`.kernel`.

Scaling and the affine term (a deviation from the paper, which has no
offset): the regressors x and u are centred and scaled to about [-1, 1]
before the kernel (their physical units differ by orders of magnitude);
centring creates an operating-point offset, so z carries a constant
``w0`` and the model gets a scheduled offset c(p) = Σ_j α_j w0² K(p_j, p)
(in scaled units), into which the centring terms ``-A x_off - B u_off`` are
folded. The target x(k+1) is only scaled, not centred, so c(p) stays
linear in k(p) and the whole model is exactly ``k(p) @ W``.
Consequence: far outside the training range of p all kernel values vanish
and the model predicts x(k+1) → 0; stay inside the identified box.

Identifiability note: because p is made of components of u, along the data
only the sum ``B[:, p_index](p) u[p_index] + c(p)`` is determined by the
data; its split into the FQ/SOI columns of B and c is set by the
regularisation. A(p) and the columns of B for inputs outside p (VGT) are
identified. A controller that freezes p over its horizon therefore sees
regularisation-chosen FQ/SOI sensitivities; iterate p (or use the exact
model x(k+1) = f(x, u) with p = p(u)) where the sensitivities matter.

Fixed-size (Nyström) option: with ``n_centers = M`` the kernel is
approximated on M landmarks chosen by farthest-point sampling in scaled p,
the feature map ``φ(p) = Λ^{-½} Vᵀ k_M(p)`` (``K_MM = V Λ Vᵀ``) is built and
the primal ridge problem ``(ZᵀZ + γ_i⁻¹ I) w_i = Zᵀ Y_i`` with
``Z = φ(p) ⊗ z`` is solved (Suykens et al., "Least Squares Support Vector
Machines", 2002, ch. 6, fixed-size LS-SVM). The result has the same
``k(p) @ W`` form with M centres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.linalg import cho_factor, cho_solve, eigh

from ._io import load_arrays, save_arrays
from .chebyshev import ChebKernel, basis_values, seq_sum0, total_degree_indices
from .kernel import RbfKernel, gram, sqdist
from .metrics import matvec

N_X = 3
N_U = 3
#: the bases of the kernel form: the paper's RBF kernel (:mod:`.kernel`) and the Chebyshev polynomial
#: kernel (:mod:`.chebyshev`), which the identification uses by default (docs/identification.md)
BASES = ("rbf", "chebyshev")


@dataclass(frozen=True)
class LpvScaling:
    """Affine scaling of the signals before the kernel (all arrays in physical units).

    ``xs = (x - x_off) / x_scale`` (regressor), target ``x(k+1) / x_scale``,
    ``us = (u - u_off) / u_scale``, ``ps = (u[p_index] - p_offset) / p_scale``;
    offsets are mid-ranges and scales half-ranges of the training data
    (source: this module's choice, so every scaled signal spans [-1, 1]).
    """

    x_off: np.ndarray
    x_scale: np.ndarray
    u_off: np.ndarray
    u_scale: np.ndarray
    p_index: tuple[int, ...]
    p_offset: np.ndarray
    p_scale: np.ndarray
    w0: float = 1.0

    @classmethod
    def from_data(cls, x: np.ndarray, u: np.ndarray, p_index: tuple[int, ...], w0: float = 1.0) -> LpvScaling:
        """Mid-ranges and half-ranges of the data; ``u`` may be u_ext (exogenous columns after the
        three inputs: they enter p only)."""
        def mid_half(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            lo, hi = a.min(0), a.max(0)
            half = (hi - lo) / 2.0
            half[half <= 0] = 1.0
            return (hi + lo) / 2.0, half

        xo, xsc = mid_half(x)
        uo, usc = mid_half(u)
        pi = tuple(int(i) for i in p_index)
        return cls(xo, xsc, uo[:N_U].copy(), usc[:N_U].copy(), pi, uo[list(pi)].copy(), usc[list(pi)].copy(),
                   float(w0))

    def regressor(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """z = [xs, us, w0] per row, shape (N, n_x + n_u + 1)."""
        n = x.shape[0]
        return np.hstack([(x - self.x_off) / self.x_scale, (u[:, :N_U] - self.u_off) / self.u_scale,
                          np.full((n, 1), self.w0)])

    def sched(self, u: np.ndarray) -> np.ndarray:
        """Scaled scheduling vectors of the rows of u (or u_ext)."""
        return (u[:, list(self.p_index)] - self.p_offset) / self.p_scale

    def to_dict(self) -> dict[str, Any]:
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}


def farthest_point_indices(P: np.ndarray, m: int) -> np.ndarray:
    """Deterministic greedy farthest-point sample of ``m`` rows of P (start: row nearest the mean)."""
    n = P.shape[0]
    m = min(m, n)
    idx = np.empty(m, dtype=int)
    idx[0] = int(np.argmin(((P - P.mean(0)) ** 2).sum(1)))
    d = ((P - P[idx[0]]) ** 2).sum(1)
    for t in range(1, m):
        idx[t] = int(np.argmax(d))
        d = np.minimum(d, ((P - P[idx[t]]) ** 2).sum(1))
    return idx


class SvmLpvModel:
    """Identified SVM-LPV model in kernel form (implements ``StateSpaceModel``).

    Evaluation (:class:`.kernel.RbfKernel`, attribute ``kernel``): cost of :meth:`matrices`
    one (M×(n_p+2)) and one (21×M) mat-vec plus M exponentials, M = number of centres.
    """

    schedules_on_u_only = True

    def __init__(self, centers: np.ndarray, sigma: float, p_offset: np.ndarray, p_scale: np.ndarray,
                 p_index: tuple[int, ...] | np.ndarray, WA: np.ndarray, WB: np.ndarray, Wc: np.ndarray,
                 meta: dict[str, Any] | None = None, basis: str = "rbf"):
        if basis not in BASES:
            raise ValueError(f"unknown basis {basis!r}: choose one of {', '.join(BASES)}")
        self.basis = basis
        self.centers = np.ascontiguousarray(centers, dtype=float)
        self.sigma = float(sigma)
        self.p_offset = np.asarray(p_offset, float).reshape(-1)
        self.p_scale = np.asarray(p_scale, float).reshape(-1)
        self.p_index = np.asarray(p_index, dtype=int).reshape(-1)
        self.WA = np.asarray(WA, float)
        self.WB = np.asarray(WB, float)
        self.Wc = np.asarray(Wc, float)
        self.meta: dict[str, Any] = dict(meta or {})
        self.kernel = self._kernel(self.centers, self.p_offset, self.p_scale, self.p_index,
                                   np.hstack([self.WA, self.WB, self.Wc]))

    def _kernel(self, centers: np.ndarray, p_offset: np.ndarray, p_scale: np.ndarray, p_index: np.ndarray,
                w: np.ndarray) -> RbfKernel | ChebKernel:
        if self.basis == "chebyshev":
            return ChebKernel(centers, p_offset, p_scale, p_index, w)
        return RbfKernel(centers, self.sigma, p_offset, p_scale, p_index, w)

    @property
    def n_centers(self) -> int:
        return self.centers.shape[0]

    @property
    def exogenous(self) -> tuple[str, ...]:
        """Names of the exogenous scheduling signals appended to u (empty: scheduled on u alone)."""
        return tuple(self.meta.get("exogenous", ()))

    def exogenous_range(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) of the exogenous signals over the training data (the model's validity box)."""
        lo = np.asarray(self.meta.get("u_min", []), float)[N_U:]
        hi = np.asarray(self.meta.get("u_max", []), float)[N_U:]
        if lo.size != len(self.exogenous) or hi.size != len(self.exogenous):
            raise ValueError("model metadata lacks the training range of its exogenous signals")
        return lo, hi

    def exogenous_factors(self, values: np.ndarray | list[float] | tuple[float, ...]) -> np.ndarray:
        """f_j = exp(-Σ_e (ps_e - c_je)² / (2σ)) per centre at fixed exogenous values (module doc)."""
        w = np.asarray(values, float).reshape(-1)
        if w.size != len(self.exogenous) or not np.all(np.isfinite(w)):
            raise ValueError(f"need {len(self.exogenous)} finite exogenous values {self.exogenous}, got {values!r}")
        exo = self.p_index >= N_U
        ps = (w[self.p_index[exo] - N_U] - self.p_offset[exo]) / self.p_scale[exo]
        if self.basis == "chebyshev":  # f_j = Π_e T_{d_je}(ps_e) (chebyshev.py)
            return basis_values(ps[None, :], self.centers[:, exo].astype(int))[0]
        d = self.centers[:, exo] - ps
        return np.exp(-(d * d).sum(1) / (2.0 * self.sigma))

    def u_kernel(self) -> RbfKernel | ChebKernel:
        """The kernel over the u-columns of the centres with the unscaled weights: with
        ``.scaled(exogenous_factors(w))`` it is the kernel of ``at_exogenous(w)`` (the MPC's
        per-cycle re-slicing, without rebuilding a model)."""
        keep = self.p_index < N_U
        return self._kernel(self.centers[:, keep], self.p_offset[keep], self.p_scale[keep], self.p_index[keep],
                            np.hstack([self.WA, self.WB, self.Wc]))

    def at_exogenous(self, values: np.ndarray | list[float] | tuple[float, ...]) -> SvmLpvModel:
        """The exact model at fixed exogenous values (e.g. ``[speed_rpm]``), scheduled on u alone.

        k_j(p) = k_j(p_u) f_j with f_j from :meth:`exogenous_factors` (module doc), so the
        returned model has the u-columns of the centres and the weights W_j f_j. A model without
        exogenous scheduling is returned as it is.
        """
        if not self.exogenous:
            return self
        f = self.exogenous_factors(values)[:, None]
        keep = self.p_index < N_U
        w = np.asarray(values, float).reshape(-1)
        meta = {**self.meta, "exogenous": [], "exogenous_values": dict(zip(self.exogenous, w.tolist(), strict=True))}
        return SvmLpvModel(self.centers[:, keep], self.sigma, self.p_offset[keep], self.p_scale[keep],
                           self.p_index[keep], self.WA * f, self.WB * f, self.Wc * f, meta, self.basis)

    def at_speed(self, speed_rpm: float) -> SvmLpvModel:
        """:meth:`at_exogenous` for a model whose one exogenous signal is ``speed_rpm``."""
        if self.exogenous and self.exogenous != ("speed_rpm",):
            raise ValueError(f"model is scheduled on {self.exogenous}, not speed_rpm alone")
        return self.at_exogenous([speed_rpm])

    # --- StateSpaceModel -------------------------------------------------
    def scheduling(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """p = u[p_index] in physical units (default [fuel_mg, soi_deg_atdc]); u is u_ext for a
        model with exogenous scheduling."""
        return np.asarray(u, float)[self.p_index]

    def matrices(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, c) at scheduling point p (physical units), paper eq. 17 (:mod:`.kernel`)."""
        m = self.kernel.vec_sched(p)
        return m[:9].reshape(3, 3), m[9:18].reshape(3, 3), m[18:21]

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One cycle x(k+1) = A(p) x + B(p) u + c(p) with p = scheduling(x, u)."""
        A, B, c = self.matrices(self.scheduling(x, u))
        return matvec(A, np.asarray(x, float)) + matvec(B, np.asarray(u, float)[:N_U]) + c

    def linearize(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact first-order expansion of x(k+1) = f(x, u) including the dependence of p on u.

        Returns ``(f, Fx, Fu)`` with ``f = f(x, u)``, ``Fx = ∂f/∂x = A(p)`` and
        ``Fu = ∂f/∂u = B(p) + [∂A/∂u_k x + ∂B/∂u_k u + ∂c/∂u_k]_k`` (derivatives through
        p = u[p_index], :mod:`.kernel`), so ``f(x + dx, u + du) ≈ f + Fx dx + Fu du``. Unlike
        B(p) alone, Fu is fully determined by the data (see the identifiability note above).
        """
        x = np.asarray(x, float)
        u = np.asarray(u, float)
        v, g = self.kernel.vec_and_grad(u)  # g[q, k] = dv_q/du_k
        A, B, c = v[:9].reshape(3, 3), v[9:18].reshape(3, 3), v[18:21]
        f = matvec(A, x) + matvec(B, u[:N_U]) + c
        dA = g[:9].reshape(3, 3, N_U)  # [r, c, k]
        dB = g[9:18].reshape(3, 3, N_U)
        Fu = B + np.einsum("rck,c->rk", dA, x) + np.einsum("rck,c->rk", dB, u) + g[18:21]
        return f, A, Fu

    # --- batch helpers ----------------------------------------------------
    def scheduling_batch(self, U: np.ndarray) -> np.ndarray:
        return np.atleast_2d(np.asarray(U, float))[:, self.p_index]

    def kernel_batch(self, P: np.ndarray) -> np.ndarray:
        """k(p) for each row of P (physical scheduling values), shape (T, M)."""
        return self.kernel.values_batch(P)

    def matrices_batch(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, c) stacked over the rows of P: shapes (T,3,3), (T,3,3), (T,3)."""
        m = self.kernel.vec_batch(P)
        T = m.shape[0]
        return m[:, :9].reshape(T, 3, 3), m[:, 9:18].reshape(T, 3, 3), m[:, 18:21]

    def kernel_form(self) -> dict[str, Any]:
        """Everything a symbolic (CasADi) re-implementation needs.

        With ``ps = (u[p_index] - p_offset) / p_scale`` and
        ``k_j = exp(-||ps - centers_j||² / (2 sigma))``:
        ``vec_rowmajor(A) = k @ WA``, ``vec_rowmajor(B) = k @ WB``, ``c = k @ Wc``
        (physical units, scaling folded in).
        """
        return {"centers": self.centers.copy(), "sigma": self.sigma, "p_offset": self.p_offset.copy(),
                "p_scale": self.p_scale.copy(), "p_index": self.p_index.copy(),
                "WA": self.WA.copy(), "WB": self.WB.copy(), "Wc": self.Wc.copy(), "basis": self.basis}

    # --- persistence -------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """``<path>.npz`` (kernel form arrays) + ``<path>.json`` (metadata, provenance)."""
        arrays = {"centers": self.centers, "sigma": np.array(self.sigma), "p_offset": self.p_offset,
                  "p_scale": self.p_scale, "p_index": self.p_index.astype(float),
                  "WA": self.WA, "WB": self.WB, "Wc": self.Wc}
        meta = {"model": "SvmLpvModel", **self.meta, "n_centers": self.n_centers, "basis": self.basis}
        return save_arrays(path, arrays, meta)

    @classmethod
    def load(cls, path: str | Path) -> SvmLpvModel:
        a, meta = load_arrays(path)
        if meta.get("model") != "SvmLpvModel":
            raise ValueError(f"{path}: not an SvmLpvModel artifact (model={meta.get('model')!r})")
        return cls(a["centers"], float(a["sigma"]), a["p_offset"], a["p_scale"],
                   a["p_index"].astype(int), a["WA"], a["WB"], a["Wc"], meta, str(meta.get("basis", "rbf")))


def _physical(G: np.ndarray, sc: LpvScaling) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scaled coefficients G (M, n_x, n_x+n_u+1) -> physical WA (M,9), WB (M,9), Wc (M,3)."""
    sx, su = sc.x_scale, sc.u_scale
    GA = G[:, :, :N_X] * sx[None, :, None] / sx[None, None, :]
    GB = G[:, :, N_X:N_X + N_U] * sx[None, :, None] / su[None, None, :]
    Gc = G[:, :, -1] * sx[None, :] * sc.w0 - matvec(GA, sc.x_off) - matvec(GB, sc.u_off)
    M = G.shape[0]
    return GA.reshape(M, N_X * N_X), GB.reshape(M, N_X * N_U), Gc


def _gammas(gamma: float | np.ndarray | list[float]) -> np.ndarray:
    g = np.broadcast_to(np.asarray(gamma, float), (N_X,)).copy()
    if np.any(g <= 0):
        raise ValueError("gamma must be positive")
    return g


def _prepare(prob: Any, x: np.ndarray, u: np.ndarray, x_next: np.ndarray, p_index: tuple[int, ...], w0: float,
             meta: dict[str, Any] | None, exogenous: tuple[str, ...]) -> None:
    """The training data of an identification problem (:class:`LpvProblem`, :class:`ChebLpvProblem`),
    checked and scaled: sets ``sc``, ``Z`` (regressors), ``P`` (scaled schedule), ``Y`` (scaled
    targets), ``n`` and ``meta_base`` on ``prob``."""
    x = np.asarray(x, float)
    u = np.asarray(u, float)
    y = np.asarray(x_next, float)
    n_u = N_U + len(exogenous)
    if not (x.shape[0] == u.shape[0] == y.shape[0]) or x.shape[1] != N_X or y.shape[1] != N_X or u.shape[1] != n_u:
        raise ValueError(f"bad shapes x{x.shape} u{u.shape} x_next{y.shape} (u: 3 inputs + exogenous {exogenous})")
    if not all(0 <= int(i) < n_u for i in p_index):
        raise ValueError(f"p_index {p_index} outside u_ext of width {n_u}")
    prob.sc = LpvScaling.from_data(np.vstack([x, y]), u, p_index, w0)
    prob.Z = prob.sc.regressor(x, u)
    prob.P = prob.sc.sched(u)
    prob.Y = y / prob.sc.x_scale
    prob.n = x.shape[0]
    prob.meta_base = {
        "n_samples": int(prob.n), "p_index": list(prob.sc.p_index),
        "x_min": x.min(0), "x_max": x.max(0), "u_min": u.min(0), "u_max": u.max(0),
        "scaling": prob.sc.to_dict(), "exogenous": list(exogenous), **(meta or {}),
    }


class LpvProblem:
    """Training data prepared once; :meth:`fit` solves for any (γ, σ) cheaply.

    ``n_centers=None``: dense dual (Ω is N×N; memory 8·N² bytes per copy).
    ``n_centers=M``: fixed-size/Nyström primal with M landmarks.
    """

    def __init__(self, x: np.ndarray, u: np.ndarray, x_next: np.ndarray, *,
                 p_index: tuple[int, ...] = (0, 1), n_centers: int | None = None, w0: float = 1.0,
                 meta: dict[str, Any] | None = None, exogenous: tuple[str, ...] = ()):
        _prepare(self, x, u, x_next, p_index, w0, meta, exogenous)
        self.dense = n_centers is None or n_centers >= self.n
        if self.dense:
            self.centers = self.P
            self.D2 = sqdist(self.P, self.P)
            self.G = self.Z @ self.Z.T
        else:
            self.landmarks = farthest_point_indices(self.P, int(n_centers))
            self.centers = self.P[self.landmarks]
            self.D2_nm = sqdist(self.P, self.centers)
            self.D2_mm = sqdist(self.centers, self.centers)
        self._cache_sigma: float | None = None

    def _solve_dense(self, sigma: float, g: np.ndarray) -> np.ndarray:
        Omega = gram(self.D2, sigma)
        Omega *= self.G
        alpha = np.empty((self.n, N_X))
        diag = np.arange(self.n)
        for gi in np.unique(g):
            rows = np.flatnonzero(g == gi)
            Om = Omega.copy() if len(np.unique(g)) > 1 else Omega
            Om[diag, diag] += 1.0 / gi
            alpha[:, rows] = cho_solve(cho_factor(Om, lower=True, overwrite_a=True, check_finite=False),
                                       self.Y[:, rows], check_finite=False)
        # G[j, i, l] = α_ij z_jl  (paper eq. 17: A_s = Σ_j α_j x_jᵀ K)
        return alpha[:, :, None] * self.Z[:, None, :]

    def _nystrom_features(self, sigma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._cache_sigma != sigma:
            Kmm = gram(self.D2_mm, sigma)
            lam, V = eigh(Kmm, check_finite=False)
            keep = lam > lam[-1] * 1e-10
            T = V[:, keep] / np.sqrt(lam[keep])  # (M, r)
            Phi = gram(self.D2_nm, sigma) @ T  # (N, r)
            Zf = (Phi[:, :, None] * self.Z[:, None, :]).reshape(self.n, -1)
            self._cache = (T, Zf.T @ Zf, Zf.T @ self.Y)
            self._cache_sigma = sigma
        return self._cache

    def _solve_nystrom(self, sigma: float, g: np.ndarray) -> np.ndarray:
        T, H, b = self._nystrom_features(sigma)
        r, nz = T.shape[1], self.Z.shape[1]
        w = np.empty((H.shape[0], N_X))
        diag = np.arange(H.shape[0])
        for gi in np.unique(g):
            rows = np.flatnonzero(g == gi)
            Hg = H.copy()
            Hg[diag, diag] += 1.0 / gi
            w[:, rows] = cho_solve(cho_factor(Hg, lower=True, overwrite_a=True, check_finite=False),
                                   b[:, rows], check_finite=False)
        Wr = w.reshape(r, nz, N_X)  # (r, l, i)
        return np.einsum("mr,rli->mil", T, Wr)  # (M, n_x, nz)

    def fit(self, gamma: float | np.ndarray, sigma: float, meta: dict[str, Any] | None = None) -> SvmLpvModel:
        """Solve the LS-SVM for (γ, σ) and return the model (paper eqs. 16-17)."""
        g = _gammas(gamma)
        sigma = float(sigma)
        if sigma <= 0:
            raise ValueError("sigma must be positive")
        G = self._solve_dense(sigma, g) if self.dense else self._solve_nystrom(sigma, g)
        WA, WB, Wc = _physical(G, self.sc)
        info = {**self.meta_base, "gamma": g.tolist(), "sigma": sigma,
                "form": "dense dual" if self.dense
                else f"Nystrom fixed-size, {self.centers.shape[0]} landmarks (farthest point)",
                **(meta or {})}
        return SvmLpvModel(self.centers, sigma, self.sc.p_offset, self.sc.p_scale, self.sc.p_index,
                           WA, WB, Wc, info)


def fit_svm_lpv(x: np.ndarray, u: np.ndarray, x_next: np.ndarray, *, gamma: float | np.ndarray = 1e3,
                sigma: float = 0.5, p_index: tuple[int, ...] = (0, 1), n_centers: int | None = None,
                w0: float = 1.0, meta: dict[str, Any] | None = None,
                exogenous: tuple[str, ...] = ()) -> SvmLpvModel:
    """Identify an SVM-LPV model from transition pairs (x(k), u(k)) -> x(k+1).

    ``x``, ``x_next`` (N, 3) in [torque_Nm, p_man_kPa, nox_ppm]; ``u`` (N, 3)
    in [fuel_mg, soi_deg_atdc, vgt_pct_open] (u_ext with ``exogenous`` columns after them);
    ``gamma`` scalar or one per
    state (the paper's diagonal γ); ``sigma`` the RBF width in scaled-p units
    (K = exp(-||Δps||²/(2σ)), ps spans [-1, 1]); ``n_centers`` None for the
    dense dual, M for the Nyström fixed-size form. Deterministic.
    """
    prob = LpvProblem(x, u, x_next, p_index=p_index, n_centers=n_centers, w0=w0, exogenous=exogenous)
    return prob.fit(gamma, sigma, meta)


# --------------------------------------------------------------------------- Chebyshev polynomial kernel
def _fsum_gram(F: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(FᵀF, FᵀY) with every entry the correctly rounded sum of its products (``math.fsum``): the same
    bits whatever the order, the BLAS or the CPU (docs/numerics.md)."""
    import math

    n = F.shape[1]
    cols = [F[:, i] for i in range(n)]
    H = np.empty((n, n))
    for i in range(n):
        for j in range(i, n):
            H[i, j] = H[j, i] = math.fsum((cols[i] * cols[j]).tolist())
    b = np.array([[math.fsum((cols[i] * Y[:, r]).tolist()) for r in range(Y.shape[1])] for i in range(n)])
    return H, b


def det_cholesky_solve(H: np.ndarray, b: np.ndarray, refine: int = 2) -> np.ndarray:
    """Solve the SPD system H w = b (b (n,) or (n, r)) by Cholesky with every inner sum sequential
    (:func:`.chebyshev.seq_sum0`) and ``refine`` steps of iterative refinement on ``math.fsum``
    residuals: no LAPACK, no BLAS, so the same bits on every machine. Raises LinAlgError when H is not
    positive definite to working precision."""
    import math

    H = np.asarray(H, dtype=float)
    n = H.shape[0]
    U = np.zeros((n, n))  # U = Lᵀ: U[k, i] = L[i, k], so the sums over k run along axis 0
    for j in range(n):
        col = U[:j, j]
        d = H[j, j] - float(seq_sum0(col * col)) if j else H[j, j]
        if not d > 0.0:
            raise np.linalg.LinAlgError(f"matrix not positive definite at pivot {j}")
        ljj = math.sqrt(d)
        U[j, j] = ljj
        if j + 1 < n:
            s = seq_sum0(U[:j, j + 1:] * col[:, None]) if j else np.zeros(n - j - 1)
            U[j, j + 1:] = (H[j, j + 1:] - s) / ljj

    def solve(r: np.ndarray) -> np.ndarray:
        y = np.zeros_like(r)
        for i in range(n):  # L y = r, L[i, k] = U[k, i]
            y[i] = (r[i] - (seq_sum0(U[:i, i, None] * y[:i]) if i else 0.0)) / U[i, i]
        x = np.zeros_like(r)
        for i in range(n - 1, -1, -1):  # U x = y
            x[i] = (y[i] - (seq_sum0(U[i, i + 1:, None] * x[i + 1:]) if i + 1 < n else 0.0)) / U[i, i]
        return x

    b2 = np.asarray(b, dtype=float).reshape(n, -1)
    x = solve(b2)
    rows = [H[i] for i in range(n)]
    for _ in range(refine):
        res = np.array([[math.fsum([b2[i, c], *(-rows[i] * x[:, c]).tolist()]) for c in range(b2.shape[1])]
                        for i in range(n)])
        x = x + solve(res)
    return x.reshape(np.shape(b))


class ChebLpvProblem:
    """Training data prepared once for the Chebyshev polynomial kernel; :meth:`fit` for any (γ, degree, decay).

    Features ``b(ps) ⊗ z`` (basis functions of total degree ≤ ``max_degree`` in the scaled schedule,
    :mod:`.chebyshev`, times the regressor z = [xs, us, w0]); the LS-SVM with the kernel b(p)ᵀb(q) is the
    ridge regression ``(FᵀF + γ_i⁻¹ D) w_i = Fᵀ Y_i`` per state, D the :meth:`penalty` (paper eq. 16 in
    the primal, the feature space being finite). FᵀF and FᵀY are formed once, exactly rounded, for the
    largest degree; the basis of a lower degree is their leading block (the basis is ordered by total
    degree). Every fit is deterministic to the bit on every machine (:func:`det_cholesky_solve`).
    """

    basis = "chebyshev"

    def __init__(self, x: np.ndarray, u: np.ndarray, x_next: np.ndarray, *,
                 p_index: tuple[int, ...] = (0, 1), max_degree: int = 4, w0: float = 1.0,
                 meta: dict[str, Any] | None = None, exogenous: tuple[str, ...] = ()):
        if int(max_degree) < 1:
            raise ValueError("max_degree must be at least 1")
        self.max_degree = int(max_degree)
        _prepare(self, x, u, x_next, p_index, w0, meta, exogenous)
        self.degrees = total_degree_indices(len(self.sc.p_index), self.max_degree)
        B = basis_values(self.P, self.degrees)  # (N, M)
        nz = self.Z.shape[1]
        F = (B[:, :, None] * self.Z[:, None, :]).reshape(self.n, -1)  # column j * nz + l
        self.nz = nz
        self.H, self.b = _fsum_gram(F, self.Y)

    def n_basis(self, degree: int) -> int:
        """Basis functions of total degree ≤ ``degree``."""
        return int((self.degrees.sum(1) <= degree).sum())

    def penalty(self, degree: int, decay: float) -> np.ndarray:
        """The regulariser's weight of every feature column, ``decay ** (total degree of its basis
        function)`` (powers by repeated multiplication: no libm), for the basis of ``degree``."""
        pw = [1.0]
        for _ in range(degree):
            pw.append(pw[-1] * decay)
        tot = self.degrees[: self.n_basis(degree)].sum(1)
        return np.repeat(np.array([pw[t] for t in tot]), self.nz)

    def fit(self, gamma: float | np.ndarray, degree: int, decay: float = 1.0,
            meta: dict[str, Any] | None = None) -> SvmLpvModel:
        """Solve the ridge LS-SVM for (γ per state, degree, decay) and return the model in the Chebyshev
        form. The regulariser weighs the coefficients of a basis function of total degree n by
        ``decay ** n`` (1: the plain ridge): the growth with the degree that the RBF kernel's norm
        imposes, which a wide RBF kernel turns into its smoothness (docs/identification.md)."""
        g = _gammas(gamma)
        degree = int(degree)
        decay = float(decay)
        if not 0 <= degree <= self.max_degree:
            raise ValueError(f"degree must be in [0, {self.max_degree}], got {degree}")
        if not (math.isfinite(decay) and decay >= 1.0):
            raise ValueError(f"decay must be a finite number >= 1, got {decay}")
        M = self.n_basis(degree)
        k = M * self.nz
        H = self.H[:k, :k]
        pen = self.penalty(degree, decay)
        w = np.empty((k, N_X))
        for gi in np.unique(g):
            rows = np.flatnonzero(g == gi)
            Hg = H.copy()
            Hg[np.arange(k), np.arange(k)] += pen / gi
            w[:, rows] = det_cholesky_solve(Hg, self.b[:k, rows])
        G = w.reshape(M, self.nz, N_X).transpose(0, 2, 1)  # (M, n_x, nz)
        WA, WB, Wc = _physical(np.ascontiguousarray(G), self.sc)
        info = {**self.meta_base, "gamma": g.tolist(), "degree": degree, "decay": decay, "sigma": None,
                "form": f"Chebyshev polynomial kernel, total degree {degree} ({M} basis functions), "
                        f"penalty decay {decay:.4g} per degree",
                **(meta or {})}
        return SvmLpvModel(self.degrees[:M].astype(float), 0.0, self.sc.p_offset, self.sc.p_scale,
                           self.sc.p_index, WA, WB, Wc, info, basis="chebyshev")


def cancellation_factor(model: SvmLpvModel, X: np.ndarray, U: np.ndarray) -> float:
    """max over the rows and states of Σ_j |t_j| / |Σ_j t_j|, t_j = k_j(p) (W_j · [x; u; 1]) the terms of
    the kernel expansion of the one-step prediction x(k+1) at (X[k], U[k]) (X (T+1, 3) or (T, 3)): how
    many times larger the terms are than the output they sum to (1 = no cancellation; 1e9 = 9 digits lost)."""
    U = np.atleast_2d(np.asarray(U, float))
    X = np.atleast_2d(np.asarray(X, float))[: U.shape[0]]
    K = model.kernel_batch(model.scheduling_batch(U))  # (T, M)
    WA = model.WA.reshape(-1, N_X, N_X)
    WB = model.WB.reshape(-1, N_X, N_U)
    t = K[:, :, None] * (matvec(WA[None], X[:, None, :]) + matvec(WB[None], U[:, None, :N_U]) + model.Wc[None])
    return float(np.max(np.abs(t).sum(1) / np.abs(t.sum(1))))
