"""Benchmark of the identification core: fit time, BO time, per-call matrices() time, Nyström vs dense.

Prints medians and p99. Synthetic LPV data by default
(controllers_fmu.lpv.synthetic); ``--artifact PATH`` also times a saved
model's ``matrices``. Usage::

    python benchmarks/bench_identification.py [--n 1000 2000 3000] [--m 100 200 400]
        [--trials 100] [--artifact controllers_fmu/artifacts/svm_lpv_1500rpm.npz] [--check]

Target: the controller needs fast evaluation of A(p), B(p), and
states no number; ``--check`` applies the one the controller implies (derived,
not stated): ``matrices()`` median <= 40 us, so that one evaluation per step of
the Np = 5 horizon fits the LPV-MPC's 0.2 ms per-cycle median budget.
It is applied to every Nystrom model timed (the controller's model form) and to
``--artifact``; exit status 1 when one misses it (see benchmarks/_targets.py).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _targets import Target, add_check_options, verdict  # noqa: E402

from controllers_fmu.lpv import LpvProblem, SvmLpvModel, nrmse, simulate  # noqa: E402
from controllers_fmu.lpv import synthetic as syn  # noqa: E402

HORIZON = 5  #: the MPCs' prediction horizon Np
TARGET_MATRICES_US = 200.0 / HORIZON  #: derived: Np evaluations within the 0.2 ms MPC median budget


def _stats(ts: list[float]) -> str:
    a = np.asarray(ts) * 1e6
    return f"median {np.median(a):8.1f} us  p99 {np.percentile(a, 99):8.1f} us  max {a.max():8.1f} us"


def time_matrices(model: SvmLpvModel, n: int = 20000, seed: int = 0) -> list[float]:
    rng = np.random.default_rng(seed)
    lo = np.array([10.0, -2.0])
    hi = np.array([80.0, 11.0])
    P = rng.uniform(lo, hi, size=(n, 2))
    for p in P[:200]:
        model.matrices(p)
    ts = []
    pc = time.perf_counter
    for p in P:
        t = pc()
        model.matrices(p)
        ts.append(pc() - t)
    return ts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, nargs="+", default=[1000, 2000, 3000], help="training sizes (dense)")
    ap.add_argument("--m", type=int, nargs="+", default=[100, 200, 400], help="Nyström landmark counts")
    ap.add_argument("--trials", type=int, default=100, help="BO trials timed (0 to skip)")
    ap.add_argument("--artifact", default=None, help="also time matrices() of this saved SVM-LPV model")
    ap.add_argument("--seed", type=int, default=0)
    add_check_options(ap)
    a = ap.parse_args(argv)
    targets: list[Target] = []

    gamma, sigma = [1e6, 1e6, 1e6], 1.0
    Ut = syn.aprbs(800, seed=a.seed + 100)
    Xt = syn.simulate_true(Ut)
    print("# synthetic LPV system, noise 1 % of std; test: 800 free-run steps; gamma 1e6, sigma 1.0")
    print(f"{'form':>22s} {'N':>6s} {'prep s':>8s} {'fit s':>8s}  free-run NRMSE % (x1,x2,x3)   matrices()")
    for n in sorted(set(a.n)):
        U = syn.aprbs(n, seed=a.seed)
        X = syn.simulate_true(U, noise_std=0.01, seed=a.seed + 1)
        for m in [None, *sorted(set(a.m))]:
            if m is not None and m >= n:
                continue
            t = time.perf_counter()
            prob = LpvProblem(X[:-1], U, X[1:], n_centers=m)
            tp = time.perf_counter() - t
            fits = []
            for i in range(3):  # a new sigma each time: no cached Nystrom features
                t = time.perf_counter()
                model = prob.fit(gamma, sigma * (1.0 + 1e-9 * i))
                fits.append(time.perf_counter() - t)
            e = nrmse(Xt, simulate(model, Xt[0], Ut))
            name = "dense dual" if m is None else f"Nystrom M={m}"
            mt = np.median(time_matrices(model, 3000)) * 1e6
            if m is not None:
                targets.append(Target(f"matrices() of {name}, N={n}", float(mt), TARGET_MATRICES_US, "us",
                                      basis="median of 3000 calls"))
            print(f"{name:>22s} {n:6d} {tp:8.3f} {np.median(fits):8.3f}  {e[0]:6.3f} {e[1]:6.3f} {e[2]:6.3f}"
                  f"          median {mt:6.1f} us")
    if a.trials > 0:
        from controllers_fmu.lpv.search import optimize_hyperparameters

        n = sorted(a.n)[len(a.n) // 2]
        U = syn.aprbs(n, seed=a.seed)
        X = syn.simulate_true(U, noise_std=0.01, seed=a.seed + 1)
        Uv = syn.aprbs(600, seed=a.seed + 50)
        Xv = syn.simulate_true(Uv)
        for m in [None, sorted(a.m)[len(a.m) // 2]]:
            prob = LpvProblem(X[:-1], U, X[1:], n_centers=m)
            r = optimize_hyperparameters(prob, [(Xv, Uv)], n_trials=a.trials, seed=a.seed)
            per = [h["seconds"] for h in r.history]
            print(f"BO {a.trials} trials, N={n}, {'dense' if m is None else f'Nystrom M={m}'}: "
                  f"total {r.seconds:.1f} s, "
                  f"per trial median {np.median(per):.3f} s p99 {np.percentile(per, 99):.3f} s; best J {r.value:.3g}"
                  f" at trial {r.model.meta['hyperparameter_search']['best_trial']}")
    if a.artifact:
        model = SvmLpvModel.load(a.artifact)
        ts = time_matrices(model)
        rows = "basis functions" if model.basis == "chebyshev" else "centres"
        print(f"artifact {a.artifact} ({model.n_centers} {rows}, {model.basis}) matrices(): {_stats(ts)}")
        targets.append(Target(f"matrices() of {a.artifact}", float(np.median(ts)) * 1e6, TARGET_MATRICES_US, "us",
                              basis=f"median of {len(ts)} calls"))
    return verdict(targets, a)


if __name__ == "__main__":
    raise SystemExit(main())
