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

Success rule (status 0 means a verified first-order optimum, never a short step):

* every iterate u_j is evaluated (model and exact rollout) before anything is
  decided, so its true cost J(u_j) and gradient are known; the QP about u_j has
  that gradient and the true NOx rows at u_j;
* u_j is accepted as the solution when its KKT residual
  (:meth:`LpvMpc._kkt_residual`, with the multipliers of the QP that led to it)
  is at most ``config.KKT_TOL * (1 + |J(u_j)|)``: status 0, u_j applied;
* else the QP at u_j is solved and its solution is the next iterate; when
  ``max_iterations`` QPs are spent first, the evaluated iterate with the lowest
  true cost is applied with status 1;
* the frozen-scheduling iteration has no NLP gradient: it stops at its fixed
  point (the QP step below ``tol_u_frac`` of the span) with status 5.

The applied move is always an evaluated iterate: the ``cost`` diagnostic is its
true cost, and a settled cycle whose previous move is still optimal needs no QP.

Second start (globalisation): where the move of the first run ends on a bound
of the input box, or with a NOx limit (upper or lower) or the slack active, the
NLP can have another local minimum. One more run starts from
:meth:`LpvMpc._second_starts` (NOx active: the opposite SOI/VGT corner, FQ kept,
and that corner with the inputs on a bound flipped too; bounds only: the inputs
on a bound moved ``SECOND_START_INWARD`` of their span into the box, a run that
stops when its first QP steps back onto the same bounds), and the move with the
lower true cost is applied with its own run's status. The inward start runs only where the
first run's own Newton model says the segment to it can dip below the move's cost
(:meth:`LpvMpc._inward_may_gain`; skipped, it costs nothing). Status 0 means a verified
local optimum (the best of the runs), not a certified global one.

``Command.diagnostics`` (per cycle): ``solve_time_ms`` wall time of the whole
``step`` [ms]; ``t_model_ms`` model (kernel) evaluations incl. derivatives;
``t_build_ms`` predictions, sensitivities, merit, Newton terms, QP assembly;
``t_solve_ms`` QP solver calls; ``solver_status`` (see STATUS_DOC);
``slack_ppm`` NOx slack of the applied plan; ``cost`` true OCP cost of the
applied move (exact rollout of the model, best slack); ``iterations`` QPs solved.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from ..base import Command, Measurement
from . import fastpath
from .config import (
    KKT_TOL,
    STATUS_FIXED_POINT,
    STATUS_HOLD,
    STATUS_MAX_ITER,
    STATUS_MODEL_FAIL,
    STATUS_OK,
    STATUS_PARTIAL,
    MpcConfig,
)
from .problem import ModelEvaluator, QpSolver, daqp_solve

_NS = 1e-6  # ns -> ms
#: Second start where the move ends on a box bound with no NOx limit active: each input on a bound
#: moved this fraction of its span into the box [-]. Chosen: 0.1 (point C of ``tests/test_mpc_success.py``:
#: the cheaper minimum lies 1 CAD inside the SOI bound; starts 4-23 % of the span inside reach it).
SECOND_START_INWARD = 0.1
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

    __slots__ = ("status", "z", "cost", "plan", "iters", "dh", "nox_active", "box_active", "lin")

    def __init__(self) -> None:
        self.status = STATUS_OK
        self.z: list[float] | None = None  #: [u (3), slack] applied by this run (an evaluated iterate)
        self.cost = math.nan  #: true OCP cost of that move (exact rollout, best slack)
        #: (v, dv/du, x0, u, d, du = 0) at the applied move: the data of its predicted plan
        self.plan: tuple[Any, ...] | None = None
        self.iters = 0  #: QPs solved
        self.dh: list[float] | None = None  #: last fresh second-order Hessian term
        self.nox_active = False  #: a NOx limit (upper or lower) or the slack active at the applied move
        self.box_active: tuple[int, ...] = ()  #: -1 / +1 per input: on its lower / upper bound, else 0
        #: (H, f, corr) of the QP expansion at the applied move (corr: the second-order term H holds, or None)
        self.lin: tuple[list[float], list[float], list[float] | None] | None = None


