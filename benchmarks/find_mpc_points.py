"""Find the LPV-MPC's test points on the shipped model (tests/test_mpc.py NON_CONVEX, tests/test_mpc_success.py
POINTS): problems with a property the tests need, found by the Python core against multi-start IPOPT.

The points belong to one model: when the SVM-LPV model is re-identified they are found again with this
script (``python benchmarks/find_mpc_points.py``; seeded, a few minutes) and pasted into the tests.

Kinds (each printed as the tests' literal rows):

* ``non_convex``: default NOx limit, NOx bias estimate only; the controller reaches the best of all IPOPT
  starts (status 0, within 1e-7) and one SQP run without second starts stops more than 5 % above it;
* ``capped``: status 0 at the optimum, but status 1 when capped at 2 QPs (the step length alone is not
  a verified optimum: point A);
* ``past_bound``: one SQP run ends with SOI on its upper bound (status 0), the optimum lies more than
  0.9 CAD inside it (point C);
* ``corner``: the optimum at a corner of the input box (point D).
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from controllers_fmu.base import Measurement  # noqa: E402
from controllers_fmu.lpv import SvmLpvModel  # noqa: E402
from controllers_fmu.mpc import LpvMpc, MpcConfig  # noqa: E402
from controllers_fmu.mpc.exact import ExactLpvMpc  # noqa: E402
from controllers_fmu.mpc.problem import ocp_cost  # noqa: E402


class OneStart(LpvMpc):
    def _second_starts(self, run):
        return []


def fresh(cls, model, cfg, x, up, ref, d):
    ctrl = cls(model, cfg)
    ctrl.u_prev = np.array(up, dtype=float)
    ctrl.d = np.array(d, dtype=float)
    return ctrl.step(Measurement(float(ref), float(x[0]), float(x[1]), float(x[2]), 1500.0))


def best_ipopt(exact, cfg, x, ref, up, d, extra=()):
    best = (math.inf, None)
    for s in [*itertools.product(*zip(cfg.u_min, cfg.u_max, strict=True)), tuple(up), *extra]:
        u, _s, _c, status, _t = exact.solve(x, ref, up, d, np.asarray(s, dtype=float))
        if status == 0:
            j = ocp_cost(cfg, exact.evaluator, x, u, up, ref, d)[0]
            if j < best[0]:
                best = (j, u)
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=REPO / "controllers_fmu" / "artifacts" / "svm_lpv_1500rpm.npz")
    ap.add_argument("--n", type=int, default=1500, help="random problems to try")
    ap.add_argument("--seed", type=int, default=2027)
    ap.add_argument("--want", type=int, default=4, help="points per kind")
    a = ap.parse_args(argv)
    model = SvmLpvModel.load(a.model)
    cfg = MpcConfig()
    exact = ExactLpvMpc(model, cfg)
    rng = np.random.default_rng(a.seed)
    lo, hi = np.array(cfg.u_min), np.array(cfg.u_max)
    found: dict[str, list] = {"non_convex": [], "capped": [], "past_bound": [], "corner": []}
    for _ in range(a.n):
        if all(len(v) >= a.want for v in found.values()):
            break
        up = np.round(rng.uniform(lo, hi), 4)
        x = np.round(rng.uniform([20.0, 80.0, 0.0], [450.0, 260.0, 900.0]), 3)
        ref = round(float(rng.uniform(60.0, 350.0)), 3)
        nox_only = rng.uniform() < 0.5
        d = np.round(np.array([0.0 if nox_only else rng.uniform(-100, 100), 0.0, rng.uniform(-300, 300)]), 4)
        cmd = fresh(LpvMpc, model, cfg, x, up, ref, d)
        if cmd.diagnostics["solver_status"] != 0:
            continue
        j = ocp_cost(cfg, exact.evaluator, x, cmd.u, up, ref, d)[0]
        j_opt, u_opt = best_ipopt(exact, cfg, x, ref, up, d, [tuple(cmd.u)])
        if u_opt is None or (j - j_opt) / j_opt >= 1e-7 or np.abs(cmd.u - u_opt).max() > 2e-3:
            continue
        row = (tuple(x.tolist()), tuple(up.tolist()), ref, tuple(d.tolist()), tuple(np.round(u_opt, 6).tolist()),
               round(j_opt, 4))
        one = fresh(OneStart, model, cfg, x, up, ref, d)
        j1 = ocp_cost(cfg, exact.evaluator, x, one.u, up, ref, d)[0]
        if nox_only and (j1 - j_opt) / j_opt > 0.05 and len(found["non_convex"]) < a.want:
            found["non_convex"].append((row[0], row[1], ref, float(d[2]), round((j1 - j_opt) / j_opt, 4)))
        if (one.diagnostics["solver_status"] == 0 and one.u[1] == cfg.u_max[1] and abs(one.u[1] - u_opt[1]) > 0.9
                and len(found["past_bound"]) < a.want):
            found["past_bound"].append(row)
        capped = fresh(LpvMpc, model, MpcConfig(max_iterations=2), x, up, ref, d)
        if capped.diagnostics["solver_status"] == 1 and len(found["capped"]) < a.want:
            found["capped"].append(row)
        at_corner = all(min(abs(u_opt[k] - lo[k]), abs(u_opt[k] - hi[k])) < 1e-6 for k in range(3))
        if at_corner and len(found["corner"]) < a.want:
            found["corner"].append(row)
    for kind, rows in found.items():
        print(f"# {kind}: {len(rows)}")
        for r in rows:
            print(f"    {r!r},")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
