"""Fast MPC cores: LPV-MPC (SVM-LPV model) and linear MPC (ARX model), paper Sec. 5.

Per engine cycle, :meth:`LpvMpc.step` solves the OCP of eq. (19)-(21) (see
:class:`.config.MpcConfig` for the exact cost and constraints):

* LPV-MPC: the scheduling p is built from FQ and SOI of the move, which is
  the decision itself, so the exact problem is a small NLP. Three methods
  (``MpcConfig.scheduling_method``):

  - ``"frozen"``: fix p at the previous iterate (first iterate: the previous
    move u(k-1), the warm start), solve the condensed QP (exact for frozen
    matrices), update p from the new move, repeat until the move changes by
    less than ``tol_u_frac`` of the box span or ``max_iterations`` QPs. At
    convergence u* solves the QP *for p(u*)*: a fixed point, not the NLP
    optimum (the sensitivity of A, B, c to u is ignored).
  - ``"gauss_newton"``: sequential QP on the prediction linearised about the
    iterate including dA/du, dB/du, dc/du through p (analytic for the kernel
    form). The cost is a sum of squares of predicted outputs, so this is a
    Gauss-Newton SQP; at convergence it satisfies the NLP's KKT conditions.
  - ``"newton"`` (the default): as ``"gauss_newton"`` plus the exact
    second-order term of the Lagrangian Hessian (the curvature of the
    prediction in u, by a second-order adjoint), when it keeps the QP
    Hessian positive definite: quadratic convergence near the optimum.

* Linear MPC: same problem, constant matrices; H is constant, one QP per cycle.

QPs are solved by daqp (dual active set; exact up to tolerance). The QP is
always feasible (box in u non-empty, NOx limits softened by the slack).
Failures fall back as documented in :data:`.config.STATUS_DOC`; the command
is always finite and inside the box.

Newton details: every iterate's exact rollout gives its true cost (exact-penalty
merit); a step that raised it gets one second-order correction, then is halved.
The first iterate of a cycle uses the last computed second-order Hessian term
(a settled cycle needs no second derivatives); later iterates compute it fresh.

Convergence test (sound from a cold start as well as in a settled loop):

* stop when the QP step of the scheduling inputs (FQ, SOI) is below
  ``tol_u_frac`` of their span: the QP at u_j returned u_j, so u_j satisfies
  the KKT conditions of the NLP (whatever Hessian the QP had);
* or stop early when a Newton step predicts an error below half of that:
  after a step of normalised size dn the error left is ~ C dn^2, with C
  estimated from successive steps (carried across cycles, forgotten at a
  reset). Both the estimate and this exit are used only for a *Newton step*:
  exact (fresh, positive definite) Newton Hessian, no merit rejection
  before it, and the QP's active set (box bounds, slack, NOx rows) unchanged
  from the previous QP. A step that ran into a box bound or off one (or
  changed the active NOx rows), a Gauss-Newton fallback step and a step with
  the lagged Hessian are not Newton steps of one smooth problem, and their
  length says nothing about the error left;
* else the iteration cap gives ``STATUS_MAX_ITER`` (the move is applied but
  reported as not converged).

Globalisation: where the NOx limit binds (upper NOx rows or slack active in the
last QP) the NLP can be non-convex, with a second local minimum at the opposite
SOI/VGT corner of the box. A second run starts there (FQ kept), and the move
with the lower true cost is applied with its own run's status. Status 0 means
a local optimum (the better of the two where the NOx limit binds), not a
certified global one.

``Command.diagnostics`` (per cycle): ``solve_time_ms`` wall time of the whole
``step`` [ms]; ``t_model_ms`` model (kernel) evaluations incl. derivatives;
``t_build_ms`` predictions, sensitivities, merit, Newton terms, QP assembly;
``t_solve_ms`` QP solver calls; ``solver_status`` (see STATUS_DOC);
``slack_ppm`` NOx slack of the applied plan; ``cost`` OCP cost of the applied
move under the last linearisation (= the true NLP cost at convergence);
``iterations`` QPs solved.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from ..base import Command, Measurement
from . import fastpath
from .config import (
    STATUS_HOLD,
    STATUS_MAX_ITER,
    STATUS_MODEL_FAIL,
    STATUS_OK,
    STATUS_PARTIAL,
    MpcConfig,
)
from .problem import ModelEvaluator, QpSolver, daqp_solve

_NS = 1e-6  # ns -> ms
_new = object.__new__


def _to_plain(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return {"__ndarray__": v.tolist()}
    if isinstance(v, tuple):
        return {"__tuple__": [_to_plain(x) for x in v]}
    if isinstance(v, list):
        return [_to_plain(x) for x in v]
    return v


def _from_plain(v: Any) -> Any:
    if isinstance(v, dict) and "__ndarray__" in v:
        return np.array(v["__ndarray__"], dtype=float)
    if isinstance(v, dict) and "__tuple__" in v:
        return tuple(_from_plain(x) for x in v["__tuple__"])
    if isinstance(v, list):
        return [_from_plain(x) for x in v]
    return v


class _Run:
    """Outcome of one SQP run of :meth:`LpvMpc._run` (plain attributes)."""

    __slots__ = ("status", "z", "cost", "plan", "iters", "dh", "nox_active")

    def __init__(self) -> None:
        self.status = STATUS_OK
        self.z: list[float] | None = None  #: [u (3), slack] applied by this run
        self.cost = math.nan
        #: (v, dv/du, x0, u_j, d, du) of the last QP: the data of the predicted plan
        self.plan: tuple[Any, ...] | None = None
        self.iters = 0  #: QPs solved
        self.dh: list[float] | None = None  #: last fresh second-order Hessian term
        self.nox_active = False  #: upper NOx rows or slack active in the last QP


class _Loop:
    """Bookkeeping of one run's iteration (see the module doc, "Convergence test")."""

    __slots__ = ("best_pt", "best_merit", "best_s", "n_back", "soc_done", "base", "dn_prev", "sig_prev",
                 "lam_rows")

    def __init__(self) -> None:
        self.best_pt: list[float] | None = None  #: best accepted iterate (lowest true cost)
        self.best_merit = math.inf  #: its true cost
        self.best_s = 0.0  #: its slack
        self.n_back = 0  #: merit rejections so far
        self.soc_done = False  #: a second-order correction was tried since the last accepted iterate
        self.base: tuple[Any, ...] | None = None  #: QP data of the last solved QP (for the correction)
        self.dn_prev = 0.0  #: normalised size of the previous QP step, 0 when it was no plain Newton step
        self.sig_prev: int | None = None  #: active set of the previous QP of this run
        self.lam_rows: list[float] | None = None  #: NOx-row multipliers of the last QP


