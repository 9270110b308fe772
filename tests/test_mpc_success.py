"""The LPV-MPC's success rule: status 0 only at a verified first-order optimum, a second start past
the bound it stops on, and the ``cost`` diagnostic equal to the applied move's true cost.

Reference: the exact NLP (:class:`controllers_fmu.mpc.exact.ExactLpvMpc`, IPOPT) from many starts
(the 8 corners of the input box, the previous move, the fast controller's own move and random
interior points), every IPOPT answer scored with the true cost (:func:`.problem.ocp_cost`).

* A *premature stop* is a status-0 move that IPOPT, started at that very move and kept within
  ``NEAR`` of it (a fraction of each input's range, within the box), still improves by more than
  ``PREMATURE_REL`` (relative): the move was not a local optimum. There must be none.
* A status-0 move more than ``GLOBAL_REL`` above the best of all starts (IPOPT from the move
  itself over the whole box among them), but not improvable near itself, is another local minimum:
  counted and printed (the documentation lists the probe's).

Why near the move: IPOPT's barrier moves a start on a vertex well inside the box in its first
iterations, and there it can cross a ridge into another basin. On the probe's one former
"premature stop" this happened: the move (80, 11, 100) has all three gradient components pointing
out of the box (a first-order optimum), the true cost rises from it along the line to IPOPT's
answer (by 1 % at a fifth of the way) before it falls 22 % below it, and IPOPT kept near the
move returns the move (``test_a_vertex_minimum_is_not_a_premature_stop``).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from controllers_fmu.base import Measurement
from controllers_fmu.lpv import SvmLpvModel
from controllers_fmu.mpc import LpvMpc, MpcConfig
from controllers_fmu.mpc.config import KKT_TOL, STATUS_DOC, STATUS_MAX_ITER, STATUS_OK
from controllers_fmu.mpc.controller import _Run
from controllers_fmu.mpc.exact import ExactLpvMpc
from controllers_fmu.mpc.problem import ocp_cost

MODEL = Path(__file__).resolve().parents[1] / "controllers_fmu" / "artifacts" / "svm_lpv_1500rpm.npz"
#: a status-0 move that IPOPT started there improves by more than this (relative) is a premature stop
PREMATURE_REL = 1e-6
#: a status-0 move above the best of all starts by more than this (relative) is another local minimum
GLOBAL_REL = 1e-4
#: how near the move the premature-stop check keeps IPOPT: this fraction of each input's range
NEAR = 0.02

#: Four reproducible points (x0 torque N*m, p_man kPa, NOx ppm; u(k-1) FQ mg, SOI CAD aTDC, VGT %;
#: torque reference N*m; disturbance estimate d), the optimum move and J* of the true cost (multi-start
#: IPOPT), found on the shipped model by ``python benchmarks/find_mpc_points.py``: A and B need more than
#: two QPs (capped at 2 the move is not verified: status 1), C ends one SQP run on the SOI upper bound
#: with the optimum far inside it, D has its optimum in a corner of the input box. The points belong to
#: the model: re-find them when it is re-identified (these are the model identified with the search's grid
#: and real-valued degree, issue 27; A, B and D are the previous model's problems, C another).
POINTS = {
    "A": ((32.439, 253.07, 670.685), (10.6258, 2.9696, 96.9088), 269.831, (0.0, 0.0, 52.2836),
          (61.034837, 0.344586, 100.0), 895.6794),
    "B": ((62.736, 134.647, 198.184), (54.8814, 6.0758, 75.1197), 273.764, (0.0, 0.0, 110.1053),
          (13.49257, 11.0, 97.338174), 3900.9336),
    "C": ((291.127, 230.157, 51.818), (37.3742, 10.8242, 98.3342), 339.977, (0.0, 0.0, -132.8646),
          (80.0, -2.0, 100.0), 112332.8955),
    "D": ((63.796, 254.566, 716.488), (60.145, 9.818, 71.2355), 164.068, (0.0, 0.0, 88.1437),
          (80.0, 11.0, 70.0), 28997.6813),
}


@pytest.fixture(scope="module")
def model() -> SvmLpvModel:
    return SvmLpvModel.load(MODEL)


@pytest.fixture(scope="module")
def exact(model) -> ExactLpvMpc:
    return ExactLpvMpc(model, MpcConfig())


def fresh_step(model, cfg: MpcConfig, x, u_prev, ref, d):
    """One step of a cold controller (as after a reset or an FMU start) from u(k-1) and the estimate d."""
    ctrl = LpvMpc(model, cfg)
    ctrl.u_prev = np.array(u_prev, dtype=float)
    ctrl.d = np.array(d, dtype=float)
    return ctrl.step(Measurement(float(ref), float(x[0]), float(x[1]), float(x[2]), 1500.0))


def set_nox_limit(exact: ExactLpvMpc, nox_max_ppm: float) -> None:
    """The reference solver with another NOx upper limit (its constraint bounds are plain arrays)."""
    exact.cfg = dataclasses.replace(exact.cfg, nox_max_ppm=nox_max_ppm)
    exact._ubg = np.tile([nox_max_ppm, np.inf], exact.cfg.horizon)


def reference(exact: ExactLpvMpc, x, ref, u_prev, d, starts, near: bool = False) -> tuple[float, np.ndarray]:
    """(best true cost, its move) of IPOPT from every start (``near``: kept within ``NEAR`` of it)."""
    best = (math.inf, np.full(3, np.nan))
    lo, hi = np.array(exact.cfg.u_min), np.array(exact.cfg.u_max)
    for s in starts:
        s = np.asarray(s, dtype=float)
        box = (np.maximum(lo, s - NEAR * (hi - lo)), np.minimum(hi, s + NEAR * (hi - lo))) if near else None
        u, _s, _c, status, _t = exact.solve(x, ref, u_prev, d, s, u_box=box)
        if status == 0:
            j = ocp_cost(exact.cfg, exact.evaluator, x, u, u_prev, ref, d)[0]
            if j < best[0]:
                best = (j, u)
    return best


def corners(cfg: MpcConfig) -> list[tuple[float, ...]]:
    return list(itertools.product(*zip(cfg.u_min, cfg.u_max, strict=True)))


@pytest.mark.parametrize("name", sorted(POINTS))
def test_the_four_points_reach_the_optimum(model, exact, name):
    x, up, ref, d, u_opt, j_opt = POINTS[name]
    x, up, d = np.array(x), np.array(up), np.array(d)
    cfg = MpcConfig()
    set_nox_limit(exact, cfg.nox_max_ppm)
    cmd = fresh_step(model, cfg, x, up, ref, d)
    j = ocp_cost(cfg, exact.evaluator, x, cmd.u, up, ref, d)[0]
    j_ref, u_ref = reference(exact, x, ref, up, d, [*corners(cfg), tuple(up), tuple(cmd.u)])
    assert cmd.diagnostics["solver_status"] == STATUS_OK
    assert (j - j_ref) / j_ref < 1e-7  # at (or, by IPOPT's tolerance, below) the best of all IPOPT starts
    assert math.isclose(j_ref, j_opt, rel_tol=1e-5)  # the optimum as recorded with the point
    np.testing.assert_allclose(cmd.u, u_opt, atol=2e-3)
    # the cost diagnostic is the applied move's true cost (not the last QP's model value)
    assert math.isclose(cmd.diagnostics["cost"], j, rel_tol=1e-12)


def test_the_step_length_alone_does_not_give_status_0(model, exact):
    """Capped at the QPs that the step-length test stopped after at point A, the move is not yet
    verified: status 1, not 0."""
    x, up, ref, d = POINTS["A"][:4]
    cmd = fresh_step(model, MpcConfig(max_iterations=2), x, up, ref, d)
    assert cmd.diagnostics["solver_status"] == STATUS_MAX_ITER


def test_second_start_past_the_bound(model, exact):
    """At C one SQP run ends on the SOI bound; without the second start the move stays there."""
    x, up, ref, d, u_opt, _ = POINTS["C"]

    class OneStart(LpvMpc):
        def _second_starts(self, run):
            return []

    ctrl = OneStart(model, MpcConfig())
    ctrl.u_prev, ctrl.d = np.array(up), np.array(d)
    cmd = ctrl.step(Measurement(ref, *x, 1500.0))
    # on the bound to rounding (the re-identified model of issue 27 ends it 8.5e-14 inside)
    assert abs(cmd.u[1] - MpcConfig().u_max[1]) <= 1e-9 and cmd.diagnostics["solver_status"] == STATUS_OK
    assert abs(cmd.u[1] - u_opt[1]) > 0.9


def test_status_doc_names_the_rule():
    assert "KKT" in STATUS_DOC[STATUS_OK] and 0 < KKT_TOL < 1e-3


def random_problems(n: int, seed: int, cfg: MpcConfig) -> list[tuple]:
    """n random problems over the whole box: previous move, state, reference, disturbance estimate
    (torque and NOx, within the estimator's clamp) and NOx upper limit."""
    rng = np.random.default_rng(seed)
    lo, hi = np.array(cfg.u_min), np.array(cfg.u_max)
    out = []
    for _ in range(n):
        up = rng.uniform(lo, hi)
        x = rng.uniform([20.0, 80.0, 0.0], [450.0, 260.0, 900.0])
        ref = rng.uniform(60.0, 350.0)
        d = np.array([rng.uniform(-100.0, 100.0), 0.0, rng.uniform(-300.0, 300.0)])
        nox_max = rng.uniform(150.0, 800.0)
        out.append((x, up, ref, d, nox_max))
    return out


def probe(model, exact, n: int, seed: int) -> dict[str, list]:
    """Fast controller against multi-start IPOPT on n random problems; the findings by kind."""
    cfg0 = MpcConfig()
    rng = np.random.default_rng(seed + 1)
    lo, hi = np.array(cfg0.u_min), np.array(cfg0.u_max)
    found: dict[str, list] = {"premature": [], "other_minimum": [], "capped": [], "ok": []}
    for x, up, ref, d, nox_max in random_problems(n, seed, cfg0):
        cfg = dataclasses.replace(cfg0, nox_max_ppm=float(nox_max))
        set_nox_limit(exact, float(nox_max))
        cmd = fresh_step(model, cfg, x, up, ref, d)
        st = int(cmd.diagnostics["solver_status"])
        j = ocp_cost(cfg, exact.evaluator, x, cmd.u, up, ref, d)[0]
        assert math.isclose(cmd.diagnostics["cost"], j, rel_tol=1e-9, abs_tol=1e-9)
        j_near, _ = reference(exact, x, ref, up, d, [tuple(cmd.u)], near=True)
        starts = [*corners(cfg), tuple(up), tuple(cmd.u), *(tuple(rng.uniform(lo, hi)) for _ in range(4))]
        j_best, u_best = reference(exact, x, ref, up, d, starts)
        j_best = min(j_best, j_near)
        row = (x.tolist(), up.tolist(), ref, d.tolist(), nox_max, cmd.u.tolist(), j, j_best, st)
        if st != STATUS_OK:
            found["capped"].append(row)
        elif j - j_near > PREMATURE_REL * max(1.0, abs(j_near)):
            found["premature"].append(row)
        elif j - j_best > GLOBAL_REL * max(1.0, abs(j_best)):
            found["other_minimum"].append(row)
        else:
            found["ok"].append(row)
    return found


def _report(found: dict[str, list]) -> None:
    print({k: len(v) for k, v in found.items()})
    for kind in ("premature", "other_minimum", "capped"):
        for r in found[kind]:
            print(kind, "x", np.round(r[0], 3).tolist(), "u_prev", np.round(r[1], 4).tolist(), "ref",
                  round(r[2], 3), "d", np.round(r[3], 3).tolist(), "nox_max", round(r[4], 1), "u",
                  np.round(r[5], 4).tolist(), f"J {r[6]:.6g} best {r[7]:.6g} rel {(r[6] - r[7]) / r[7]:.2e} "
                  f"status {r[8]}")


#: the probe's (800 problems, seed 2024) one former "premature stop": x0, u(k-1), reference, d, NOx limit
VERTEX = ((125.04396829, 227.83969089, 122.65812441), (37.36735624, 7.34330266, 76.56956872), 72.57610782922465,
          (-87.13401246, 0.0, -31.68982706), 629.592533371059)


def test_a_vertex_minimum_is_not_a_premature_stop(model, exact):
    """At VERTEX the controller stops (status 0) on the box's vertex (80, 11, 100). Every component of
    the true cost's gradient there points out of the box, the cost rises from the vertex along the line
    to the move IPOPT reaches from it over the whole box (22 % lower), and IPOPT kept near the vertex
    returns it: a local minimum (another one), not a premature stop. And the check near a move does find
    a move that is not a local optimum (the optimum of point A moved by 1 % of the FQ range)."""
    x, up, ref, d, nox_max = (np.array(v, dtype=float) if isinstance(v, tuple) else v for v in VERTEX)
    cfg = dataclasses.replace(MpcConfig(), nox_max_ppm=nox_max)
    set_nox_limit(exact, nox_max)
    cmd = fresh_step(model, cfg, x, up, ref, d)
    assert cmd.diagnostics["solver_status"] == STATUS_OK and np.allclose(cmd.u, cfg.u_max)

    def cost(u):
        return ocp_cost(cfg, exact.evaluator, x, np.asarray(u, dtype=float), up, ref, d)[0]

    j = cost(cmd.u)
    for k in range(3):  # one-sided differences into the box: the cost rises
        e = np.zeros(3)
        e[k] = 1e-4 * (cfg.u_max[k] - cfg.u_min[k])
        assert cost(cmd.u - e) > j
    j_far, u_far = reference(exact, x, ref, up, d, [tuple(cmd.u)])
    assert j_far < 0.8 * j
    assert max(cost(cmd.u + a * (u_far - cmd.u)) for a in (0.05, 0.1, 0.2)) > 1.005 * j
    j_near, _ = reference(exact, x, ref, up, d, [tuple(cmd.u)], near=True)
    assert j - j_near <= PREMATURE_REL * j
    xa, upa, refa, da, u_opt, _j = POINTS["A"]
    set_nox_limit(exact, MpcConfig().nox_max_ppm)
    moved = np.array(u_opt) - np.array([0.01 * (cfg.u_max[0] - cfg.u_min[0]), 0.0, 0.0])
    j_moved = ocp_cost(MpcConfig(), exact.evaluator, np.array(xa), moved, np.array(upa), refa, np.array(da))[0]
    j_back, _ = reference(exact, np.array(xa), refa, np.array(upa), np.array(da), [tuple(moved)], near=True)
    assert j_moved - j_back > 1e3 * PREMATURE_REL * j_back


def test_random_probe_small(model, exact):
    found = probe(model, exact, 40, seed=24)
    _report(found)
    assert not found["premature"]
    assert len(found["ok"]) >= 36


@pytest.mark.slow
def test_random_probe_800(model, exact):
    found = probe(model, exact, 800, seed=2024)
    _report(found)
    assert not found["premature"]


def test_one_ulp_of_a_measurement_moves_the_move_by_no_more_than_rounding(model):
    """A one-ulp change of any measurement changes the command by at most 1e-9 relative (of the
    command's size, at least 1) and never the solver_status (issue 27). Measured on the Chebyshev model,
    300 fresh problems, one ulp of torque_Nm: 1.2e-13 at most, no status changed; the old RBF model moved
    it by 2.3e-4 and changed 4 of the 300 statuses."""
    rng = np.random.default_rng(5)
    cfg = MpcConfig()
    lo, hi = np.array(cfg.u_min), np.array(cfg.u_max)
    worst, flips = 0.0, 0
    for _ in range(60):
        up = rng.uniform(lo, hi)
        x = rng.uniform([50.0, 100.0, 50.0], [350.0, 230.0, 500.0])
        ref = float(rng.uniform(60.0, 350.0))
        base = fresh_step(model, cfg, x, up, ref, np.zeros(3))
        for i in range(3):
            xp = x.copy()
            xp[i] = np.nextafter(x[i], np.inf)
            cmd = fresh_step(model, cfg, xp, up, ref, np.zeros(3))
            worst = max(worst, float((np.abs(cmd.u - base.u) / np.maximum(np.abs(base.u), 1.0)).max()))
            flips += cmd.diagnostics["solver_status"] != base.diagnostics["solver_status"]
    assert worst <= 1e-9 and flips == 0, (worst, flips)


class _Recording(LpvMpc):
    """LpvMpc that records the true cost of every iterate it evaluates (each linearisation's merit)."""

    def __init__(self, *a, **k) -> None:
        super().__init__(*a, **k)
        self.merits: list[float] = []
        lin = self._sqp.linearise

        def linearise(*args, **kw):
            out = lin(*args, **kw)
            self.merits.append(out[7])
            return out

        self._sqp.linearise = linearise


def test_the_applied_move_is_the_cheapest_evaluated_iterate(model):
    """On 400 fresh random problems (those of the probe: every NOx limit, bias and previous move), the
    applied move's true cost is never above an iterate the same cycle evaluated, in any of its runs
    by more than the merit test's and the second start's tolerances (issue 27: after four rejected steps
    a run took costlier steps and let them replace its best point, and a screened second start's
    evaluated start was dropped; before the fix this found 8 of the 400 moves above an iterate of their
    cycle, up to 25 % above it, one of them with status 0)."""
    cfg0 = MpcConfig()
    above = []
    for x, up, ref, d, nox_max in random_problems(400, 7, cfg0):
        cfg = dataclasses.replace(cfg0, nox_max_ppm=float(nox_max))
        ctrl = _Recording(model, cfg)
        ctrl.u_prev, ctrl.d = np.array(up, dtype=float), np.array(d, dtype=float)
        cmd = ctrl.step(Measurement(float(ref), float(x[0]), float(x[1]), float(x[2]), 1500.0))
        j, low = cmd.diagnostics["cost"], min(ctrl.merits)
        if j > low + 1e-9 * (1.0 + abs(low)):  # the tolerances of the merit test and of the second start
            above.append(((j - low) / abs(low), int(cmd.diagnostics["solver_status"])))
    assert not above, above


class _Unscreened(LpvMpc):
    """LpvMpc whose inward second start always runs; records the screen's verdict on each and whether
    that start's run gave the applied move."""

    def __init__(self, *a, **k) -> None:
        super().__init__(*a, **k)
        self.verdicts: list[tuple[bool, bool]] = []  # (screen would run it, it won)

    def _inward_may_gain(self, run, start) -> bool:
        self._verdict = super()._inward_may_gain(run, start)
        return True

    def _globalise(self, run, x0l, tref, upl, tm):
        self._verdict = None
        kept, iters = super()._globalise(run, x0l, tref, upl, tm)
        if self._verdict is not None:
            self.verdicts.append((self._verdict, kept is not run))
        return kept, iters


def test_the_inward_screen_skips_no_start_that_wins(model):
    """The inward second start (inputs on a bound only) runs only where the first run's Newton model
    says the segment to it can dip below the move's cost (``LpvMpc._inward_may_gain``). On fresh
    problems whose NOx limit is loose (the limit 800 ppm, the NOx estimate pulling down, so that most
    moves end on bounds with no NOx row active) every inward start is run anyway: none that the screen
    skips may win, and the screened controller applies the same move as the unscreened one. Measured
    (issue 30): on 3000 such problems the screen skipped 377 of the 378 inward starts, on the 100 000
    bench_speed cycles all 99 979; no start won, skipped or run, in either."""
    cfg0 = MpcConfig()
    verdicts = []
    for x, up, ref, d, _nox in random_problems(300, 77, cfg0):
        d = np.array([d[0], 0.0, -abs(d[2])])
        cfg = dataclasses.replace(cfg0, nox_max_ppm=800.0)
        probe_ctrl = _Unscreened(model, cfg)
        probe_ctrl.u_prev, probe_ctrl.d = np.array(up, dtype=float), d.copy()
        m = Measurement(float(ref), float(x[0]), float(x[1]), float(x[2]), 1500.0)
        ref_cmd = probe_ctrl.step(m)
        verdicts += probe_ctrl.verdicts
        np.testing.assert_array_equal(fresh_step(model, cfg, x, up, ref, d).u, ref_cmd.u)
    assert len(verdicts) >= 20  # enough inward starts to mean something
    assert not [v for v in verdicts if not v[0] and v[1]], verdicts  # a skipped start that would have won
    assert sum(not v[0] for v in verdicts) >= 0.9 * len(verdicts)  # the screen does skip (its point)


def test_the_inward_screen_runs_the_start_where_the_newton_model_dips(model):
    """The screen's rule on a move on the SOI upper bound: with a positive bound multiplier and positive
    curvature it skips the start; with negative curvature in the SOI that turns the model down before the
    start, or without a second-order term, it runs it."""
    ctrl = LpvMpc(model, MpcConfig())
    run = _Run()
    run.z = [40.0, 11.0, 85.0, 0.0]
    start = [40.0, 11.0 - 0.1 * 13.0, 85.0]
    h = [2.0, 0.0, 0.0, 0.0, 4.0, 0.0, 0.0, 0.0, 2.0]
    # gradient h u + f = (0, -10, 0): the cost falls towards the SOI bound (multiplier 10)
    f3 = [-h[0] * 40.0, -10.0 - h[4] * 11.0, -h[8] * 85.0]
    run.lin = (h, f3, None)
    run.dh = [0.0] * 9
    assert not ctrl._inward_may_gain(run, start)  # a = 13, b = 3.38 > 0
    run.dh = [0.0, 0.0, 0.0, 0.0, -30.0, 0.0, 0.0, 0.0, 0.0]  # b = (4 - 30) 1.69 / 2 = -22: a + b < 0
    assert ctrl._inward_may_gain(run, start)
    run.lin = (h, f3, [0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0])  # H holds a term: taken out first
    run.dh = [0.0, 0.0, 0.0, 0.0, -14.0, 0.0, 0.0, 0.0, 0.0]  # (4 - 1 - 14) 1.69 / 2 = -9.3: a + b > 0
    assert not ctrl._inward_may_gain(run, start)
    run.dh = [0.0, 0.0, 0.0, 0.0, -20.0, 0.0, 0.0, 0.0, 0.0]  # (4 - 1 - 20) 1.69 / 2 = -14.4: a + b < 0
    assert ctrl._inward_may_gain(run, start)
    run.dh, ctrl._dh_lag = None, None  # no second-order term yet: no model, the start runs
    assert ctrl._inward_may_gain(run, start)
