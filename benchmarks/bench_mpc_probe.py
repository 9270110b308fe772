"""The LPV-MPC success rule against multi-start IPOPT on random problems over the whole input box.

    python benchmarks/bench_mpc_probe.py [--points 800] [--seed 2024] [--docs]

Runs the probe of ``tests/test_mpc_success.py`` (the same problems, the same classification: a
*premature stop* is a status-0 move that IPOPT started at that very move still improves; an *other
local minimum* is a status-0 move above the best of the IPOPT starts that IPOPT cannot improve
from the move itself; *capped* is a move with a non-zero status) and prints the counts and every
point that is not *ok*; then the hit rate of the inward start's screen on the same problems
(:func:`screen_hit_rate`). With ``--check`` it exits 1 when any premature stop is found. Needs the
``reference`` extra (CasADi).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]

import _report  # noqa: E402


def screen_hit_rate(model, n: int, seed: int) -> None:
    """The inward start's screen (``LpvMpc._inward_may_gain``) against running every inward start anyway,
    on the probe's problems and on the same problems with a loose NOx limit (800 ppm, the NOx estimate
    pulling down: most moves then end on bounds with no NOx row active, where the inward start applies)."""
    import dataclasses

    import numpy as np

    from controllers_fmu.base import Measurement
    from controllers_fmu.mpc import MpcConfig
    from tests.test_mpc_success import _Unscreened, random_problems

    cfg0 = MpcConfig()
    for label, loose in (("the probe's problems", False), ("the same with a loose NOx limit", True)):
        verdicts = []
        for x, up, ref, d, nox_max in random_problems(n, seed, cfg0):
            if loose:
                d, nox_max = np.array([d[0], 0.0, -abs(d[2])]), 800.0
            ctrl = _Unscreened(model, dataclasses.replace(cfg0, nox_max_ppm=float(nox_max)))
            ctrl.u_prev, ctrl.d = np.array(up, dtype=float), np.array(d, dtype=float)
            ctrl.step(Measurement(float(ref), float(x[0]), float(x[1]), float(x[2]), 1500.0))
            verdicts += ctrl.verdicts
        skipped = [won for run, won in verdicts if not run]
        ran = [won for run, won in verdicts if run]
        print(f"inward-start screen on {label}: {len(verdicts)} inward starts (every one run anyway), "
              f"the screen skips {len(skipped)}, of which {sum(skipped)} would have won; it runs "
              f"{len(ran)}, of which {sum(ran)} won")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=800, help="random problems (default 800)")
    ap.add_argument("--seed", type=int, default=2024, help="seed of the problems (default 2024)")
    ap.add_argument("--check", action="store_true", help="exit 1 when a premature stop is found")
    _report.add_docs_option(ap)
    args = ap.parse_args(argv)

    from controllers_fmu.lpv import SvmLpvModel
    from controllers_fmu.mpc import MpcConfig
    from controllers_fmu.mpc.exact import ExactLpvMpc
    from tests.test_mpc_success import MODEL, probe
    from tests.test_mpc_success import _report as print_findings

    model = SvmLpvModel.load(MODEL)
    t0 = time.perf_counter()
    found = probe(model, ExactLpvMpc(model, MpcConfig()), args.points, seed=args.seed)
    print(f"{args.points} random problems, seed {args.seed}, shipped svm_lpv_1500rpm, default MpcConfig "
          f"({time.perf_counter() - t0:.0f} s)")
    print_findings(found)
    ok = not found["premature"]
    print(f"premature stops: {len(found['premature'])} ({'PASS' if ok else 'FAIL'}: none allowed)")
    screen_hit_rate(model, args.points, args.seed)
    _report.write_report("mpc_probe", args)
    return 0 if ok or not args.check else 1


if __name__ == "__main__":
    raise SystemExit(main())
