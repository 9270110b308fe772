"""LpvMpc core time per cycle of this tree against another git revision, on the same cycles, in one run.

    python benchmarks/bench_mpc_against.py --rev REV [--cycles 100000] [--rounds 2] [--json PATH]

The cycles are those of ``benchmarks/bench_speed.py`` (``closed_loop_cycles``: the LPV-MPC core of
this tree in closed loop with the plant core, 1500 rpm, seed 20221, random step torque reference):
generated once, then both cores (``LpvMpc`` with the default ``MpcConfig`` on the shipped
``svm_lpv_1500rpm`` model, each with its own state) step over the same measurements. REV's tree
comes from ``git archive`` into a temporary folder; each timing runs in its own Python process with
only that tree on the path, the two alternating ``--rounds`` times (a shared machine's load drifts).
Printed per process: median, p99, p99.9, max wall time of ``step`` [us] (``bench_speed.time_core`` of
that tree), thread CPU time beside it, QPs per cycle and status counts (an untimed second pass), and
where the tree has the inward start's screen (``LpvMpc.screened``), the starts it skipped.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def _time_tree(tree: str, rows_path: str, out: str) -> None:
    """Child process: time ``LpvMpc.step`` of the tree ``tree`` over the saved cycles (that tree's
    ``bench_speed.time_core``), then count its QPs and statuses in an untimed second pass."""
    sys.path[:0] = [tree, str(Path(tree) / "benchmarks")]
    import numpy as np
    from bench_speed import time_core

    from controllers_fmu.base import Measurement
    from controllers_fmu.lpv import SvmLpvModel
    from controllers_fmu.mpc import LpvMpc, MpcConfig

    ms = [Measurement(*r) for r in np.load(rows_path).tolist()]
    model = SvmLpvModel.load(Path(tree) / "controllers_fmu" / "artifacts" / "svm_lpv_1500rpm.npz")
    res = time_core(LpvMpc(model, MpcConfig()), ms)
    ctrl = LpvMpc(model, MpcConfig())
    dg = [ctrl.step(m).diagnostics for m in ms]
    its = np.array([d["iterations"] for d in dg])
    st = np.array([d["solver_status"] for d in dg])
    res.update(qps_mean=float(its.mean()), qps_max=float(its.max()), cycles=len(ms),
               status_counts={str(int(s)): int((st == s).sum()) for s in np.unique(st)})
    # inward second starts that the screen skipped (a tree without the screen has no count)
    res["screened"] = getattr(ctrl, "screened", None)
    Path(out).write_text(json.dumps(res))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rev", required=True, help="git revision to time against (e.g. main, a commit)")
    ap.add_argument("--cycles", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=20221, help="seed of the torque reference (bench_speed's)")
    ap.add_argument("--rounds", type=int, default=2, help="timings of each tree, alternating")
    ap.add_argument("--json", type=Path, default=None, help="write every figure to this JSON file")
    ap.add_argument("--child", nargs=3, metavar=("TREE", "ROWS", "OUT"), help=argparse.SUPPRESS)
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import _report

    if "--child" not in (argv if argv is not None else sys.argv[1:]):
        _report.add_docs_option(ap)
    args = ap.parse_args(argv)
    if args.child:
        _time_tree(*args.child)
        return 0

    import numpy as np

    sys.path.insert(0, str(ROOT / "benchmarks"))
    sys.path.insert(0, str(ROOT))
    from bench_speed import closed_loop_cycles

    print(f"load average at start {os.getloadavg()[0]:.2f}")
    rev_sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", args.rev], check=True, capture_output=True,
                             text=True).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "rev"
        base.mkdir()
        arch = subprocess.run(["git", "-C", str(ROOT), "archive", rev_sha], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(base)], input=arch, check=True)
        t0 = time.perf_counter()
        rows = closed_loop_cycles(args.cycles, args.seed, 1500.0)
        rows_path = str(Path(tmp) / "rows.npy")
        np.save(rows_path, rows)
        print(f"cycles: {args.cycles} bench_speed cycles (this tree's LPV-MPC + plant core, 1500 rpm, seed "
              f"{args.seed}) in {time.perf_counter() - t0:.1f} s")
        trees = {f"{args.rev} ({rev_sha[:7]})": str(base), "this tree": str(ROOT)}
        results: dict[str, list[dict[str, Any]]] = {k: [] for k in trees}
        env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
        for r in range(args.rounds):
            for name, tree in trees.items():
                out = str(Path(tmp) / f"t{r}.json")
                subprocess.run([sys.executable, __file__, "--rev", args.rev, "--child", tree, rows_path, out],
                               check=True, env=env, cwd=tree)
                res = json.loads(Path(out).read_text())
                results[name].append(res)
                w, c = res["wall"], res["cpu"]
                print(f"  round {r + 1} {name:>20}: wall median {w['median']:7.2f} p99 {w['p99']:7.2f} p99.9 "
                      f"{w['p99.9']:7.2f} max {w['max']:8.1f} us | cpu median {c['median']:7.2f} p99.9 "
                      f"{c['p99.9']:7.2f} | QPs/cycle {res['qps_mean']:.2f} (max {res['qps_max']:.0f}) | "
                      f"status {res['status_counts']}"
                      + ("" if res.get("screened") is None else f" | inward starts screened {res['screened']}"))
    print(f"load average at end {os.getloadavg()[0]:.2f}")
    if args.json:
        args.json.write_text(json.dumps({"rev": rev_sha, "cycles": args.cycles, "results": results}, indent=1))
    _report.write_report("mpc_against", args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
