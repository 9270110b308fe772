"""Sub-optimality of the fast LPV-MPC against the exact NLP (IPOPT), over a closed-loop run.

Along the closed loop of the fast controller on a plant, every cycle's OCP
is also solved exactly (same x0, T_ref, u_prev and bias estimate d), and both
moves are scored with the true nonlinear cost of eq. (19) (:func:`.problem.ocp_cost`).
The cost gap J(u_fast) - J(u_exact) >= 0 measures sub-optimality (negative
where IPOPT stopped in a worse local minimum than the fast method).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..base import Measurement
from .config import MpcConfig
from .controller import LpvMpc
from .exact import ExactLpvMpc
from .problem import ocp_cost


@dataclass(frozen=True)
class SuboptimalityReport:
    """Per-cycle comparison figures (arrays over the run) and their summary."""

    cost_fast: np.ndarray  #: true OCP cost of the fast move [-]
    cost_exact: np.ndarray  #: true OCP cost of the IPOPT move [-]
    du_abs: np.ndarray  #: |u_fast - u_exact| per input (cycles, 3) [mg, CAD, %]
    status_fast: np.ndarray  #: fast solver status per cycle
    status_exact: np.ndarray  #: IPOPT status per cycle
    iterations_fast: np.ndarray  #: QPs per cycle

    @property
    def rel_gap(self) -> np.ndarray:
        """(J_fast - J_exact) / max(|J_exact|, 1) per cycle [-]."""
        return (self.cost_fast - self.cost_exact) / np.maximum(np.abs(self.cost_exact), 1.0)

    def summary(self) -> dict[str, float]:
        """Median / max figures of the run."""
        gap = self.cost_fast - self.cost_exact
        return {
            "cycles": float(gap.size),
            "cost_gap_median": float(np.median(gap)),
            "cost_gap_max": float(np.max(gap)),
            "cost_gap_min": float(np.min(gap)),
            "rel_gap_median": float(np.median(self.rel_gap)),
            "rel_gap_max": float(np.max(self.rel_gap)),
            "du_fuel_mg_max": float(self.du_abs[:, 0].max()),
            "du_soi_deg_max": float(self.du_abs[:, 1].max()),
            "du_vgt_pct_max": float(self.du_abs[:, 2].max()),
            "du_fuel_mg_median": float(np.median(self.du_abs[:, 0])),
            "du_soi_deg_median": float(np.median(self.du_abs[:, 1])),
            "du_vgt_pct_median": float(np.median(self.du_abs[:, 2])),
            "fast_nonzero_status": float(np.count_nonzero(self.status_fast)),
            "exact_nonzero_status": float(np.count_nonzero(self.status_exact)),
            "fast_iterations_mean": float(np.mean(self.iterations_fast)),
        }


def compare_fast_exact(
    model: Any,
    plant_step: Any,
    torque_ref_Nm: np.ndarray,
    x_init: np.ndarray,
    config: MpcConfig | None = None,
    speed_rpm: float = 1500.0,
) -> SuboptimalityReport:
    """Run the fast LPV-MPC in closed loop and solve each cycle's OCP exactly as well.

    ``plant_step(x, u) -> x_next`` is the plant (e.g. :func:`.synthetic.simulate_step`
    bound to a model); ``torque_ref_Nm`` the reference per cycle. A speed-scheduled model
    (``model.exogenous``) is solved exactly on its slice at ``speed_rpm`` (``at_speed``), the
    model the fast controller uses at that speed.
    """
    cfg = config or MpcConfig()
    fast = LpvMpc(model, cfg)
    sliced = model
    if tuple(getattr(model, "exogenous", ())):  # the fast controller's slice: speed clamped to the training range
        lo, hi = (float(v[0]) for v in model.exogenous_range())
        sliced = model.at_speed(min(max(speed_rpm, lo), hi))
    exact = ExactLpvMpc(sliced, cfg)
    ev = LpvMpc(sliced, cfg).evaluator  # the cost is scored on the model at this speed
    x = np.asarray(x_init, dtype=float)
    jf, je, du, sf, se, it = [], [], [], [], [], []
    for r in np.asarray(torque_ref_Nm, dtype=float):
        u_prev = fast.u_prev.copy()
        cmd = fast.step(Measurement(float(r), float(x[0]), float(x[1]), float(x[2]), speed_rpm))
        uf = cmd.u
        d = fast.d.copy()
        ue, _s, _c, st, _t = exact.solve(x, float(r), u_prev, d)
        jf.append(ocp_cost(cfg, ev, x, uf, u_prev, float(r), d)[0])
        je.append(ocp_cost(cfg, ev, x, ue, u_prev, float(r), d)[0])
        du.append(np.abs(uf - ue))
        sf.append(cmd.diagnostics["solver_status"])
        se.append(st)
        it.append(cmd.diagnostics["iterations"])
        x = np.asarray(plant_step(x, uf), dtype=float)
    return SuboptimalityReport(
        np.array(jf), np.array(je), np.array(du), np.array(sf), np.array(se), np.array(it)
    )