class LpvMpc:
    """LPV-MPC core with ``step(Measurement) -> Command`` (fast method; see module doc)."""

    def __init__(self, model: Any, config: MpcConfig | None = None, qp_solver: QpSolver | None = None) -> None:
        self.cfg = config or MpcConfig()
        #: the model as given; for a speed-scheduled model (``model.exogenous == ("speed_rpm",)``)
        #: the evaluator's kernel is its exact slice at the measured speed, the speed clamped to the
        #: model's training range, re-scaled when the speed changes (``RbfKernel.scaled``)
        self.full_model = model
        self._speed_range: tuple[float, float] | None = None
        self._speed = math.nan
        if tuple(getattr(model, "exogenous", ())):
            lo, hi = model.exogenous_range()
            self._speed_range = (float(lo[0]), float(hi[0]))
            self._speed = min(max(1500.0, self._speed_range[0]), self._speed_range[1])
            self._u_kernel = model.u_kernel()
            model = model.at_speed(self._speed)
        self._model = model
        self.evaluator = ModelEvaluator(model)
        c = self.cfg
        self._sqp = fastpath.ScalarQp(c.w_torque, c.w_nox, c.w_fuel, c.w_du, c.w_slack_quadratic, c.w_slack_linear,
                                      c.nox_min_ppm, c.nox_max_ppm, c.u_min, c.u_max, c.horizon,
                                      tuple(bool(b) for b in self.evaluator.sched_mask))
        self.qp_solver: QpSolver = qp_solver or daqp_solve
        self._umin = np.array(self.cfg.u_min, dtype=float)
        self._umax = np.array(self.cfg.u_max, dtype=float)
        span = self._umax - self._umin
        # convergence is tested on the inputs that move the scheduling p only: for fixed p the
        # prediction is affine in u, so the QP is exact along the other inputs
        self._tol_sched_l = np.where(self.evaluator.sched_mask, self.cfg.tol_u_frac * span, np.inf).tolist()
        self._span_l = span.tolist()
        # inputs that do not move p never limit convergence (infinite span in the step norm)
        self._span_sched_l = np.where(self.evaluator.sched_mask, span, np.inf).tolist()
        self._umin_l = self._umin.tolist()
        self._umax_l = self._umax.tolist()
        # (state, clamp) of the states with a bias estimate
        self._bias_rows = [(r, float(lim)) for r, (on, lim) in enumerate(zip(self.cfg.bias_states, self.cfg.bias_limit,
                                                                              strict=True)) if on]
        self._bias_on = bool(self._bias_rows)
        tol_box = 1e-6 * (1.0 + span)
        self._lo_tol = [float(t) for t in self._umin - tol_box]
        self._hi_tol = [float(t) for t in self._umax + tol_box]
        self._qp_tol = self.cfg.qp_primal_tol
        self._method = "linear" if self.is_linear else self.cfg.scheduling_method
        self._is_newton = self._method == "newton"
        #: second start from the opposite SOI/VGT corner when the NOx limit binds (SQP methods)
        self._globalise_on = self._method in ("newton", "gauss_newton")
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the initial state: u_prev = u_init (default mid-range), no bias, no history."""
        u0 = self.cfg.u_init if self.cfg.u_init is not None else self.cfg.u_mid
        self.u_prev = np.clip(np.array(u0, dtype=float), self._umin, self._umax)
        self.d = np.zeros(3)
        self._x_last: list[float] | None = None
        self._plan_raw: tuple[Any, ...] | None = None
        self._c_newton: float | None = None  # Newton contraction estimate (see step)
        self._dh_lag: list[float] | None = None  # last second-order Hessian term (see step)

    #: The attributes that make up the controller's internal state between cycles.
    _STATE = ("u_prev", "d", "_x_last", "_plan_raw", "_c_newton", "_dh_lag")

    def get_state(self) -> dict[str, Any]:
        """JSON-serialisable copy of the internal state (for FMU state get/set)."""
        return {k: _to_plain(getattr(self, k)) for k in self._STATE}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`get_state` returned."""
        for k in self._STATE:
            setattr(self, k, _from_plain(state[k]))

    @property
    def is_linear(self) -> bool:
        """True when the model has constant matrices (linear MPC)."""
        return self.evaluator.linear

    # ------------------------------------------------------------------ helpers
    def _update_bias(self, x0: list[float], vl: list[float], ul: list[float]) -> None:
        """d <- d + gain (e - d), e = x(k) - f(x(k-1), u(k-1)) on the enabled states (scalar code);
        ``vl`` the model at u(k-1) = ``ul``."""
        xl = self._x_last
        if xl is None or not self._bias_on:
            return
        gain = self.cfg.bias_gain
        dn = [0.0, 0.0, 0.0]
        dl = self.d.tolist()
        xl0, xl1, xl2 = xl
        ul0, ul1, ul2 = ul
        for r, lim in self._bias_rows:
            pred = (vl[3 * r] * xl0 + vl[3 * r + 1] * xl1 + vl[3 * r + 2] * xl2
                    + vl[9 + 3 * r] * ul0 + vl[10 + 3 * r] * ul1 + vl[11 + 3 * r] * ul2 + vl[18 + r])
            e = x0[r] - pred
            if not math.isfinite(e):
                return
            v = dl[r] + gain * (e - dl[r])
            dn[r] = -lim if v < -lim else (lim if v > lim else v)
        self.d = np.array(dn)

    def _solve_qp(self, qp: Any) -> tuple[list[float] | None, float, list[float] | None]:
        """Run the QP solver: (z clipped to the box, objective, multipliers as a list or None); z None
        when it raised, failed or returned garbage."""
        try:
            z, fval, flag, lam = self.qp_solver(qp, self._qp_tol)
            zl = z.tolist() if type(z) is np.ndarray and z.ndim == 1 else np.asarray(z, dtype=float).reshape(-1).tolist()
            fval = float(fval)
        except Exception:  # noqa: BLE001 - any solver failure -> fallback
            return None, math.nan, None
        if flag not in (1, 2) or len(zl) != 4 or not math.isfinite(fval):
            return None, math.nan, None
        z0, z1, z2, z3 = zl
        lo, hi = self._lo_tol, self._hi_tol
        if not (lo[0] <= z0 <= hi[0] and lo[1] <= z1 <= hi[1] and lo[2] <= z2 <= hi[2]):
            return None, math.nan, None  # outside the box or NaN
        if not (-1e-6 <= z3 < math.inf):
            return None, math.nan, None
        lo, hi = self._umin_l, self._umax_l
        zl = [lo[0] if z0 < lo[0] else (hi[0] if z0 > hi[0] else z0),
              lo[1] if z1 < lo[1] else (hi[1] if z1 > hi[1] else z1),
              lo[2] if z2 < lo[2] else (hi[2] if z2 > hi[2] else z2),
              z3 if z3 > 0.0 else 0.0]
        lam_l = None
        if lam is not None:
            try:
                lam_l = (lam.tolist() if type(lam) is np.ndarray else np.asarray(lam, dtype=float).tolist())
            except (TypeError, ValueError):
                lam_l = None
            if lam_l is None or len(lam_l) != qp.bupper.size or not math.isfinite(sum(lam_l)):
                lam_l = None
        return zl, fval, lam_l

    def _second_order_correction(self, base: tuple[Any, ...], xs_t: list[list[float]], ut: list[float]) -> list[float] | None:
        """Re-solve the QP of the base point with NOx rows shifted by c_i = NOx_i(u_t) - NOx_lin_i(u_t).

        Standard SQP second-order correction (Nocedal & Wright, Sec. 18.3) against the Maratos-type
        rejection of a step whose linearised NOx constraints were optimistic. None if it fails.
        """
        h, f3, const, rows, an, lo, hi = base
        # NOx_lin_i(u_t) = an_i + m_i u_t, so shifting by c_i makes the offsets NOx_i(u_t) - m_i u_t
        m = rows[0]  # [m_i, 1] per step
        an2 = [x[2] - (m[4 * i] * ut[0] + m[4 * i + 1] * ut[1] + m[4 * i + 2] * ut[2]) for i, x in enumerate(xs_t[1:])]
        z, _fval, _lam = self._solve_qp(self._sqp.qp(h, f3, const, rows, an2, lo, hi))
        return None if z is None else z[:3]

    # ------------------------------------------------------------------ step
    def step(self, m: Measurement) -> Command:
        """One engine cycle: measurement in, command (in the box, finite) out.

        Raises ``ValueError`` on a non-finite measurement (the FMU shell turns
        it into an FMI error).
        """
        t0 = time.perf_counter_ns()
        tq, pm, nox, tref = float(m.torque_Nm), float(m.p_man_kPa), float(m.nox_ppm), float(m.torque_ref_Nm)
        if not math.isfinite(tq + pm + nox + tref + m.speed_rpm):
            m.check_finite()  # raises, naming the field (a finite sum overflow goes on)
        x0l = [tq, pm, nox]
        upl = self.u_prev.tolist()
        tm = [0, 0, 0]  # model, build, solve [ns]
        if self._speed_range is not None:
            self._reschedule(float(m.speed_rpm), tm)
        # phase 1: the SQP from the previous move; phase 2: a second start where the NOx limit binds
        run = self._run(x0l, tref, upl, upl, True, tm)
        run, iters = self._globalise(run, x0l, tref, upl, tm)
        # phase 3: apply the move (or hold the previous one), diagnostics
        return self._command(run, x0l, iters, t0, tm)

    def _reschedule(self, speed_rpm: float, tm: list[int]) -> None:
        """Slice the speed-scheduled model at the measured speed (clamped to its training range)."""
        lo, hi = self._speed_range  # type: ignore[misc]
        n = lo if speed_rpm < lo else (hi if speed_rpm > hi else speed_rpm)
        if n == self._speed:
            return
        tb = time.perf_counter_ns()
        self._speed = n
        self._model = None
        self.evaluator.kernel = self._u_kernel.scaled(self.full_model.exogenous_factors((n,)))
        tm[0] += time.perf_counter_ns() - tb

    @property
    def model(self) -> Any:
        """The model the controller predicts with: the model given or, for a speed-scheduled one,
        its slice at the last measured speed (clamped to the training range)."""
        if self._model is None:
            self._model = self.full_model.at_speed(self._speed)
        return self._model

    def _globalise(self, run: _Run, x0l: list[float], tref: float, upl: list[float],
                   tm: list[int]) -> tuple[_Run, int]:
        """Where the NOx limit is binding the NLP can be non-convex, with a second local minimum at
        the opposite SOI/VGT corner of the box (retarded injection and a closed VGT cut NOx as well as
        advanced injection and an open VGT do, at different fuel costs): start a second SQP run from
        that corner, FQ kept, and keep whichever move has the lower true cost. Returns the run kept
        and the QP iterations of all runs."""
        iters = run.iters
        if not (self._globalise_on and run.z is not None and run.status <= STATUS_MAX_ITER and run.nox_active):
            return run, iters
        j1 = math.nan
        for start in self._second_starts(run.z, upl):
            run2 = self._run(x0l, tref, upl, start, False, tm)
            iters += run2.iters
            if run2.z is not None and run2.status <= STATUS_MAX_ITER:
                tb = time.perf_counter_ns()
                if math.isnan(j1):
                    j1 = self._true_cost(x0l, run.z, upl, tref)
                j2 = self._true_cost(x0l, run2.z, upl, tref)
                tm[1] += time.perf_counter_ns() - tb
                if j2 < j1 - 1e-9 * (1.0 + abs(j1)):
                    run, j1 = run2, j2
        return run, iters

    def _command(self, run: _Run, x0l: list[float], iters: int, t0: int, tm: list[int]) -> Command:
        """Apply the kept run's move (the previous move, clipped to the box, when it has none),
        update the controller's memory and return the command with its diagnostics."""
        if self._is_newton:
            self._dh_lag = run.dh if run.dh is not None else self._dh_lag
        status = run.status
        z_best = run.z
        if z_best is None:
            ul = np.minimum(np.maximum(self.u_prev, self._umin), self._umax).tolist()
            slack = 0.0
            self._plan_raw = None
        else:
            ul = z_best[:3]
            slack = float(z_best[3])
            self._plan_raw = run.plan
        if not (math.isfinite(ul[0]) and math.isfinite(ul[1]) and math.isfinite(ul[2])):
            ul = list(self.cfg.u_mid)  # cannot happen; belt and braces
            status = max(status, STATUS_HOLD)
        self._x_last = x0l
        self.u_prev = np.array(ul)
        cost = run.cost
        total = time.perf_counter_ns() - t0
        diag = {
            "solve_time_ms": total * _NS,
            "t_model_ms": tm[0] * _NS,
            "t_build_ms": tm[1] * _NS,
            "t_solve_ms": tm[2] * _NS,
            "solver_status": float(status),
            "slack_ppm": slack,
            "cost": float(cost) if math.isfinite(cost) else 0.0,
            "iterations": float(iters),
        }
        # Command.__init__ of a frozen dataclass costs ~1.5 us (object.__setattr__ per field);
        # filling __dict__ of a bare instance gives an equal object (as the imitation core does)
        cmd = _new(Command)
        cmd.__dict__.update(fuel_mg=ul[0], soi_deg_atdc=ul[1], vgt_pct_open=ul[2], diagnostics=diag)
        return cmd

    def _second_starts(self, z: list[float], upl: list[float]) -> list[list[float]]:
        """Starting points of the extra SQP runs when the NOx limit binds at the first run's move z:
        the opposite SOI/VGT corner of the box (each input at the bound farther from z), FQ kept."""
        lo, hi = self._umin_l, self._umax_l
        return [[z[0], lo[1] if z[1] > 0.5 * (lo[1] + hi[1]) else hi[1],
                 lo[2] if z[2] > 0.5 * (lo[2] + hi[2]) else hi[2]]]

    def _true_cost(self, x0l: list[float], z: list[float], upl: list[float], tref: float) -> float:
        """True OCP cost (exact rollout, best slack) of the move z[:3]; inf if the model fails."""
        ul = [z[0], z[1], z[2]]
        try:
            vl, _g, _h = self.evaluator.eval_lists(x0l, ul, False, False)
        except Exception:  # noqa: BLE001 - model failure: this move cannot be scored
            return math.inf
        j = self._sqp.rollout_cost(vl, x0l, ul, self.d.tolist(), upl, tref)
        return j if math.isfinite(j) else math.inf

    def _run(self, x0l: list[float], tref: float, upl: list[float], start: list[float], first: bool,
             tm: list[int]) -> _Run:
        """One SQP (or frozen-scheduling) run from ``start``; ``first``: the cycle's first run (it
        updates the bias estimate and may use the lagged Hessian term).

        Per iterate: evaluate the model at u_j (:meth:`_evaluate`), linearise, reject a step that
        raised the true cost (:meth:`_reject_step`), add the Newton term (:meth:`_newton_qp`),
        solve the QP, then test convergence (:meth:`_converged`)."""
        cfg = self.cfg
        method = self._method
        newton = method == "newton"
        sqp_like = newton or method == "gauss_newton"
        sqp = self._sqp
        run = _Run()
        status = STATUS_OK
        lp = _Loop()
        ujl = list(start)
        dl = self.d.tolist()
        for it in range(cfg.max_iterations):
            # first iterate of a cycle: the last computed second-order term stands in for the fresh one
            # (a settled cycle then needs no second derivatives at all); later iterates compute it
            fresh = newton and (it > 0 or not first or self._dh_lag is None)
            ev = self._evaluate(x0l, ujl, sqp_like, fresh, tm)
            tb = time.perf_counter_ns()
            if ev is None:
                status = STATUS_MODEL_FAIL if run.z is None else STATUS_PARTIAL
                break
            vl, gl, hs = ev
            if first and it == 0:
                self._update_bias(x0l, vl, ujl)
                dl = self.d.tolist()
            # the lagged second-order term goes into this QP; a fresh one is computed below, at u_j
            corr = self._dh_lag if newton and not fresh and gl is not None else None
            want_ds = fresh and hs is not None and gl is not None  # the Newton terms need D_i
            xs, ds, h, f3, const, rows, an, mj, sj, _used = sqp.linearise(vl, gl, x0l, ujl, dl, tref, upl, corr,
                                                                          want_ds)
            if sqp_like:
                u_next = self._reject_step(lp, run, ujl, xs, mj, sj, tb, tm)
                if u_next is not None:
                    ujl = u_next
                    continue
            lo = hi = None
            if gl is not None and cfg.gn_step_frac < 1.0:
                lo = [max(b, u - cfg.gn_step_frac * s) for b, u, s in zip(sqp.lo, ujl, self._span_l, strict=True)]
                hi = [min(b, u + cfg.gn_step_frac * s) for b, u, s in zip(sqp.hi, ujl, self._span_l, strict=True)]
            exact_h = False  # this QP has the exact (fresh, positive definite) Newton Hessian
            if want_ds and ds is not None and hs is not None and gl is not None:
                h, f3, const, exact_h = self._newton_qp(run, lp, vl, gl, hs, xs, ds, ujl, tref, h, f3, const)
            qp = sqp.qp(h, f3, const, rows, an, lo, hi)
            lp.base = (h, f3, const, rows, an, lo, hi)
            tc = time.perf_counter_ns()
            tm[1] += tc - tb
            z, fval, lam = self._solve_qp(qp)
            tm[2] += time.perf_counter_ns() - tc
            run.iters += 1
            if z is None:
                status = STATUS_HOLD if run.z is None else STATUS_PARTIAL
                break
            run.z, run.cost = z, fval
            du = [z[0] - ujl[0], z[1] - ujl[1], z[2] - ujl[2]]
            run.plan = (vl, gl, x0l, ujl, dl, du)  # predicted_plan recomputes D_i from these
            lp.lam_rows = None if lam is None else lam[4:]
            if method == "linear" or self._converged(lp, du, lam, exact_h, newton):
                break
            ujl = [u + cfg.frozen_relaxation * s for u, s in zip(ujl, du, strict=True)] if method == "frozen" else z[:3]
        else:
            status = STATUS_MAX_ITER
        run.status = status
        if run.z is not None and lp.lam_rows is not None:
            # daqp: > 0 upper bound active
            run.nox_active = run.z[3] > 1e-9 or max(lp.lam_rows[cfg.horizon:]) > 0.0
        return run

    def _evaluate(self, x0l: list[float], ujl: list[float], grad: bool, fresh: bool, tm: list[int]
                  ) -> tuple[list[float], list[float] | None, Any] | None:
        """The model (and its derivatives) at u_j; None when it raised or is not finite."""
        ta = time.perf_counter_ns()
        out = None
        try:
            vl, gl, hs = self.evaluator.eval_lists(x0l, ujl, grad, fresh)
            if math.isfinite(sum(vl)) and (gl is None or math.isfinite(sum(gl))):
                out = (vl, gl, hs)
        except Exception:  # noqa: BLE001 - model failure -> fallback
            out = None
        tm[0] += time.perf_counter_ns() - ta
        return out

    def _reject_step(self, lp: _Loop, run: _Run, ujl: list[float], xs: list[list[float]], mj: float, sj: float,
                     tb: int, tm: list[int]) -> list[float] | None:
        """Globalisation of the SQP: xs is the exact rollout at u_j, so its merit (the true cost) is
        free here. A step that raised it gets one second-order correction (the QP at the last accepted
        point re-solved with its NOx rows shifted by the linearisation error seen at the trial point),
        then is halved back towards the best point (at most 4 times a run). Returns the next trial
        point, or None when u_j is accepted (then it becomes the best point)."""
        if lp.best_pt is not None and mj > lp.best_merit + 1e-10 * (1.0 + abs(lp.best_merit)) and lp.n_back < 4:
            lp.n_back += 1
            run.z = lp.best_pt + [lp.best_s]  # if the cap ends the loop here, apply the best point
            run.cost = lp.best_merit
            lp.dn_prev = 0.0  # the next step does not follow a Newton step: no contraction estimate
            lp.sig_prev = None  # nor a predicted-error exit
            u_soc = None
            if not lp.soc_done and lp.base is not None:
                lp.soc_done = True
                tc = time.perf_counter_ns()
                tm[1] += tc - tb
                u_soc = self._second_order_correction(lp.base, xs, ujl)
                tb = time.perf_counter_ns()
                tm[2] += tb - tc
                run.iters += 1
            if u_soc is None:
                u_soc = [b + 0.5 * (u - b) for b, u in zip(lp.best_pt, ujl, strict=True)]
            tm[1] += time.perf_counter_ns() - tb
            return u_soc
        lp.best_pt, lp.best_merit, lp.best_s = ujl, mj, sj
        lp.soc_done = False
        return None

    def _newton_qp(self, run: _Run, lp: _Loop, vl: list[float], gl: list[float], hs: Any, xs: list[list[float]],
                   ds: list[list[float]], ujl: list[float], tref: float, h: list[float], f3: list[float],
                   const: float) -> tuple[list[float], list[float], float, bool]:
        """The QP (h, f3, const) with the fresh second-order term of the Lagrangian Hessian at u_j added
        (when finite and H + term is positive definite; else the Gauss-Newton QP comes back), and
        whether it was added. The term is kept in ``run.dh`` for the next cycle's first iterate."""
        sqp = self._sqp
        mu = fastpath.mu_weights(xs, tref, sqp.wt2, sqp.wn2, lp.lam_rows, self.cfg.horizon)
        om, t = fastpath.newton_terms(vl, gl, xs, ds, ujl, mu)
        hk = hs(om)
        dh = [hk[3 * k + q] + t[3 * k + q] + t[3 * q + k] for k in range(3) for q in range(3)]
        if not math.isfinite(sum(dh)):
            return h, f3, const, False  # keep the Gauss-Newton Hessian this iteration
        run.dh = dh
        return fastpath.add_hessian_term(h, f3, const, dh, ujl)

    def _converged(self, lp: _Loop, du: list[float], lam: list[float] | None, exact_h: bool, newton: bool) -> bool:
        """Convergence test after the QP at u_j returned the step du (see the module doc)."""
        tl = self._tol_sched_l
        if abs(du[0]) <= tl[0] and abs(du[1]) <= tl[1] and abs(du[2]) <= tl[2]:
            return True  # the QP at u_j returned u_j: its KKT conditions are the NLP's
        sig = None
        if lam is not None:
            # the QP's active set (box bounds, slack, NOx rows) as a bit mask
            sig = 0
            for i, v in enumerate(lam):
                if v != 0.0:
                    sig |= (2 if v > 0.0 else 1) << (2 * i)
        done = False
        if newton:
            # quadratic convergence: after a Newton step of (normalised) size dn the error left is
            # ~ C dn^2. C is estimated from successive steps (carried across cycles), and both the
            # estimate and the early exit need the QP's active set unchanged from the previous QP:
            # a step that ran into a bound (or off one, or changed the NOx rows) is no Newton step
            # of one smooth problem, and its length says nothing about the error left
            sp = self._span_sched_l
            dn = max(abs(du[0]) / sp[0], abs(du[1]) / sp[1], abs(du[2]) / sp[2])
            same = exact_h and sig is not None and sig == lp.sig_prev
            if same and lp.dn_prev > 0.0:
                c_obs = dn / (lp.dn_prev * lp.dn_prev)
                self._c_newton = c_obs if self._c_newton is None else max(c_obs, 0.8 * self._c_newton)
            if same and self._c_newton is not None and self._c_newton * dn * dn <= 0.5 * self.cfg.tol_u_frac:
                done = True
            lp.dn_prev = dn if exact_h else 0.0
        lp.sig_prev = sig
        return done

    def predicted_plan(self) -> np.ndarray | None:
        """Predicted x(k+1..k+Np) (Np, 3) of the last applied move (first-order about the last iterate)."""
        if self._plan_raw is None:
            return None
        vl, gl, x0l, ujl, dl, du = self._plan_raw
        xs, ds = self._sqp.linearise(vl, gl, x0l, ujl, dl, 0.0, ujl)[:2]
        x = np.array(xs[1:])
        d = np.array(ds[1:]).reshape(-1, 3, 3)
        return x + d @ np.array(du)


class LinearMpc(LpvMpc):
    """Linear MPC: the same OCP with a constant-matrix (ARX) model, one QP per cycle.

    The model must report an empty scheduling vector (``scheduling`` returns
    size 0); its matrices are evaluated once at construction.
    """

    def __init__(self, model: Any, config: MpcConfig | None = None, qp_solver: QpSolver | None = None) -> None:
        super().__init__(model, config, qp_solver)
        if not self.is_linear:
            raise ValueError("LinearMpc needs a model with constant matrices (empty scheduling vector)")
        v = self.evaluator.vec(np.zeros(3), np.array(self.cfg.u_mid))
        if not np.all(np.isfinite(v)):
            raise ValueError("linear model matrices are not finite")
        self._v_const = v
        self.evaluator.vec = lambda x0, u: self._v_const  # type: ignore[method-assign]
        vl = v.tolist()
        self.evaluator.eval_lists = lambda x0, u, grad, hess: (vl, None, None)  # type: ignore[method-assign]
