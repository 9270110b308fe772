"""A known smooth LPV system for self-checks of the identification (its true A(p) and
B(p) are known, so a fit can be checked against them).

x = [torque_Nm, p_man_kPa, nox_ppm]-like states, u = [fuel_mg, soi_deg_atdc,
vgt_pct_open] in the paper's constraint box, scheduling p = (FQ, SOI).
Source: invented for testing (stable for every p in the box); no physics.
"""

from __future__ import annotations

import numpy as np

from fmu_common.signals import CONSTRAINTS, CONTROLLER_OUTPUTS

from .metrics import matvec

#: Input box used by the synthetic experiments (the paper's constraint table).
U_LO = np.array([CONSTRAINTS[k][0] for k in CONTROLLER_OUTPUTS])
U_HI = np.array([CONSTRAINTS[k][1] for k in CONTROLLER_OUTPUTS])
#: Centre of the scheduling box [fuel_mg, soi_deg_atdc]: mid-range of the constraint table (45, 4.5).
P_OFFSET = (U_LO[:2] + U_HI[:2]) / 2.0
#: Half-width of the scheduling box [fuel_mg, soi_deg_atdc] (35, 6.5).
P_SCALE = (U_HI[:2] - U_LO[:2]) / 2.0


def _ab(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = (P[..., 0] - P_OFFSET[0]) / P_SCALE[0]
    b = (P[..., 1] - P_OFFSET[1]) / P_SCALE[1]
    return a, b


def true_matrices(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True A(p) (…,3,3) and B(p) (…,3,3) at scheduling points P (…, 2) = (FQ, SOI)."""
    P = np.asarray(P, float)
    a, b = _ab(P)
    one = np.ones_like(a)
    z = np.zeros_like(a)
    A = np.stack([
        np.stack([0.30 + 0.10 * a, 0.40 * (1 + 0.3 * b), z], -1),
        np.stack([0.02 * one, 0.85 + 0.05 * b, z], -1),
        np.stack([0.5 * a * b, 1.5 * (1 + 0.5 * a), 0.55 + 0.15 * a * b], -1),
    ], -2)
    B = np.stack([
        np.stack([4.0 * (1 + 0.2 * b), -2.0 * one, 0.3 * one], -1),
        np.stack([1.0 * (1 + 0.2 * a), 0.1 * one, -0.8 * (1 + 0.3 * a)], -1),
        np.stack([3.0 + 1.5 * a, -8.0 * (1 + 0.3 * a), 2.0 * (1 - 0.5 * b)], -1),
    ], -2)
    return A, B


def aprbs(n: int, seed: int, hold_min: int = 1, hold_max: int = 8,
          lo: np.ndarray = U_LO, hi: np.ndarray = U_HI) -> np.ndarray:
    """Amplitude-modulated pseudo-random steps: each input holds a uniform level for 1-8 steps."""
    rng = np.random.default_rng(seed)
    U = np.empty((n, lo.size))
    for j in range(lo.size):
        k = 0
        while k < n:
            h = int(rng.integers(hold_min, hold_max + 1))
            U[k:k + h, j] = rng.uniform(lo[j], hi[j])
            k += h
    return U


def simulate_true(U: np.ndarray, x0: np.ndarray | None = None, noise_std: float = 0.0,
                  seed: int = 0) -> np.ndarray:
    """Trajectory X (T+1, 3) of the true system for inputs U (T, 3); optional white output noise."""
    U = np.asarray(U, float)
    A, B = true_matrices(U[:, :2])
    X = np.empty((U.shape[0] + 1, 3))
    X[0] = np.array([150.0, 150.0, 300.0]) if x0 is None else x0
    for k in range(U.shape[0]):
        X[k + 1] = matvec(A[k], X[k]) + matvec(B[k], U[k])  # fixed-order sums: the same data on every CPU
    if noise_std > 0:
        X = X + noise_std * np.random.default_rng(seed).standard_normal(X.shape) * np.std(X, 0)
    return X
