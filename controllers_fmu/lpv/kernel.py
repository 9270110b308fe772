"""The RBF kernel model of the SVM-LPV form: value, gradient, Hessian contraction (paper Sec. 4.1).

The one implementation used by the SVM-LPV model (:mod:`.svm`: identification and
evaluation), the MPC (``mpc.problem``, ``mpc.controller``), its exact CasADi
reference (``mpc.exact``) and the synthetic test models (``mpc.synthetic``).

Kernel form (the project contract; a model's ``kernel_form()`` returns these arrays)::

    p      = u[p_index]                       scheduling vector, physical units
    ps     = (p - p_offset) / p_scale         scaled scheduling vector, (n_p,)
    k_j    = exp(-||ps - c_j||² / (2σ))       RBF kernel at the centres c_j, j = 1..M  (paper eq. 15)
    v(p)   = Σ_j k_j W_j = Wᵀ k               [vec_rowmajor(A), vec_rowmajor(B), c]  (paper eq. 17)

with W = [WA WB Wc] (M, 21) in physical units (scaling folded in, see :mod:`.svm`).
Derivatives, with a, b indexing the scheduling components and ∂ps_a/∂u_{p_index[a]} = 1/p_scale_a
(the other inputs do not move p)::

    ∂k_j/∂ps_a       = k_j (c_ja - ps_a) / σ
    ∂²k_j/∂ps_a∂ps_b = k_j [(c_ja - ps_a)(c_jb - ps_b) / σ² - δ_ab / σ]

Three codings of that one definition, each where it is needed:

* :func:`scaled_schedule` and :func:`kernel_values`: the definition as written, over
  columns with only ``+ - * /`` and a given ``exp``, so the same function builds numpy
  arrays (the synthetic models) and CasADi expressions (the exact reference).
* :class:`RbfKernel`: the fast numpy form for one point, the per-cycle hot path of the
  MPC and the SVM-LPV model's ``matrices``. The exponent is linear in
  φ = [ps, ||ps||², 1] (||ps - c||² = ||c||² - 2 c·ps + ||ps||²), so one (M × (n_p + 2))
  product gives all M exponents; value and gradient come from one product of k with the
  stacked rows [Wᵀ; (W c_a)ᵀ], the Hessian contraction from the ω-weighted moments
  (:meth:`RbfKernel.hess_contract_lists`). :meth:`RbfKernel.vec_grad_hess` forms the
  derivatives explicitly from :func:`kernel_values`: the reference the fast form is
  tested against.
* :func:`sqdist` + :func:`gram`: many points at once (identification, batch evaluation).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

#: Length of v = [vec_rowmajor(A) (9), vec_rowmajor(B) (9), c (3)].
N_V = 21
#: Number of inputs u = [fuel_mg, soi_deg_atdc, vgt_pct_open].
N_U = 3


def scaled_schedule(u: Sequence[Any], p_index: Sequence[int], p_offset: Sequence[float],
                    p_scale: Sequence[float]) -> list[Any]:
    """ps_a = (u[p_index[a]] - p_offset[a]) / p_scale[a] (see module doc) for numbers or symbols."""
    return [(u[int(i)] - float(o)) / float(s) for i, o, s in zip(p_index, p_offset, p_scale, strict=True)]


def kernel_values(ps: Sequence[Any], columns: Sequence[Any], sigma: float, exp: Callable[[Any], Any]) -> Any:
    """k_j = exp(-Σ_a (c_ja - ps_a)² / (2σ)) for all centres j (paper eq. 15), the definition as written.

    ``columns[a]`` holds coordinate a of every centre (numpy (M,) or a CasADi DM (M, 1));
    ``ps[a]`` is a number, a symbol or an array that broadcasts against it (a (T, 1)
    column gives the (T, M) kernel matrix). Only ``+ - * /`` and ``exp`` are used.
    """
    acc = None
    for c_a, p_a in zip(columns, ps, strict=True):
        d = c_a - p_a
        acc = d * d if acc is None else acc + d * d
    return exp(-acc / (2.0 * sigma))


def sqdist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared distances ||a_i - b_j||² (rows of a against rows of b), clipped at 0."""
    d = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T
    np.maximum(d, 0.0, out=d)
    return d


def gram(d2: np.ndarray, sigma: float) -> np.ndarray:
    """Kernel values exp(-d2 / (2σ)) from squared distances (paper eq. 15)."""
    return np.exp(d2 * (-0.5 / sigma))


