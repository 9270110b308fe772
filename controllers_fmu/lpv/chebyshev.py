"""The Chebyshev basis of the SVM-LPV form: a polynomial kernel that does not cancel (docs/identification.md).

The form (the project contract, beside the RBF form of :mod:`.kernel`)::

    ps     = (p - p_offset) / p_scale                   scaled scheduling vector, (n_p,), in [-1, 1] on the data
    b_j    = T_{d_j1}(ps_1) · T_{d_j2}(ps_2) ···        basis function j (T_n: Chebyshev polynomial of the first kind)
    v(p)   = Σ_j b_j W_j = Wᵀ b                         [vec_rowmajor(A), vec_rowmajor(B), c]

with the degrees ``d_j`` (M, n_p) of every basis function (all multi-indices of total degree ≤ D, in
order of total degree: the basis of degree D - 1 is the first rows of that of D) and W = [WA WB Wc]
(M, 21) in physical units. The LS-SVM with the kernel K(p, q) = b(p)ᵀ b(q) is a ridge regression on
the explicit features b(p) ⊗ z (:mod:`.svm`).

Why this basis (measured, docs/identification.md): at the Bayesian search's optimum the RBF kernel of
the paper is so wide (σ = 36 on a [-1, 1]² schedule: every kernel value between 0.89 and 1) that its
200-centre expansion is a low-degree polynomial carried by coefficients of 1e5-6e7 that cancel to
outputs of 1e2: 9 digits lost in every evaluation and weights undetermined in their 7th digit by the
identification's solve. |T_n| ≤ 1 on [-1, 1] and the degree-2 basis has 6 functions, so the same fit
needs weights of the outputs' size (cancellation factor about 1e2).

Evaluation order (machine independence): everything is ``+ - * /`` on doubles in a fixed order, no
``exp``, no BLAS: the tables T_n, T'_n, T''_n by their three-term recurrences (below), each product
of tables left to right, every sum over j (and over q in the Hessian contraction) sequential from the
first term, as numpy's reduction along a non-contiguous axis runs it (:func:`seq_sum0`). The C MPC
(``controllers_fmu/mpc/native/mpc_core.c``) does the same operations in the same order, so both give the same
bits on every machine. Derivatives, with ∂ps_a/∂u_{p_index[a]} = 1/p_scale_a::

    T_{n+1} = (2x) T_n - T_{n-1},  T'_{n+1} = 2 T_n + (2x) T'_n - T'_{n-1},  T''_{n+1} = 4 T'_n + (2x) T''_n - T''_{n-1}
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .kernel import N_U, N_V, KernelViews


def total_degree_indices(n_p: int, degree: int) -> np.ndarray:
    """All multi-indices (M, n_p) of total degree ≤ ``degree``, ordered by total degree, then
    lexicographically from the first component down (so the basis of degree D-1 is a prefix)."""
    if n_p < 1 or degree < 0:
        raise ValueError(f"need n_p >= 1 and degree >= 0, got {n_p}, {degree}")

    def parts(total: int, k: int) -> list[tuple[int, ...]]:
        if k == 1:
            return [(total,)]
        return [(i, *rest) for i in range(total, -1, -1) for rest in parts(total - i, k - 1)]

    rows = [r for t in range(degree + 1) for r in parts(t, n_p)]
    return np.array(rows, dtype=int).reshape(-1, n_p)


def cheb_tables(x: float, dmax: int, order: int = 0) -> tuple[list[float], ...]:
    """(T_0..T_dmax)(x) and, for ``order`` 1 or 2, T' and T'' (module doc's recurrences, plain floats)."""
    T = [1.0, x]
    D = [0.0, 1.0]
    D2 = [0.0, 0.0]
    x2 = 2.0 * x
    for n in range(1, dmax):
        T.append(x2 * T[n] - T[n - 1])
        if order >= 1:
            D.append(2.0 * T[n] + x2 * D[n] - D[n - 1])
        if order >= 2:
            D2.append(4.0 * D[n] + x2 * D2[n] - D2[n - 1])
    n = dmax + 1
    if order == 0:
        return (T[:n],)
    if order == 1:
        return T[:n], D[:n]
    return T[:n], D[:n], D2[:n]


def cheb_vander(x: np.ndarray, dmax: int) -> np.ndarray:
    """T_0..T_dmax at every element of x, shape (len(x), dmax + 1), by the same recurrence as
    :func:`cheb_tables` (the same bits, elementwise)."""
    x = np.asarray(x, dtype=float).reshape(-1)
    out = np.empty((x.size, dmax + 1))
    out[:, 0] = 1.0
    if dmax >= 1:
        out[:, 1] = x
    x2 = 2.0 * x
    for n in range(1, dmax):
        out[:, n + 1] = x2 * out[:, n] - out[:, n - 1]
    return out


def seq_sum0(a: np.ndarray) -> np.ndarray:
    """Σ over axis 0, term after term from the first (numpy's reduction along a non-contiguous axis
    adds whole rows in order: no pairwise blocking, no BLAS, the same bits on every CPU)."""
    a = np.asarray(a)
    if a.shape[0] == 0:
        return np.zeros(a.shape[1:])
    return np.add.reduce(a, axis=0) if a.ndim > 1 else _seq_sum_1d(a)


def _seq_sum_1d(a: np.ndarray) -> float:
    s = 0.0
    for t in a.tolist():
        s += t
    return s


def basis_values(ps: np.ndarray, degrees: np.ndarray) -> np.ndarray:
    """b_j(ps) for each row of ps (T, n_p): shape (T, M); products of tables left to right."""
    ps = np.atleast_2d(np.asarray(ps, dtype=float))
    dmax = int(degrees.max()) if degrees.size else 0
    out = None
    for a in range(degrees.shape[1]):
        t = cheb_vander(ps[:, a], dmax)[:, degrees[:, a]]
        out = t if out is None else out * t
    return out if out is not None else np.ones((ps.shape[0], degrees.shape[0]))


class ChebKernel(KernelViews):
    """Evaluation of a Chebyshev form and its derivatives with respect to u: the interface of
    :class:`.kernel.RbfKernel` (the MPC uses either)."""

    basis = "chebyshev"

    def __init__(self, degrees: np.ndarray, p_offset: np.ndarray, p_scale: np.ndarray,
                 p_index: Sequence[int] | np.ndarray, w: np.ndarray) -> None:
        d = np.asarray(degrees)
        if d.ndim == 1:
            d = d[:, None]
        if not np.array_equal(d, np.round(d)) or (d.size and d.min() < 0):
            raise ValueError("Chebyshev degrees must be non-negative integers")
        self.degrees = d.astype(int)
        self.p_offset = np.asarray(p_offset, dtype=float).reshape(-1)
        self.p_scale = np.asarray(p_scale, dtype=float).reshape(-1)
        self.p_index = np.asarray(p_index, dtype=int).reshape(-1)
        w = np.asarray(w, dtype=float)
        n_p = self.p_index.size
        if w.shape != (d.shape[0], N_V) or d.shape[1] != n_p:
            raise ValueError("Chebyshev form has inconsistent shapes")
        self.n_p = n_p
        self.dmax = int(self.degrees.max()) if self.degrees.size else 0
        self.w = np.ascontiguousarray(w)  #: W (M, 21)
        self._wt = np.ascontiguousarray(w.T)  # (21, M)
        self._deg_l = [tuple(int(v) for v in row) for row in self.degrees]
        self._pidx_l = [(int(i), float(o), float(sc))
                        for i, o, sc in zip(self.p_index, self.p_offset, self.p_scale, strict=True)]
        self._sidx_l = [(a, o, sc) for a, (_i, o, sc) in enumerate(self._pidx_l)]
        self._inv_scale_l = [1.0 / sc for _i, _o, sc in self._pidx_l]
        self._hscale_l = [[ia * ib for ib in self._inv_scale_l] for ia in self._inv_scale_l]
        self._set_w3()
        # the hot path's constants: derivative orders of the value and gradient rows, and where the
        # gradient's columns go in dv/du (21 x 3), with their 1/p_scale
        self._ks0 = [0] * n_p
        self._ks1 = [self._unit(a) for a in range(n_p)]
        self._gcols = [i for i, _o, _sc in self._pidx_l]
        self._inv_scale = np.array(self._inv_scale_l)

    def _set_w3(self) -> None:
        self._w3 = self.w[:, None, :]  # W as (M, 1, 21), the broadcast of :meth:`_contract`

    @classmethod
    def from_form(cls, kf: dict[str, Any]) -> ChebKernel:
        w = np.hstack([np.asarray(kf["WA"], float), np.asarray(kf["WB"], float), np.asarray(kf["Wc"], float)])
        return cls(kf["centers"], kf["p_offset"], kf["p_scale"], kf["p_index"], w)

    @property
    def n_centers(self) -> int:
        return self.degrees.shape[0]

    def scaled(self, f: np.ndarray) -> ChebKernel:
        """The form with W_j replaced by f_j W_j (the speed slice, :meth:`..svm.SvmLpvModel.at_exogenous`)."""
        f = np.asarray(f, dtype=float).reshape(-1)
        if f.shape != (self.n_centers,):
            raise ValueError(f"need one factor per basis function ({self.n_centers}), got {f.shape}")
        new = object.__new__(ChebKernel)
        new.__dict__.update(self.__dict__)
        new.w = self.w * f[:, None]
        new._wt = np.ascontiguousarray(new.w.T)
        new._set_w3()
        return new

    # ------------------------------------------------------------------ one point
    def _tables(self, vals: Sequence[float], idx: list[tuple[int, float, float]], order: int) -> list[tuple]:
        """The Chebyshev tables (T[, T'[, T'']]) of every scaled component ps_a = (vals[i_a] - o_a) / s_a."""
        return [cheb_tables((vals[i] - o) / sc, self.dmax, order) for i, o, sc in idx]

    def _products(self, tabs: list[tuple], ks: Sequence[int]) -> list[float]:
        """Π_c tabs[c][ks[c]][d_jc] for every basis function j (left to right): with ks[c] the order of
        the derivative in component c, the values (0, 0), the gradient rows (1, 0), (0, 1), the
        Hessian's (2, 0), (1, 1), (0, 2)."""
        if self.n_p == 2:
            t0, t1 = tabs[0][ks[0]], tabs[1][ks[1]]
            return [t0[i] * t1[k] for i, k in self._deg_l]
        cols = [tabs[c][ks[c]] for c in range(self.n_p)]
        out = []
        for d in self._deg_l:
            v = cols[0][d[0]]
            for c in range(1, self.n_p):
                v = v * cols[c][d[c]]
            out.append(v)
        return out

    def _unit(self, a: int, b: int | None = None) -> list[int]:
        """Derivative orders per component for ∂/∂ps_a (and ∂/∂ps_b)."""
        ks = [0] * self.n_p
        ks[a] += 1
        if b is not None:
            ks[b] += 1
        return ks

    def _contract(self, F: np.ndarray) -> np.ndarray:
        """Σ_j F[r, j] W_j for each row r of F: (R, 21), each sum sequential over j (module doc;
        :func:`seq_sum0`'s reduction, called directly: F has at least one row)."""
        return np.add.reduce(F.T[:, :, None] * self._w3, axis=0)

    def vec_sched(self, p: Sequence[float] | np.ndarray) -> np.ndarray:
        pl = p.tolist() if isinstance(p, np.ndarray) else list(p)
        return self._contract(np.array([self._products(self._tables(pl, self._sidx_l, 0), [0] * self.n_p)]))[0]

    def vec(self, u: Sequence[float] | np.ndarray) -> np.ndarray:
        ul = u.tolist() if isinstance(u, np.ndarray) else list(u)
        return self._contract(np.array([self._products(self._tables(ul, self._pidx_l, 0), [0] * self.n_p)]))[0]

    def eval_lists(self, ul: list[float], grad: bool) -> tuple[list[float], list[float] | None, tuple[Any, ...]]:
        """(v as 21 floats, dv/du row-major (63) or None, cache for :meth:`hess_contract_lists`).

        dv/du[q][i_a] = (Σ_j ∂b_j/∂ps_a W_jq) / p_scale_a, one array product per column (the same
        IEEE product as a float's); the tables' second derivatives are left to
        :meth:`hess_contract_lists`, which most evaluations never call."""
        tabs = self._tables(ul, self._pidx_l, 1 if grad else 0)
        rows = [self._products(tabs, self._ks0)]
        if not grad:
            return self._contract(np.array(rows))[0].tolist(), None, (tabs, list(ul))
        rows += [self._products(tabs, ks) for ks in self._ks1]
        r = self._contract(np.array(rows))
        g = np.zeros((N_V, N_U))
        g[:, self._gcols] = r[1:].T * self._inv_scale
        return r[0].tolist(), g.ravel().tolist(), (tabs, list(ul))

    def hess_contract_lists(self, cache: tuple[Any, ...], omega: list[float]) -> list[float]:
        """Σ_q ω_q ∂²v_q/∂u² (9 floats): wk_j = Σ_q ω_q W_jq (sequential over q), then
        Σ_j wk_j ∂²b_j/∂ps_a∂ps_b (sequential over j), times 1/(p_scale_a p_scale_b)."""
        tabs, ul = cache
        if len(tabs[0]) < 2:
            raise ValueError("hess_contract needs the cache of eval_lists(..., grad=True)")
        if len(tabs[0]) < 3:  # the second derivatives, from the same scaled values (the same bits)
            tabs = self._tables(ul, self._pidx_l, 2)
        wk = seq_sum0(np.array(omega)[:, None] * self._wt).tolist()  # (M,)
        h = [0.0] * 9
        for a in range(self.n_p):
            for b in range(a, self.n_p):
                m = 0.0
                for wj, dj in zip(wk, self._products(tabs, self._unit(a, b)), strict=True):
                    m += wj * dj
                ia, ib = self._pidx_l[a][0], self._pidx_l[b][0]
                h[3 * ia + ib] = h[3 * ib + ia] = m * self._hscale_l[a][b]
        return h

    def vec_grad_hess(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(v, dv/du (21, 3), ∂²v/∂u² (21, 3, 3)) explicitly (the reference the contraction is tested against)."""
        tabs = self._tables(np.asarray(u, dtype=float).tolist(), self._pidx_l, 2)
        g = np.zeros((N_V, N_U))
        h = np.zeros((N_V, N_U, N_U))
        v = self._contract(np.array([self._products(tabs, [0] * self.n_p)]))[0]
        for a in range(self.n_p):
            ia = self.p_index[a]
            g[:, ia] = self._contract(np.array([self._products(tabs, self._unit(a))]))[0] * self._inv_scale_l[a]
            for b in range(self.n_p):
                d2 = self._contract(np.array([self._products(tabs, self._unit(a, b))]))[0]
                h[:, ia, self.p_index[b]] = d2 * self._hscale_l[a][b]
        return v, g, h

    # ------------------------------------------------------------------ many points
    def values_batch(self, P: np.ndarray) -> np.ndarray:
        """b(p) for each row of P (physical scheduling values), shape (T, M)."""
        ps = (np.atleast_2d(np.asarray(P, dtype=float)) - self.p_offset) / self.p_scale
        return basis_values(ps, self.degrees)

    def vec_batch(self, P: np.ndarray) -> np.ndarray:
        """v for each row of P, shape (T, 21): each sum sequential over j (no BLAS)."""
        B = self.values_batch(P)
        return seq_sum0(B.T[:, :, None] * self.w[:, None, :])
