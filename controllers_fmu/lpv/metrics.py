"""Model evaluation: the project's one NRMSE definition and free-run simulation."""

from __future__ import annotations

from typing import Any

import numpy as np


def nrmse(y_true: np.ndarray, y_pred: np.ndarray) -> np.ndarray:
    """Normalised root-mean-square error per column, in percent.

    ``NRMSE_i = 100 * sqrt(mean_k (y_pred[k,i] - y_true[k,i])**2) / (max_k y_true[k,i] - min_k y_true[k,i])``

    i.e. the RMSE divided by the range of the *measured* signal. This is the
    project's one definition (used for every NRMSE we report). The paper
    (Norouzi et al. 2022, Sec. 4.2) does not define its NRMSE; range
    normalisation is the most common choice in that group's engine-modelling
    papers and gives numbers of the paper's size (a few percent for torque
    with a linear model), whereas MATLAB's ``goodnessOfFit`` NRMSE divides
    by ``||y - mean(y)||`` (the standard deviation), which would make the
    paper's 4 % linear-model torque error an unusually poor fit. A constant
    reference column (zero range) gives ``nan``.

    1-D inputs are treated as one column; returns an array of shape (n_cols,).
    """
    yt = np.asarray(y_true, dtype=float)
    yp = np.asarray(y_pred, dtype=float)
    if yt.ndim == 1:
        yt = yt[:, None]
        yp = yp.reshape(-1, 1)
    if yt.shape != yp.shape:
        raise ValueError(f"shape mismatch {yt.shape} vs {yp.shape}")
    rmse = np.sqrt(np.mean((yp - yt) ** 2, axis=0))
    rng = np.ptp(yt, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(rng > 0, 100.0 * rmse / np.where(rng > 0, rng, 1.0), np.nan)
    return out


def matvec(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``A @ x`` over the last axes (stacked: ``A`` (..., n, m), ``x`` (..., m)), every sum term after term
    from the first: no BLAS, no einsum, so the same bits on every CPU and OpenBLAS kernel
    (docs/numerics.md)."""
    A = np.asarray(A, dtype=float)
    x = np.asarray(x, dtype=float)
    acc = A[..., 0] * x[..., None, 0]
    for j in range(1, A.shape[-1]):
        acc = acc + A[..., j] * x[..., None, j]
    return acc


def simulate(model: Any, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
    """Free-run simulation: x(k+1) = A(p(k)) x(k) + B(p(k)) u(k) + c(p(k)), own predictions fed back.

    ``x0`` (n_x,) is the initial state, ``U`` (T, n_u) the inputs (u_ext for a model with
    exogenous scheduling: columns beyond B's width schedule but do not multiply B); returns
    ``X`` (T+1, n_x) with ``X[0] = x0`` and ``X[k+1]`` the prediction after
    applying ``U[k]``. Models whose scheduling depends on u only and that
    provide ``matrices_batch(P)`` are evaluated in one batch (the matrices
    do not depend on the simulated state); otherwise ``scheduling`` and
    ``matrices`` are called per step.
    """
    U = np.atleast_2d(np.asarray(U, dtype=float))
    T = U.shape[0]
    x = np.asarray(x0, dtype=float).copy()
    X = np.empty((T + 1, x.size))
    X[0] = x
    if getattr(model, "schedules_on_u_only", False) and hasattr(model, "matrices_batch"):
        A, B, c = model.matrices_batch(model.scheduling_batch(U))
        Bu = matvec(B, U[:, : B.shape[-1]]) + c
        for k in range(T):
            x = matvec(A[k], x) + Bu[k]
            X[k + 1] = x
        return X
    for k in range(T):
        A, B, c = model.matrices(model.scheduling(x, U[k]))
        x = matvec(A, x) + matvec(B, U[k][: B.shape[-1]]) + c
        X[k + 1] = x
    return X


def one_step(model: Any, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """One-step predictions x̂(k+1) = A(p(k)) x(k) + B(p(k)) u(k) + c(p(k)) from the measured x(k).

    ``X`` (T+1, n_x) measured states, ``U`` (T, n_u) (u_ext allowed, as in :func:`simulate`);
    returns (T, n_x), the prediction of X[1:]. Needs ``scheduling_batch``/``matrices_batch``.
    """
    U = np.atleast_2d(np.asarray(U, dtype=float))
    A, B, c = model.matrices_batch(model.scheduling_batch(U))
    return matvec(A, X[:-1]) + matvec(B, U[:, : B.shape[-1]]) + c
