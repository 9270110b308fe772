"""Synthetic engine-like models for testing and benchmarking the MPC cores.

They follow the :class:`controllers_fmu.base.StateSpaceModel` contract exactly
(``scheduling(x, u) -> p``, ``matrices(p) -> (A, B, c)`` in physical units,
x = [torque_Nm, p_man_kPa, nox_ppm], u = [fuel_mg, soi_deg_atdc, vgt_pct_open])
and the SVM-LPV model also exposes ``kernel_form()`` the way the project's
``SvmLpvModel`` does (RBF kernel of paper Sec. 4.1, ``k_j = exp(-||ps - c_j||^2 / (2 sigma))``,
``vec_rowmajor(A) = k @ WA``, ``vec(B) = k @ WB``, ``c = k @ Wc``).

The *target* quasi-LPV dynamics (hand-made, source: the MPC task brief, issue 5,
and the paper's ARX matrices, eq. 18, for orders of magnitude) are, per engine cycle

    torque:  T+    = 0.7 T + bT_FQ(FQ) FQ - 1.0 SOI + cT                (gain ~5.3 N*m/mg, -3.3 N*m/CAD)
    p_man:   p+    = a_p(FQ) p + (1 - a_p(FQ)) (100 + 2.0 FQ - 1.5 (VGT - 70))   [kPa]
    NOx:     N+    = 0.5 N + 0.5 (g(FQ, SOI) - 1.5 (p - 150))                   [ppm]
    g(FQ, SOI) = 400 exp(-0.12 (SOI - 2)) (FQ / 40)^1.2

with ``a_p`` rising from 0.9 (FQ = 10 mg) to 0.99 (FQ = 80 mg). The NOx map is
written in quasi-LPV form about the scheduling point (FQ, SOI): B gets the
gradient of g and c the remainder, so ``B(p(u)) u + c(p(u)) = g(u)`` exactly.
The kernel weights are fitted by kernel ridge regression on ``n_centers``
seeded random centres, so the model is an RBF expansion exactly like an
identified SVM-LPV model, with realistic evaluation cost; it is evaluated by the
kernel definition of ``lpv/kernel.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..lpv.kernel import kernel_values, scaled_schedule
from ..lpv.synthetic import P_OFFSET, P_SCALE  # scheduling box: centre, half-width

#: Scheduling inputs (indices into u): FQ and SOI, as the paper.
P_INDEX: tuple[int, ...] = (0, 1)


def target_matrices(fq_mg: float, soi_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hand-made quasi-LPV matrices (A, B, c) at the scheduling point (FQ, SOI); see module doc."""
    fq = float(np.clip(fq_mg, 1.0, 120.0))
    soi = float(soi_deg)
    # torque row: mildly nonlinear fuel gain
    b_t_fq = 1.6 - 0.004 * (fq - 40.0)
    # manifold pressure: slow pole rising with fuel
    a_p = 0.9 + 0.09 * (fq - 10.0) / 70.0
    # NOx steady map and its gradient
    g = 400.0 * np.exp(-0.12 * (soi - 2.0)) * (fq / 40.0) ** 1.2
    dg_dfq = 1.2 * g / fq
    dg_dsoi = -0.12 * g
    a = np.array(
        [
            [0.7, 0.02, 0.0],
            [0.0, a_p, 0.0],
            [0.0, -0.5 * 1.5, 0.5],
        ]
    )
    b = np.array(
        [
            [b_t_fq, -1.0, 0.0],
            [(1.0 - a_p) * 2.0, 0.0, -(1.0 - a_p) * 1.5],
            [0.5 * dg_dfq, 0.5 * dg_dsoi, 0.0],
        ]
    )
    c = np.array(
        [
            -8.0 - 0.02 * 150.0,
            (1.0 - a_p) * (100.0 + 1.5 * 70.0),
            0.5 * (g - dg_dfq * fq - dg_dsoi * soi) + 0.5 * 1.5 * 150.0,
        ]
    )
    return a, b, c


