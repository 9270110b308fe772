"""Exact reference for the LPV-MPC: the true NLP of paper eq. (19)-(21) solved by IPOPT via CasADi.

The SVM-LPV kernel form is written symbolically (CasADi MX) by the kernel
definition of ``lpv/kernel.py`` (``scaled_schedule``, ``kernel_values``:
ps = (u[p_index] - p_offset) / p_scale, k_j = exp(-||ps - c_j||^2 / (2 sigma)),
paper eq. 15; [vec A, vec B, c] = W' k, paper eq. 17), with the scheduling p
a function of the decision u, so IPOPT sees the exact dependence of the
prediction on the move. This is the reference the fast method
(:class:`.controller.LpvMpc`) is checked against; it is ~10x slower and needs
CasADi (imported lazily, so the fast controller and the FMUs do not depend on it).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..base import Command, Measurement
from ..lpv.chebyshev import cheb_tables
from ..lpv.kernel import kernel_from_form, kernel_values, scaled_schedule
from .config import STATUS_HOLD, STATUS_OK, MpcConfig
from .controller import LpvMpc


@dataclass(frozen=True)
class IpoptSettings:
    """IPOPT options of the reference solve."""

    #: IPOPT ``tol`` (scaled NLP error) [-]; 1e-10 was not reachable on the shipped model
    #: (IPOPT hit its cap on 60 % of cycles)
    tol: float = 1e-8
    max_iter: int = 1000  #: IPOPT iteration cap [-]
    acceptable_tol: float = 1e-6  #: IPOPT ``acceptable_tol`` [-]


def _prod(terms: list[Any]) -> Any:
    out = terms[0]
    for t in terms[1:]:
        out = out * t
    return out


class ExactLpvMpc(LpvMpc):
    """Same ``step``/``reset`` interface and diagnostics as :class:`LpvMpc`; solves the NLP with IPOPT.

    Status: 0 IPOPT succeeded (``Solve_Succeeded`` or ``Solved_To_Acceptable_Level``);
    3 IPOPT failed or returned non-finite values: previous move held, clipped.
    """

    def __init__(self, model: Any, config: MpcConfig | None = None, ipopt: IpoptSettings | None = None) -> None:
        super().__init__(model, config)
        kf_fn = getattr(model, "kernel_form", None)
        if not callable(kf_fn):
            raise ValueError("ExactLpvMpc needs a model with kernel_form()")
        self.ipopt = ipopt or IpoptSettings()
        self._build(kf_fn())

    def _build(self, kf: dict[str, Any]) -> None:
        import casadi as ca

        cfg = self.cfg
        kern = kernel_from_form(kf)
        z = ca.MX.sym("z", 4)  # [fuel_mg, soi_deg_atdc, vgt_pct_open, slack_ppm]
        par = ca.MX.sym("par", 10)  # [x0 (3), torque_ref, u_prev (3), d (3)]
        u = z[:3]
        s = z[3]
        x = par[:3]
        tref = par[3]
        u_prev = par[4:7]
        d = par[7:10]
        # the kernel model of lpv/kernel.py, written in CasADi symbols (same definition as the fast path)
        ps = scaled_schedule(u, kern.p_index, kern.p_offset, kern.p_scale)
        if getattr(kern, "basis", "rbf") == "chebyshev":  # lpv/chebyshev.py: products of T_n(ps_a)
            tabs = [cheb_tables(p_a, kern.dmax)[0] for p_a in ps]
            k = ca.vertcat(*[_prod([tabs[a][int(d[a])] for a in range(kern.n_p)]) for d in kern.degrees])
        else:
            k = kernel_values(ps, [ca.DM(c) for c in kern.centers.T], kern.sigma, ca.exp)
        v = ca.mtimes(ca.DM(kern.w.T), k)
        a_m = ca.reshape(v[:9], 3, 3).T  # row-major vec -> matrix
        b_m = ca.reshape(v[9:18], 3, 3).T
        c_v = v[18:21]
        wdu = ca.DM(np.array(cfg.w_du))
        cost = cfg.horizon * cfg.w_fuel * u[0] ** 2 + ca.sum1(wdu * (u - u_prev) ** 2)
        cost += cfg.w_slack_quadratic * s**2 + cfg.w_slack_linear * s
        g = []
        for _ in range(cfg.horizon):
            x = ca.mtimes(a_m, x) + ca.mtimes(b_m, u) + c_v + d
            cost += cfg.w_torque * (x[0] - tref) ** 2 + cfg.w_nox * x[2] ** 2
            g += [x[2] - s, x[2] + s]
        nlp = {"x": z, "p": par, "f": cost, "g": ca.vertcat(*g)}
        opts = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            "ipopt.tol": self.ipopt.tol,
            "ipopt.acceptable_tol": self.ipopt.acceptable_tol,
            "ipopt.max_iter": self.ipopt.max_iter,
        }
        self._solver = ca.nlpsol("lpv_mpc_exact", "ipopt", nlp, opts)
        n = cfg.horizon
        self._lbg = np.tile([-np.inf, cfg.nox_min_ppm], n)
        self._ubg = np.tile([cfg.nox_max_ppm, np.inf], n)
        self._lbx = np.r_[self._umin, 0.0]
        self._ubx = np.r_[self._umax, np.inf]

    def solve(
        self, x0: np.ndarray, torque_ref: float, u_prev: np.ndarray, d: np.ndarray, u_guess: np.ndarray | None = None,
        u_box: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, float, float, int, float]:
        """Solve the NLP once (``u_box``: bounds on the move within the input box, default the box itself).
        Returns (u, slack_ppm, cost, status, wall time [ms])."""
        ug = np.asarray(u_prev if u_guess is None else u_guess, dtype=float)
        lbx, ubx = (self._lbx, self._ubx) if u_box is None else (np.r_[u_box[0], 0.0], np.r_[u_box[1], np.inf])
        t0 = time.perf_counter_ns()
        try:
            sol = self._solver(
                x0=np.r_[ug, 0.0],
                p=np.r_[x0, torque_ref, u_prev, d],
                lbx=lbx,
                ubx=ubx,
                lbg=self._lbg,
                ubg=self._ubg,
            )
            zs = np.asarray(sol["x"], dtype=float).reshape(-1)
            fval = float(sol["f"])
            ok = self._solver.stats().get("return_status") in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        except Exception:  # noqa: BLE001 - solver failure -> fallback
            zs, fval, ok = np.full(4, np.nan), math.nan, False
        dt = (time.perf_counter_ns() - t0) * 1e-6
        if not ok or not np.isfinite(zs).all() or not math.isfinite(fval):
            return np.minimum(np.maximum(u_prev, self._umin), self._umax), 0.0, math.nan, STATUS_HOLD, dt
        u = np.minimum(np.maximum(zs[:3], self._umin), self._umax)
        return u, max(float(zs[3]), 0.0), fval, STATUS_OK, dt

    def step(self, m: Measurement) -> Command:
        """One engine cycle with the exact NLP (same conventions as :meth:`LpvMpc.step`)."""
        t0 = time.perf_counter_ns()
        m.check_finite()
        x0 = m.x
        ta = time.perf_counter_ns()
        v = self.evaluator.vec(x0, self.u_prev)
        t_model = time.perf_counter_ns() - ta
        if np.isfinite(v).all():
            self._update_bias(x0.tolist(), v.tolist(), self.u_prev.tolist())
        u, s, cost, status, t_solve = self.solve(x0, float(m.torque_ref_Nm), self.u_prev, self.d)
        self._x_last = x0
        self.u_prev = u
        total = (time.perf_counter_ns() - t0) * 1e-6
        diag = {
            "solve_time_ms": total,
            "t_model_ms": t_model * 1e-6,
            "t_build_ms": 0.0,
            "t_solve_ms": t_solve,
            "solver_status": float(status),
            "slack_ppm": s,
            "cost": cost if math.isfinite(cost) else 0.0,
            "iterations": float(self._solver.stats().get("iter_count", 0)),
        }
        return Command(float(u[0]), float(u[1]), float(u[2]), diag)