class KernelViews:
    """The numpy views of a kernel form's hot path (:meth:`eval_lists`, :meth:`hess_contract_lists`),
    shared by :class:`RbfKernel` and :class:`.chebyshev.ChebKernel`."""

    def eval_lists(self, ul: list[float], grad: bool) -> tuple[list[float], list[float] | None, tuple[Any, ...]]:
        raise NotImplementedError

    def hess_contract_lists(self, cache: tuple[Any, ...], omega: list[float]) -> list[float]:
        raise NotImplementedError

    def vec_and_grad(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(v (21,), dv/du (21, 3)): :meth:`eval_lists` as arrays."""
        v, g, _ = self.eval_lists(np.asarray(u, dtype=float).tolist(), True)
        return np.array(v), np.array(g).reshape(N_V, N_U)

    def vec_grad_cache(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple[Any, ...]]:
        """(v, dv/du, cache for :meth:`hess_contract`)."""
        v, g, cache = self.eval_lists(np.asarray(u, dtype=float).tolist(), True)
        return np.array(v), np.array(g).reshape(N_V, N_U), cache

    def hess_contract(self, cache: tuple[Any, ...], omega: np.ndarray) -> np.ndarray:
        """Σ_q ω_q ∂²v_q/∂u² (3, 3): :meth:`hess_contract_lists` as an array."""
        return np.array(self.hess_contract_lists(cache, np.asarray(omega, dtype=float).tolist())).reshape(N_U, N_U)


class RbfKernel(KernelViews):
    """Fast evaluation of a kernel form and its derivatives with respect to u (see module doc).

    The point methods are not re-entrant across threads (one preallocated buffer).
    """

    basis = "rbf"

    def __init__(self, centers: np.ndarray, sigma: float, p_offset: np.ndarray, p_scale: np.ndarray,
                 p_index: Sequence[int] | np.ndarray, w: np.ndarray) -> None:
        c = np.asarray(centers, dtype=float)
        if c.ndim == 1:
            c = c[:, None]
        self.sigma = float(sigma)
        self.p_offset = np.asarray(p_offset, dtype=float).reshape(-1)
        self.p_scale = np.asarray(p_scale, dtype=float).reshape(-1)
        self.p_index = np.asarray(p_index, dtype=int).reshape(-1)
        w = np.asarray(w, dtype=float)
        n_p = self.p_index.size
        if w.shape != (c.shape[0], N_V) or c.shape[1] != n_p:
            raise ValueError("kernel form has inconsistent shapes")
        self.centers = c
        self.n_p = n_p
        self.w = np.ascontiguousarray(w)  #: W = [WA WB Wc] (M, 21)
        self._wt = np.ascontiguousarray(w.T)  # (21, M)
        # exponent -||ps - c||^2 / (2 sigma) = E @ [ps, ||ps||^2, 1]
        cn = (c * c).sum(1) / (2.0 * self.sigma)
        self._e = np.ascontiguousarray(np.hstack([c / self.sigma, np.full((c.shape[0], 1), -0.5 / self.sigma),
                                                  -cn[:, None]]))
        self._phi = np.ones(n_p + 2)
        pairs = list(zip(*np.triu_indices(n_p), strict=True))
        # [W'; (W c_a)'] (21 (1 + n_p), M): one product with k gives v and sum_j W_j k_j c_ja
        self._ww1 = np.ascontiguousarray(np.vstack([self._wt] + [self._wt * c[:, a] for a in range(n_p)]))
        # [1; c_a; c_a c_b (a <= b)] (1 + n_p + n_p (n_p + 1) / 2, M): the moments of the Hessian contraction
        self._c2u = np.ascontiguousarray(np.vstack([np.ones(c.shape[0])] + [c[:, a] for a in range(n_p)]
                                                   + [c[:, a] * c[:, b] for a, b in pairs]))
        self._pairs = [(1 + n_p + t, int(a), int(b)) for t, (a, b) in enumerate(pairs)]
        self._pidx_l = [(int(i), float(o), float(sc))
                        for i, o, sc in zip(self.p_index, self.p_offset, self.p_scale, strict=True)]
        self._sidx_l = [(a, o, sc) for a, (_i, o, sc) in enumerate(self._pidx_l)]
        inv = 1.0 / self.p_scale
        self._inv_scale = inv
        self._gscale_l = [float(t) for t in inv / self.sigma]
        self._hscale_l = np.outer(inv, inv).tolist()

    @classmethod
    def from_form(cls, kf: dict[str, Any]) -> RbfKernel:
        """From a model's ``kernel_form()`` dict (centers, sigma, p_offset, p_scale, p_index, WA, WB, Wc)."""
        w = np.hstack([np.asarray(kf["WA"], float), np.asarray(kf["WB"], float), np.asarray(kf["Wc"], float)])
        return cls(kf["centers"], kf["sigma"], kf["p_offset"], kf["p_scale"], kf["p_index"], w)

    @property
    def n_centers(self) -> int:
        return self.centers.shape[0]

    def scaled(self, f: np.ndarray) -> RbfKernel:
        """The kernel form with W_j replaced by f_j W_j (same centres): a copy that shares the
        centre-only arrays, a few multiplications instead of a rebuild (the speed slice of a
        speed-scheduled model, :meth:`..svm.SvmLpvModel.at_exogenous`)."""
        f = np.asarray(f, dtype=float).reshape(-1)
        if f.shape != (self.centers.shape[0],):
            raise ValueError(f"need one factor per centre ({self.centers.shape[0]}), got {f.shape}")
        new = object.__new__(RbfKernel)
        new.__dict__.update(self.__dict__)
        new.w = self.w * f[:, None]
        new._wt = self._wt * f
        new._ww1 = self._ww1 * f
        new._phi = np.ones_like(self._phi)  # the one buffer that is written: not shared
        return new

    # ------------------------------------------------------------------ one point, fast
    def _k(self, vals: Sequence[float], idx: list[tuple[int, float, float]]) -> tuple[np.ndarray, list[float]]:
        """(k, ps) from one product, -||ps - c_j||²/(2σ) = E_j · [ps, ||ps||², 1], with
        ps_a = (vals[i_a] - o_a) / s_a for (i_a, o_a, s_a) in ``idx`` (plain float arithmetic)."""
        phi = self._phi
        ps = []
        s = 0.0
        a = 0
        for i, o, sc in idx:
            t = (vals[i] - o) / sc
            ps.append(t)
            phi[a] = t
            s += t * t
            a += 1
        phi[a] = s
        return np.exp(self._e @ phi), ps

    def vec_sched(self, p: Sequence[float] | np.ndarray) -> np.ndarray:
        """v (21,) at the scheduling vector p (physical units, n_p values)."""
        return self._wt @ self._k(p.tolist() if isinstance(p, np.ndarray) else p, self._sidx_l)[0]

    def vec(self, u: Sequence[float] | np.ndarray) -> np.ndarray:
        """v = [vec_rowmajor(A), vec_rowmajor(B), c] (21,) at the scheduling point of u."""
        return self._wt @ self._k(u.tolist() if isinstance(u, np.ndarray) else u, self._pidx_l)[0]

    def eval_lists(self, ul: list[float], grad: bool) -> tuple[list[float], list[float] | None, tuple[Any, ...]]:
        """Hot path: (v as 21 floats, dv/du flattened row-major (63 floats) or None, cache).

        dv/dps_a = Σ_j W_j ∂k_j/∂ps_a = (Σ_j W_j k_j c_ja - v ps_a) / σ, so one product of k with
        [Wᵀ; (W c_a)ᵀ] gives v and the gradient. Python floats in and out to spare numpy calls;
        the cache feeds :meth:`hess_contract_lists` (second moments computed only when asked).
        """
        k, ps = self._k(ul, self._pidx_l)
        if not grad:
            return (self._wt @ k).tolist(), None, (k, ps)
        r = (self._ww1 @ k).tolist()
        v = r[:21]
        gl = [0.0] * 63  # N_V x N_U (literal constants keep global look-ups out of the hot loops)
        for a, (i, _o, _sc) in enumerate(self._pidx_l):
            psa = ps[a]
            gs = self._gscale_l[a]
            base = 21 * (1 + a)
            for q in range(21):
                gl[3 * q + i] = (r[base + q] - psa * v[q]) * gs
        return v, gl, (k, ps)

    def hess_contract_lists(self, cache: tuple[Any, ...], omega: list[float]) -> list[float]:
        """Σ_q ω_q ∂²v_q/∂u² as 9 floats (row-major) without forming ∂²v/∂u² (cache from :meth:`eval_lists`).

        With the ω-weighted moments m0 = Σ_j (W ω)_j k_j, m1_a = Σ_j (W ω)_j k_j c_ja,
        m2_ab = Σ_j (W ω)_j k_j c_ja c_jb the second derivative of the module doc sums to
        [m2_ab - ps_a m1_b - ps_b m1_a + ps_a ps_b m0] / σ² - δ_ab m0 / σ, times 1/(p_scale_a p_scale_b).
        """
        k, ps = cache
        n_p = len(ps)
        wk = (np.array(omega) @ self._wt) * k
        ml = (self._c2u @ wk).tolist()  # [m0, m1_a, m2_ab (a <= b)]
        m0 = ml[0]
        m1 = ml[1 : 1 + n_p]
        m2 = [[0.0] * n_p for _ in range(n_p)]
        for t, a, b in self._pairs:
            m2[a][b] = m2[b][a] = ml[t]
        s2 = self.sigma * self.sigma
        h = [0.0] * 9
        for a in range(n_p):
            for b in range(n_p):
                t = m2[a][b] - ps[a] * m1[b] - ps[b] * m1[a] + m0 * ps[a] * ps[b]
                val = t / s2 - (m0 / self.sigma if a == b else 0.0)
                h[3 * self._pidx_l[a][0] + self._pidx_l[b][0]] = val * self._hscale_l[a][b]
        return h

    # ------------------------------------------------------------------ explicit reference
    def vec_grad_hess(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(v, dv/du (21, 3), ∂²v/∂u² (21, 3, 3)) from the explicit derivative features of the module doc.

        One product Wᵀ [k, k (c - ps), k (c - ps)_a (c - ps)_b] gives all three; slower than the
        moment form, which is tested against it.
        """
        ps = np.array(scaled_schedule(np.asarray(u, dtype=float), self.p_index, self.p_offset, self.p_scale))
        ct = np.ascontiguousarray(self.centers.T)  # (n_p, M)
        k = kernel_values(ps, ct, self.sigma, np.exp)
        n_p = ps.size
        dc = ct - ps[:, None]  # (n_p, M): c_j - ps
        feats = np.empty((1 + n_p + n_p * n_p, k.size))
        feats[0] = k
        kd = feats[1 : 1 + n_p]
        np.multiply(dc, k, out=kd)
        np.multiply(kd[:, None, :], dc[None, :, :], out=feats[1 + n_p :].reshape(n_p, n_p, -1))
        r = self._wt @ feats.T  # (21, 1 + n_p + n_p^2)
        v = r[:, 0]
        inv = self._inv_scale
        g = np.zeros((N_V, N_U))
        g[:, self.p_index] = r[:, 1 : 1 + n_p] * (inv / self.sigma)
        d2 = r[:, 1 + n_p :].reshape(N_V, n_p, n_p) / self.sigma**2 - v[:, None, None] * (np.eye(n_p) / self.sigma)
        h = np.zeros((N_V, N_U, N_U))
        h[:, self.p_index[:, None], self.p_index[None, :]] = d2 * np.outer(inv, inv)
        return v, g, h

    # ------------------------------------------------------------------ many points
    def values_batch(self, P: np.ndarray) -> np.ndarray:
        """k(p) for each row of P (physical scheduling values), shape (T, M).

        The rows are scaled by multiplying with 1/p_scale, as the identification has always
        done it (its stored figures reproduce bit for bit).
        """
        ps = (np.atleast_2d(P) - self.p_offset) * self._inv_scale
        return gram(sqdist(ps, self.centers), self.sigma)

    def vec_batch(self, P: np.ndarray) -> np.ndarray:
        """v for each row of P, shape (T, 21)."""
        return self.values_batch(P) @ self.w


def kernel_from_form(kf: dict[str, Any]) -> Any:
    """The evaluator of a ``kernel_form()`` dict: :class:`RbfKernel` (``basis`` "rbf", the default) or
    :class:`.chebyshev.ChebKernel` (``basis`` "chebyshev"); both have the same methods."""
    basis = kf.get("basis", "rbf")
    if basis == "chebyshev":
        from .chebyshev import ChebKernel

        return ChebKernel.from_form(kf)
    if basis != "rbf":
        raise ValueError(f"unknown basis {basis!r} in the kernel form")
    return RbfKernel.from_form(kf)