class _Loop:
    """Bookkeeping of one run's iteration."""

    __slots__ = ("best_pt", "best_merit", "best_s", "best_plan", "best_lin", "n_back", "soc_done", "base",
                 "lam_rows", "fixed", "at_best")

    def __init__(self) -> None:
        self.best_pt: list[float] | None = None  #: best accepted iterate (lowest true cost)
        self.best_merit = math.inf  #: its true cost
        self.best_s = 0.0  #: its slack
        self.best_plan: tuple[Any, ...] | None = None  #: its predicted-plan data
        self.best_lin: tuple[Any, ...] | None = None  #: its QP expansion (see ``_Run.lin``)
        self.n_back = 0  #: merit rejections so far
        self.soc_done = False  #: a second-order correction was tried since the last accepted iterate
        self.base: tuple[Any, ...] | None = None  #: QP data of the last solved QP (for the correction)
        self.lam_rows: list[float] | None = None  #: NOx-row multipliers of the last QP
        self.fixed = False  #: frozen scheduling: the last QP returned its own expansion point
        #: the current iterate is the best point (False after a costlier step taken once the rejections
        #: are spent: the SQP goes on from it, the best point stays the cheapest evaluated iterate)
        self.at_best = True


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
        # an input counts as on a bound of the box within tol_u_frac of its span
        self._lo_act = (self._umin + self.cfg.tol_u_frac * span).tolist()
        self._hi_act = (self._umax - self.cfg.tol_u_frac * span).tolist()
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
        self._dh_lag: list[float] | None = None  # last second-order Hessian term (see step)
        self.screened = 0  #: inward second starts skipped by :meth:`_inward_may_gain` since the reset

    #: The attributes that make up the controller's internal state between cycles.
    _STATE = ("u_prev", "d", "_x_last", "_plan_raw", "_dh_lag")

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
            zl = (z.tolist() if type(z) is np.ndarray and z.ndim == 1
                  else np.asarray(z, dtype=float).reshape(-1).tolist())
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

    def _second_order_correction(self, base: tuple[Any, ...], xs_t: list[list[float]],
                                 ut: list[float]) -> list[float] | None:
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
        self.evaluator.keep_only(upl)  # the model at the last move, evaluated in the last cycle, is kept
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
        """Second start where the first run's move ends on a bound of the input box or with a NOx
        limit (or the slack) active: there the NLP can have another local minimum (on the other side
        of the bound, or at the opposite SOI/VGT corner: retarded injection and a closed VGT cut NOx as
        well as advanced injection and an open VGT do, at different fuel costs). One more SQP run from
        :meth:`_second_starts`; the move with the lower true cost is kept, with its own run's status.
        Returns the run kept and the QP iterations of all runs."""
        iters = run.iters
        if not (self._globalise_on and run.z is not None and run.status <= STATUS_MAX_ITER
                and (run.nox_active or any(run.box_active))):
            return run, iters
        screen = None if run.nox_active else run.box_active
        for start in self._second_starts(run):
            if screen is not None and not self._inward_may_gain(run, start):
                self.screened += 1
                continue
            run2 = self._run(x0l, tref, upl, start, False, tm, screen)
            iters += run2.iters
            if run2.z is not None and run2.status <= STATUS_PARTIAL and \
                    run2.cost < run.cost - 1e-9 * (1.0 + abs(run.cost)):
                run = run2
        return run, iters

    def _inward_may_gain(self, run: _Run, start: list[float]) -> bool:
        """Screen of the inward start (inputs on a bound only): False where the first run's own Newton
        model says the segment from its move z to the start rises all the way.

        The model is the first run's expansion at z (its true gradient g there) with the exact Hessian
        H_GN + Delta (Delta the run's last fresh second-order term, else the lagged one of the last cycle;
        H_GN the Gauss-Newton part: the QP's H less the term it holds). Along z + t (start - z), t in [0, 1],
        it predicts J(z) + a t + b t^2, a = g'(start - z), b = (start - z)'(H_GN + Delta)(start - z) / 2:
        no point of the segment below J(z) when a > 0 and a + b > 0 (the bound's multipliers push onto
        the bound and no negative curvature turns the cost down before the start). A cheaper basin just
        inside the bound, the inward start's reason, shows in that model as a + b <= 0. True (run it)
        where the model is missing (no second-order term yet) or not finite."""
        dh = run.dh if run.dh is not None else self._dh_lag
        lin, u = run.lin, run.z
        if dh is None or lin is None or u is None:
            return True
        h, f3, c = lin
        u0, u1, u2 = u[0], u[1], u[2]
        v0, v1, v2 = start[0] - u0, start[1] - u1, start[2] - u2
        # the true gradient at u (H u + f holds whether or not H holds the term c)
        a = ((h[0] * u0 + h[1] * u1 + h[2] * u2 + f3[0]) * v0 + (h[3] * u0 + h[4] * u1 + h[5] * u2 + f3[1]) * v1
             + (h[6] * u0 + h[7] * u1 + h[8] * u2 + f3[2]) * v2)
        if c is not None:  # the Gauss-Newton part
            h = [h[0] - c[0], h[1] - c[1], h[2] - c[2], h[3] - c[3], h[4] - c[4], h[5] - c[5], h[6] - c[6],
                 h[7] - c[7], h[8] - c[8]]
        b = (((h[0] + dh[0]) * v0 + (h[1] + dh[1]) * v1 + (h[2] + dh[2]) * v2) * v0
             + ((h[3] + dh[3]) * v0 + (h[4] + dh[4]) * v1 + (h[5] + dh[5]) * v2) * v1
             + ((h[6] + dh[6]) * v0 + (h[7] + dh[7]) * v1 + (h[8] + dh[8]) * v2) * v2)
        b *= 0.5
        return not (a > 0.0 and a + b > 0.0)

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

    def _second_starts(self, run: _Run) -> list[list[float]]:
        """Starts of the further SQP runs, from the first run's move z.

        * A NOx limit or the slack active: SOI and VGT at the opposite corner of the box (each at the
          bound farther from z: the other way of cutting NOx), FQ kept; and, where an input ends on a
          bound of the box, that corner with each such input also moved to its opposite bound.
        * Else (inputs on a bound only): each such input moved ``SECOND_START_INWARD`` of its span into
          the box, the rest kept: a local minimum on a bound can hide a cheaper one just inside it,
          behind a ridge in the cost that the SQP from the other side does not cross."""
        lo, hi, sp = self._umin_l, self._umax_l, self._span_l
        z = run.z
        assert z is not None
        act = run.box_active
        if not run.nox_active:
            f = SECOND_START_INWARD
            return [[z[k] - act[k] * f * sp[k] for k in range(3)]]
        corner = [z[0]] + [lo[k] if z[k] > 0.5 * (lo[k] + hi[k]) else hi[k] for k in (1, 2)]
        flipped = [lo[k] if act[k] > 0 else (hi[k] if act[k] < 0 else corner[k]) for k in range(3)]
        return [corner] if flipped == corner else [corner, flipped]

    def _run(self, x0l: list[float], tref: float, upl: list[float], start: list[float], first: bool,
             tm: list[int], screen: tuple[int, ...] | None = None) -> _Run:
        """One SQP (or frozen-scheduling) run from ``start``; ``first``: the cycle's first run (it
        updates the bias estimate and may use the lagged Hessian term).

        Per iterate u_j: evaluate the model (:meth:`_evaluate`) and linearise about u_j (exact true
        cost and gradient there); reject a step that raised the true cost (:meth:`_reject_step`);
        stop where u_j is verified first-order optimal (:meth:`_kkt_residual`, status 0) or where the
        QP cap is reached (status 1: the best evaluated iterate applied); else add the Newton term
        (:meth:`_newton_qp`), solve the QP, and its solution is the next iterate. The applied move is
        always an evaluated iterate, so its true cost is known."""
        cfg = self.cfg
        method = self._method
        newton = method == "newton"
        sqp_like = newton or method == "gauss_newton"
        sqp = self._sqp
        run = _Run()
        status = STATUS_MAX_ITER
        lp = _Loop()
        ujl = list(start)
        dl = self.d.tolist()
        cap = cfg.max_iterations
        tol = KKT_TOL
        it = 0
        while True:
            # first iterate of a cycle: the last computed second-order term stands in for the fresh one
            # (a settled cycle then needs no second derivatives at all); later iterates compute it
            # (and a screened second start's first QP, which only says where the descent leads)
            fresh = newton and (it > 0 or not first or self._dh_lag is None) and screen is None
            it += 1
            ev = self._evaluate(x0l, ujl, sqp_like, fresh, tm)
            tb = time.perf_counter_ns()
            if ev is None:
                status = STATUS_MODEL_FAIL if lp.best_pt is None else STATUS_PARTIAL
                break
            vl, gl, hs = ev
            if first and it == 1:
                self._update_bias(x0l, vl, ujl)
                dl = self.d.tolist()
            # the lagged second-order term goes into this QP; a fresh one is computed below, at u_j
            corr = self._dh_lag if newton and not fresh and gl is not None else None
            want_ds = fresh and hs is not None and gl is not None  # the Newton terms need D_i
            xs, ds, h, f3, const, rows, an, mj, sj, used = sqp.linearise(vl, gl, x0l, ujl, dl, tref, upl, corr,
                                                                         want_ds)
            if sqp_like:
                u_next = self._reject_step(lp, run, ujl, xs, mj, sj, tb, tm)
                if u_next is not None:
                    if run.iters >= cap:
                        break
                    ujl = u_next
                    continue
            else:  # frozen scheduling and the linear MPC: every iterate is taken
                lp.best_pt, lp.best_merit, lp.best_s = ujl, mj, sj
            if lp.at_best:
                lp.best_plan = (vl, gl, x0l, ujl, dl, [0.0, 0.0, 0.0])
                lp.best_lin = (h, f3, corr if used else None)
            if method == "frozen":
                if lp.fixed:
                    status = STATUS_FIXED_POINT
                    break
            else:
                if self._kkt_residual(ujl, sj, h, f3, rows, xs, lp.lam_rows) <= tol * (1.0 + abs(mj)):
                    # verified here; where an earlier iterate was cheaper, that one is applied, unverified
                    status = STATUS_OK if lp.at_best else STATUS_MAX_ITER
                    break
            if run.iters >= cap:
                break
            lo = hi = None
            if gl is not None and cfg.gn_step_frac < 1.0:
                lo = [max(b, u - cfg.gn_step_frac * s) for b, u, s in zip(sqp.lo, ujl, self._span_l, strict=True)]
                hi = [min(b, u + cfg.gn_step_frac * s) for b, u, s in zip(sqp.hi, ujl, self._span_l, strict=True)]
            if want_ds and ds is not None and hs is not None and gl is not None:
                h, f3, const, _exact = self._newton_qp(run, lp, vl, gl, hs, xs, ds, ujl, tref, h, f3, const)
            qp = sqp.qp(h, f3, const, rows, an, lo, hi)
            lp.base = (h, f3, const, rows, an, lo, hi)
            tc = time.perf_counter_ns()
            tm[1] += tc - tb
            z, _fval, lam = self._solve_qp(qp)
            tm[2] += time.perf_counter_ns() - tc
            run.iters += 1
            if z is None:
                status = STATUS_HOLD if run.iters == 1 else STATUS_PARTIAL
                break
            lp.lam_rows = None if lam is None else lam[4:]
            if screen is not None:
                # a start moved inward from the first run's bounds: its first QP step back onto all of
                # them means the QP model there descends into the first run's basin; the run ends
                if all(not a or (z[k] >= self._hi_act[k] if a > 0 else z[k] <= self._lo_act[k])
                       for k, a in enumerate(screen)):
                    # its start was evaluated: a candidate like any iterate (unverified: status 1)
                    status = STATUS_MAX_ITER
                    break
                screen = None
            if method == "frozen":
                tl = self._tol_sched_l
                lp.fixed = abs(z[0] - ujl[0]) <= tl[0] and abs(z[1] - ujl[1]) <= tl[1] and abs(z[2] - ujl[2]) <= tl[2]
                ujl = [u + cfg.frozen_relaxation * (v - u) for u, v in zip(ujl, z[:3], strict=True)]
            else:
                ujl = z[:3]
        run.status = status
        if status == STATUS_HOLD or lp.best_pt is None:
            return run  # nothing applied from this run: the previous move is held
        u = lp.best_pt
        run.z, run.cost, run.plan, run.lin = [*u, lp.best_s], lp.best_merit, lp.best_plan, lp.best_lin
        lo, hi = self._lo_act, self._hi_act
        run.box_active = tuple(-1 if u[k] <= lo[k] else (1 if u[k] >= hi[k] else 0) for k in range(3))
        run.nox_active = lp.best_s > 1e-9 or (lp.lam_rows is not None and any(lp.lam_rows))
        return run

    def _kkt_residual(self, u: list[float], s: float, h: list[float], f3: list[float],
                      rows: tuple[list[float], list[float]], xs: list[list[float]], lam_rows: list[float] | None
                      ) -> float:
        """First-order optimality measure of the NLP at (u, s) (s the move's best slack), in cost units.

        The QP about u has the true cost's gradient at u (H u + f: the QP is the first-order expansion
        of the prediction there) and the true NOx rows at u (m_i, NOx_i = xs_i). With the multipliers
        lam of the last QP (any estimate: the measure is a certificate for whatever lam it is given,
        lam = 0 where none) it is the largest of

        * the projected gradient of the Lagrangian on the box, per input times that input's span:
          |u_k - clip(u_k - r_k, lo_k, hi_k)| span_k, r = grad J + sum_i lam_i m_i;
        * the same for the slack on s >= 0, times the NOx range nox_max - nox_min;
        * the complementarity sum_i |lam_i| (distance of NOx row i from its limit at (u, s)).

        Zero exactly at a KKT point of the NLP (all rows are feasible at (u, s) by the choice of s)."""
        sqp = self._sqp
        g0 = h[0] * u[0] + h[1] * u[1] + h[2] * u[2] + f3[0]
        g1 = h[3] * u[0] + h[4] * u[1] + h[5] * u[2] + f3[1]
        g2 = h[6] * u[0] + h[7] * u[1] + h[8] * u[2] + f3[2]
        gs = sqp.hss * s + sqp.ws1
        comp = 0.0
        if lam_rows is not None:
            n = sqp.n
            rlo, rhi = rows  # [m_i, 1] (NOx_i + s >= nox_min), [m_i, -1] (NOx_i - s <= nox_max) per step
            nmin, nmax = sqp.nox_min, sqp.nox_max
            for i in range(n):
                ll = lam_rows[i]  # daqp sign convention: < 0 where a lower limit is active
                lu = lam_rows[n + i]  # > 0 where an upper limit is active
                if ll != 0.0 or lu != 0.0:
                    m = 4 * i
                    lt = ll + lu
                    g0 += lt * rlo[m]
                    g1 += lt * rlo[m + 1]
                    g2 += lt * rlo[m + 2]
                    gs += ll - lu
                    nox = xs[i + 1][2]
                    comp += abs(ll) * (nox + s - nmin) + abs(lu) * (nmax + s - nox)
        lo, hi, sp = self._umin_l, self._umax_l, self._span_l
        r = 0.0
        for k, g in ((0, g0), (1, g1), (2, g2)):
            v = u[k] - g
            v = lo[k] if v < lo[k] else (hi[k] if v > hi[k] else v)
            e = abs(u[k] - v) * sp[k]
            if e > r:
                r = e
        e = abs(s - (s - gs if s - gs > 0.0 else 0.0)) * (sqp.nox_max - sqp.nox_min)
        if e > r:
            r = e
        return r if r > comp else comp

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
        then is halved back towards the best point (at most 4 times a run; after that the step is
        taken, but the best point stays the cheapest iterate evaluated). Returns the next trial
        point, or None when u_j is accepted (then it becomes the best point unless it is costlier)."""
        worse = lp.best_pt is not None and mj > lp.best_merit + 1e-10 * (1.0 + abs(lp.best_merit))
        if worse and lp.n_back < 4:
            lp.n_back += 1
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
        lp.soc_done = False
        lp.at_best = not worse
        if not worse:  # a costlier step, taken once the rejections are spent, never replaces the best point
            lp.best_pt, lp.best_merit, lp.best_s = ujl, mj, sj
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
