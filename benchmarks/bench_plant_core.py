"""Per-cycle cost of ``EngineModel.step`` (pure-Python plant core): prints median and p99.

Usage: ``python benchmarks/bench_plant_core.py [--cycles N] [--noise] [--profile] [--check]``.
Inputs follow a random-walk excitation over the paper's box (FQ 10-80 mg,
SOI -2..11, VGT 70-100 %) at 1500 rpm, one engine cycle per step.
Target: <= 0.5 ms per cycle on the project's 2-core machine;
``--check`` exits with status 1 when the wall-clock median over ``--cycles``
(default 20000) misses it (see benchmarks/_targets.py).
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _targets import Target, add_check_options, verdict  # noqa: E402

from fmus.engine import EngineModel, NoiseParams, steady_state  # noqa: E402

TARGET_MS = 0.5  #: per-cycle target of the core


def inputs(n: int, seed: int = 0) -> np.ndarray:
    """Random-walk inputs (FQ, SOI, VGT) held inside the MPC box."""
    rng = np.random.default_rng(seed)
    lo = np.array([10.0, -2.0, 70.0])
    hi = np.array([80.0, 11.0, 100.0])
    u = np.empty((n, 3))
    x = np.array([40.0, 2.0, 85.0])
    for k in range(n):
        if k % 20 == 0:
            x = lo + rng.random(3) * (hi - lo)
        u[k] = x
    return u


def bench(cycles: int, noise: bool) -> tuple[np.ndarray, np.ndarray]:
    """Wall and thread-CPU seconds per ``step`` call (after a 200-cycle warm-up)."""
    m = EngineModel(noise=NoiseParams(enabled=noise), seed=0)
    u = inputs(cycles + 200).tolist()
    for f, s, v in u[:200]:
        m.step(f, s, v, 1500.0)
    t = np.empty(cycles)
    c = np.empty(cycles)
    pc = time.perf_counter
    tc = time.thread_time
    for k, (f, s, v) in enumerate(u[200:]):
        c0 = tc()
        t0 = pc()
        m.step(f, s, v, 1500.0)
        t[k] = pc() - t0
        c[k] = tc() - c0
    return t, c


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=20000)
    ap.add_argument("--noise", action="store_true")
    ap.add_argument("--profile", action="store_true")
    add_check_options(ap)
    a = ap.parse_args(argv)
    if a.profile:
        pr = cProfile.Profile()
        pr.enable()
        bench(min(a.cycles, 5000), a.noise)  # profile run
        pr.disable()
        pstats.Stats(pr).sort_stats("tottime").print_stats(12)
    t, c = bench(a.cycles, a.noise)
    t, c = t * 1e3, c * 1e3
    print(f"EngineModel.step ({a.cycles} cycles, noise={'on' if a.noise else 'off'}, 1500 rpm):")
    print(
        f"  wall: median {np.median(t):.3f} ms   p99 {np.percentile(t, 99):.3f} ms   "
        f"mean {t.mean():.3f} ms   max {t.max():.3f} ms   (target <= {TARGET_MS:g} ms)"
    )
    print(
        f"  thread CPU: median {np.median(c):.3f} ms   p99 {np.percentile(c, 99):.3f} ms "
        "(insensitive to other processes on the machine)"
    )
    print(f"  load average at end: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    t0 = time.perf_counter()
    k = 0
    for f in (10.0, 30.0, 50.0, 70.0):
        for s in (-2.0, 4.0, 11.0):
            steady_state(f, s, 85.0, 1500.0)
            k += 1
    print(
        f"steady_state: {(time.perf_counter() - t0) / k * 1e3:.1f} ms per operating point (mean of {k})"
    )
    return verdict([Target("EngineModel.step wall median", float(np.median(t)), TARGET_MS, "ms",
                           basis=f"{a.cycles} cycles")], a)


if __name__ == "__main__":
    raise SystemExit(main())
