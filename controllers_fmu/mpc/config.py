"""MPC configuration: horizon, weights, limits, solver settings (one frozen dataclass).

Source of the defaults: Norouzi et al. (IFAC AAC 2022), Sec. 5, eq. (19)-(21),
Table "Constraint Values" and the weights given with it (w_T_out = 0.009,
w_NOx = 0.0004, w_FQ = 0.06, w_du = 0.1, all on raw physical units as in the
paper). Values marked "chosen" are this project's, with the reason given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from fmu_common.signals import CONSTRAINTS

_BOX = [CONSTRAINTS[k] for k in ("fuel_mg", "soi_deg_atdc", "vgt_pct_open")]

#: Solver status codes written to ``Command.diagnostics["solver_status"]``.
STATUS_OK = 0  #: verified first-order optimum of the NLP (KKT residual below ``KKT_TOL``); that move is applied
STATUS_MAX_ITER = 1  #: optimum not verified (QP cap, or verified only at a costlier point); cheapest iterate applied
STATUS_PARTIAL = 2  #: a later QP of the iteration failed; best evaluated iterate of this cycle applied
STATUS_HOLD = 3  #: no usable solution this cycle (solver raised/failed/garbage); previous move held, clipped
STATUS_MODEL_FAIL = 4  #: model evaluation failed or was non-finite; previous move held, clipped
#: frozen scheduling only: its fixed point reached (the QP at p(u) returns u), which is not an NLP optimum
STATUS_FIXED_POINT = 5
#: set by the FMU shell (``fmu_common.fmishell.ControllerShell``), not by the core: the core returned a
#: non-finite command; the previous command is held
STATUS_SHELL_NON_FINITE = 9

#: Tolerance of the first-order optimality test of status 0 [-]: the KKT residual of the NLP at the
#: move (``LpvMpc._kkt_residual``: the projected gradient of the Lagrangian on the input box and the
#: slack's bound, each entry times its input's span or the NOx range, and the complementarity of the NOx
#: rows, all in units of the cost) must be at most ``KKT_TOL * (1 + |J|)``, J the move's true cost.
#: Chosen: 3e-5. On the random probe of ``tests/test_mpc_success.py`` (800 points) 1e-4 let one move stop
#: 1.2e-6 (relative) above the optimum it could still reach; 1e-5 is at the floor where the SQP's steps stop
#: lowering the true cost on some closed-loop cycles (measured on the 100 000 bench_speed cycles: 367 end at
#: the cap with 1e-5, 283 with 3e-5).
KKT_TOL = 3e-5

STATUS_DOC: dict[int, str] = {
    STATUS_OK: "ok: verified first-order optimum: at the applied move the KKT residual of the NLP (projected "
    "gradient of the Lagrangian on the box and the slack bound, times the spans, plus the NOx-row "
    "complementarity; multipliers of the last QP) is <= KKT_TOL (1 + |J|); where the move ends on a box "
    "bound or with a NOx limit or the slack active, the cheaper of two starts",
    STATUS_MAX_ITER: "not verified: the QP cap (max_iterations) reached first, or the optimum verified at a point "
    "costlier than an earlier iterate, or a screened second start ended at its start: the evaluated iterate "
    "with the lowest true cost applied (in the box, finite)",
    STATUS_PARTIAL: "QP or model failure after the first QP: the cheapest evaluated iterate of this cycle applied",
    STATUS_HOLD: "solver failure on the first QP: previous move (last feasible plan) held, clipped to the box",
    STATUS_MODEL_FAIL: "model evaluation failed or non-finite: previous move held, clipped to the box",
    STATUS_FIXED_POINT: "frozen scheduling: its fixed point reached (the QP for p(u) returns u; not an NLP "
    "optimum, whose first-order conditions include dA/du, dB/du, dc/du)",
    STATUS_SHELL_NON_FINITE: "set by the FMU shell: the core returned a non-finite command; previous command held",
}


#: The paper's torque weight (Sec. 5), this project's default too.
PAPER_W_TORQUE = 0.009
#: The paper's fuel weight (Sec. 5); see :class:`MpcConfig` for why it is not the default.
PAPER_W_FUEL = 0.06


@dataclass(frozen=True)
class MpcConfig:
    """Settings of the LPV/linear MPC of paper eq. (19)-(21).

    The optimal control problem solved every engine cycle k, with one move
    u = u(k|k) held over the whole horizon (control horizon Nc = 1) and one
    slack s >= 0:

        min_{u, s}  sum_{i=1..Np} [ w_torque (T(k+i) - T_ref)^2 + w_nox NOx(k+i)^2 ]
                    + Np * w_fuel * FQ^2 + sum_j w_du[j] (u_j - u_prev_j)^2
                    + w_slack_quadratic * s^2 + w_slack_linear * s
        s.t.        x(k) = measured [torque_Nm, p_man_kPa, nox_ppm]
                    x(k+i+1) = A(p) x(k+i) + B(p) u + c(p) (+ d, optional bias estimate)
                    nox_min - s <= NOx(k+i) <= nox_max + s,   i = 1..Np
                    u_min <= u <= u_max,  s >= 0

    Which predicted steps enter the cost: the paper sums i = 0..Np-1 of
    x(k+i); x(k) is measured and cannot be changed by the decision, so this
    project uses the Np predicted states i = 1..Np that follow the move (the
    same steps the paper's state constraints cover, k in [0, Np]). The
    input terms are counted per step of the horizon as in eq. (19): FQ is
    held, so its term appears Np times; the move penalty appears once
    (u(k+i|k) - u(k+i-1|k) = 0 for i >= 1 when Nc = 1). The slack enters once.

    Note on the paper's weights in raw units: at steady state the fuel term
    trades torque for fuel, T_ref - T ~= (w_fuel / (w_torque * g)) FQ with g the
    steady torque gain per mg (~5.3 N*m/mg): with 0.06 / 0.009 that is about
    1.2 N*m per mg of fuel, i.e. a 40-50 % torque shortfall on the synthetic
    model (measured: -39 % to -48 % for 100-300 N*m references), which no
    disturbance estimator removes (it is the optimum, not a model error).
    w_torque = 1.0 with the other paper weights gives -0.6 %; 0.1 gives -6 %.
    The paper reports tracking within 5 % with its weights, so they cannot
    have acted on raw units as written here (its MATLAB scaling is not
    stated). This project changes ONE weight: w_fuel is lowered 111-fold to
    0.00054, which sets w_fuel / w_torque to 0.06 (steady torque shortfall
    ~0.2 %), and keeps w_torque, w_nox, w_du and their ratios as the paper's.
    Measured in closed loop with the plant (``python -m cosim compare``):
    the MPCs then behave as the paper describes them, retarding SOI towards
    its upper bound to cut NOx at a fuel cost, with no NOx-limit violation.
    The alternative single change, raising w_torque to 1.0 with the paper's
    w_fuel, makes the fuel term dominate NOx (MPC within a few % of the
    benchmark in NOx and fuel) and, with the move penalty then 100x weaker
    relative to tracking, chatters on the NOx limit at 1200 rpm
    (47 of 1200 cycles over 500 ppm). ``PAPER_W_FUEL`` keeps the paper's value.
    """

    #: Prediction horizon Np [engine cycles]. Source: paper Sec. 5 (five steps, NOx dynamics).
    horizon: int = 5
    #: Torque tracking weight w_T_out [1/(N*m)^2], per predicted step. Source: paper.
    w_torque: float = 0.009
    #: NOx minimisation weight w_NOx [1/ppm^2], per predicted step. Source: paper.
    w_nox: float = 0.0004
    #: Fuel minimisation weight w_FQ [1/(mg)^2], per step of the horizon (Np times). Chosen: 0.00054
    #: (paper: 0.06, which in raw units leaves a 25-50 % torque shortfall; see the class docstring).
    w_fuel: float = 0.00054
    #: Move penalty w_du per input (fuel_mg, soi_deg_atdc, vgt_pct_open) [1/unit^2],
    #: on u(k) - u(k-1) in raw units. Source: paper (0.1 for all three).
    w_du: tuple[float, float, float] = (0.1, 0.1, 0.1)
    #: Quadratic slack weight w_s [1/ppm^2]. Chosen: with the L1 term below it makes the
    #: NOx limit nearly hard (paper: "constraint softening value 0.1 indicates hard constraints").
    w_slack_quadratic: float = 1.0
    #: Linear (L1) slack weight [1/ppm]. Chosen: larger than the NOx constraint's multiplier in
    #: normal operation, so the soft constraint is exact (s = 0 whenever the hard problem is feasible).
    w_slack_linear: float = 100.0
    #: NOx lower/upper limits [ppm], softened by the slack. Source: paper Table "Constraint Values"
    #: (``fmu_common.signals.CONSTRAINTS``).
    nox_min_ppm: float = CONSTRAINTS["nox_ppm"][0]
    nox_max_ppm: float = CONSTRAINTS["nox_ppm"][1]
    #: Input box [fuel_mg, soi_deg_atdc, vgt_pct_open], hard. Source: paper Table "Constraint Values".
    u_min: tuple[float, float, float] = tuple(lo for lo, _ in _BOX)  # type: ignore[assignment]
    u_max: tuple[float, float, float] = tuple(hi for _, hi in _BOX)  # type: ignore[assignment]
    #: Initial previous move u(-1) [fuel_mg, soi_deg_atdc, vgt_pct_open]; None = mid-range of the box.
    u_init: tuple[float, float, float] | None = None
    #: Scheduling method of the LPV-MPC (how p, a function of the decision, is handled):
    #: "frozen": p from the previous iterate, exact QP for those matrices, repeat (relaxed by
    #: ``frozen_relaxation``) until the move stops changing: a fixed point, NOT the NLP optimum
    #: (the sensitivity of A, B, c to u is ignored);
    #: "gauss_newton": SQP on the prediction linearised in u including dA/du, dB/du, dc/du through p;
    #: converges to the NLP's KKT point, linearly (the GN Hessian misses the NOx curvature);
    #: "newton": as gauss_newton plus the exact second-order term of the Lagrangian Hessian (analytic
    #: for a kernel-form model; GN Hessian used when that term makes it indefinite): quadratic convergence.
    #: Both SQP variants check the true cost (exact-penalty merit) of every iterate and reject a step
    #: that raised it (one second-order correction, then halving), and report status 0 only where the
    #: KKT residual of the NLP is below ``KKT_TOL``; "frozen" reports its fixed point as status 5.
    #: Chosen default: "newton", which matches IPOPT on the true NLP (see benchmarks/bench_mpc.py).
    scheduling_method: str = "newton"
    #: Relaxation of the frozen-scheduling iteration, u <- u + w (u_QP - u), 0 < w <= 1 [-]. Chosen:
    #: the plain iteration (w = 1) oscillates on the NOx/SOI coupling (contraction about -0.9).
    frozen_relaxation: float = 0.5
    #: Cap on QPs per SQP run [-] (each QP is followed by a model evaluation at its solution, where the
    #: success rule is tested; see ``controller.py``). Chosen: 8 lets the rare hard cycles (non-convex
    #: region, NOx limit reached by a large move) converge; a settled cycle uses 0-1. A cycle whose move
    #: ends on a box bound or with the NOx limit active makes a second run (see ``controller.py``,
    #: "Second start"), with its own cap.
    max_iterations: int = 8
    #: Step tolerance as a fraction of each input's box span [-]: the frozen-scheduling iteration's
    #: fixed-point test, and how close to a bound an input counts as on it (second start). The SQP
    #: methods' status 0 is not a step test: see ``KKT_TOL``.
    tol_u_frac: float = 1e-3
    #: QP solver primal feasibility tolerance (daqp ``primal_tol``) [unit of the constraint].
    qp_primal_tol: float = 1e-7
    #: Step bound of a Gauss-Newton iteration as a fraction of each input's box span [-] (trust region
    #: that keeps the linearisation valid; 1 = no bound). Chosen.
    gn_step_frac: float = 1.0
    #: Offset-free option: estimate a constant state disturbance d = x_meas(k) - f(x_meas(k-1), u(k-1))
    #: (one-step prediction error, low-pass filtered) and add it to every predicted step, per state
    #: (torque_Nm, p_man_kPa, nox_ppm). Default on for torque and NOx (the measured outputs y of the
    #: paper, eq. 3; MATLAB's MPC adds integrated output disturbances on measured outputs by
    #: default), off for p_man. Set all False for the plain paper formulation.
    bias_states: tuple[bool, bool, bool] = (True, False, True)
    #: Filter gain of the bias estimate, d <- d + gain (e - d), 0 < gain <= 1 [-]. Chosen.
    bias_gain: float = 0.5
    #: Clamp on |d| per state [N*m, kPa, ppm] so a wild measurement cannot run the estimate away.
    bias_limit: tuple[float, float, float] = (100.0, 50.0, 300.0)
    #: Free text: where this configuration comes from.
    source: str = field(default="Norouzi et al. 2022 Sec. 5 (weights, limits); slack/solver: chosen")

    def __post_init__(self) -> None:
        if not (isinstance(self.horizon, int) and 1 <= self.horizon <= 100):
            raise ValueError("horizon must be an int in [1, 100]")
        for name in ("w_torque", "w_nox", "w_fuel", "w_slack_quadratic", "w_slack_linear"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0")
        if len(self.w_du) != 3 or any(not (math.isfinite(w) and w > 0) for w in self.w_du):
            raise ValueError("w_du must be 3 finite weights > 0 (they make the QP strictly convex)")
        if self.w_slack_quadratic <= 0:
            raise ValueError("w_slack_quadratic must be > 0 (strict convexity in the slack)")
        if len(self.u_min) != 3 or len(self.u_max) != 3:
            raise ValueError("u_min/u_max need 3 entries")
        if any(not (lo < hi) for lo, hi in zip(self.u_min, self.u_max, strict=True)):
            raise ValueError("u_min < u_max required for every input")
        if not self.nox_min_ppm < self.nox_max_ppm:
            raise ValueError("nox_min_ppm < nox_max_ppm required")
        if self.u_init is not None and len(self.u_init) != 3:
            raise ValueError("u_init needs 3 entries")
        if self.scheduling_method not in ("frozen", "gauss_newton", "newton"):
            raise ValueError("scheduling_method must be 'frozen', 'gauss_newton' or 'newton'")
        if not 0 < self.frozen_relaxation <= 1:
            raise ValueError("frozen_relaxation in (0, 1]")
        if self.max_iterations < 1:
            raise ValueError("max_iterations >= 1")
        if not (self.tol_u_frac > 0 and self.qp_primal_tol > 0):
            raise ValueError("tolerances must be > 0")
        if not 0 < self.gn_step_frac <= 1:
            raise ValueError("gn_step_frac in (0, 1]")
        if not 0 < self.bias_gain <= 1:
            raise ValueError("bias_gain in (0, 1]")

    @property
    def u_mid(self) -> tuple[float, float, float]:
        """Mid-range of the input box."""
        return tuple(0.5 * (lo + hi) for lo, hi in zip(self.u_min, self.u_max, strict=True))  # type: ignore[return-value]