@dataclass(frozen=True)
class SyntheticKernelSpec:
    """Construction parameters of :class:`SyntheticSvmLpvModel`."""

    n_centers: int = 1500  #: number of RBF centres N [-]; source: task brief (realistic timing)
    sigma: float = 0.08  #: RBF width sigma in k = exp(-d^2/(2 sigma)) on scaled p [-]; chosen
    ridge: float = 1e-4  #: kernel ridge regularisation of the weight fit [-]; chosen
    seed: int = 0  #: seed of the centre draw [-]
    gain_scale: float = 1.0  #: multiplies B (the input gains) to make a mismatched plant [-]

    def __post_init__(self) -> None:
        if self.n_centers < 10 or self.sigma <= 0 or self.ridge <= 0:
            raise ValueError("n_centers >= 10, sigma > 0 and ridge > 0 required")


class SyntheticSvmLpvModel:
    """RBF-expansion LPV model (SVM-LPV form) fitted to :func:`target_matrices`."""

    def __init__(self, spec: SyntheticKernelSpec | None = None) -> None:
        self.spec = spec or SyntheticKernelSpec()
        rng = np.random.default_rng(self.spec.seed)
        n = self.spec.n_centers
        centers = rng.uniform(-1.15, 1.15, size=(n, len(P_INDEX)))
        phys = P_OFFSET + centers * P_SCALE
        y = np.empty((n, 21))
        for j, (fq, soi) in enumerate(phys):
            a, b, c = target_matrices(fq, soi)
            y[j] = np.concatenate([a.ravel(), self.spec.gain_scale * b.ravel(), c])
        k = self._kernel(centers, centers)
        w = np.linalg.solve(k + self.spec.ridge * np.eye(n), y)
        self.centers = centers
        self.sigma = self.spec.sigma
        self.W = w  # (N, 21) = [WA | WB | Wc]

    def _kernel(self, ps: np.ndarray, centers: np.ndarray) -> np.ndarray:
        """Kernel matrix K_ij = k(ps_i, c_j) (paper eq. 15, ``lpv/kernel.py``), shape (T, M)."""
        return kernel_values([ps[:, a : a + 1] for a in range(ps.shape[1])], list(centers.T), self.spec.sigma, np.exp)

    def scheduling(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Scheduling vector p = [fuel_mg, soi_deg_atdc] (physical units)."""
        u = np.asarray(u, dtype=float)
        return u[list(P_INDEX)].copy()

    def matrices(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, c) at scheduling vector p, physical units."""
        ps = scaled_schedule(np.asarray(p, dtype=float), range(len(P_INDEX)), P_OFFSET, P_SCALE)
        v = kernel_values(ps, list(self.centers.T), self.sigma, np.exp) @ self.W
        return v[:9].reshape(3, 3), v[9:18].reshape(3, 3), v[18:21].copy()

    def kernel_form(self) -> dict[str, np.ndarray | float]:
        """Kernel form per the project contract (see module doc)."""
        return {
            "centers": self.centers.copy(),
            "sigma": float(self.sigma),
            "p_offset": P_OFFSET.copy(),
            "p_scale": P_SCALE.copy(),
            "p_index": np.array(P_INDEX),
            "WA": self.W[:, :9].copy(),
            "WB": self.W[:, 9:18].copy(),
            "Wc": self.W[:, 18:21].copy(),
        }


class ConstantModel:
    """Linear (ARX-like) model with constant matrices: ``scheduling`` returns an empty vector."""

    def __init__(self, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> None:
        self.A = np.array(a, dtype=float).reshape(3, 3)
        self.B = np.array(b, dtype=float).reshape(3, 3)
        self.c = np.array(c, dtype=float).reshape(3)

    def scheduling(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Empty scheduling vector (linear model)."""
        return np.zeros(0)

    def matrices(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The constant (A, B, c)."""
        return self.A.copy(), self.B.copy(), self.c.copy()


def linearised_model(fq_mg: float = 45.0, soi_deg: float = 4.5, gain_scale: float = 1.0) -> ConstantModel:
    """ARX stand-in: :func:`target_matrices` frozen at one operating point."""
    a, b, c = target_matrices(fq_mg, soi_deg)
    return ConstantModel(a, gain_scale * b, c)


def simulate_step(model: object, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """One cycle x(k+1) = A(p) x + B(p) u + c(p) of any StateSpaceModel (used as a plant)."""
    a, b, c = model.matrices(model.scheduling(x, u))  # type: ignore[attr-defined]
    return a @ x + b @ u + c
