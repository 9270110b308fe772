"""Per-cycle cost of ``EngineModel.step`` (pure-Python plant core): prints median and p99; beside it the C
plant the pipeline's loops run on (``cosim.sim.fmu_plant``: EnginePlantNative.fmu in this process, and its
steady state) over the same inputs, with their ratio and whether every output was the same.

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


def bench(cycles: int, noise: bool, plant: object = None,
          outputs: list | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Wall and thread-CPU seconds per ``step`` call (after a 200-cycle warm-up) of ``plant`` (default the
    Python core); each step's outputs appended to ``outputs`` when given."""
    m = plant if plant is not None else EngineModel(noise=NoiseParams(enabled=noise), seed=0)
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
        y = m.step(f, s, v, 1500.0)
        t[k] = pc() - t0
        c[k] = tc() - c0
        if outputs is not None:
            outputs.append(y)
    return t, c


POINTS = [(f, s) for f in (10.0, 30.0, 50.0, 70.0) for s in (-2.0, 4.0, 11.0)]  #: steady states at 85 % VGT


def steady_states(fn: object) -> tuple[float, list]:
    """Mean seconds per steady state of ``fn`` over :data:`POINTS`, and the results."""
    t0 = time.perf_counter()
    res = [fn(f, s, 85.0, 1500.0) for f, s in POINTS]
    return (time.perf_counter() - t0) / len(POINTS), res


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
    py_out: list = []  # the Python core's outputs, held against the C plant's below
    t, c = bench(a.cycles, a.noise, outputs=py_out)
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
    t_ss, ss = steady_states(steady_state)
    print(f"steady_state: {t_ss * 1e3:.1f} ms per operating point (mean of {len(POINTS)})")
    from cosim.sim.fmu_plant import FmuPlant, native_plant_fmu
    from cosim.sim.fmu_plant import steady_state as c_steady_state

    fmu = native_plant_fmu()
    if fmu is None or a.noise:
        print("C plant: not run (no C compiler, no binary of this platform, or --noise: its noise is its own)")
    else:
        c_out: list = []
        tn, cn = bench(a.cycles, False, FmuPlant(fmu), c_out)
        tn, cn = tn * 1e3, cn * 1e3
        print(f"C plant in this process (cosim.sim.fmu_plant.FmuPlant.step, EnginePlantNative.fmu, {a.cycles} cycles):")
        print(f"  wall: median {np.median(tn) * 1e3:.1f} us   p99 {np.percentile(tn, 99) * 1e3:.1f} us   thread CPU "
              f"median {np.median(cn) * 1e3:.1f} us; x{np.median(t) / np.median(tn):.0f} faster than the Python "
              f"core's median; every output of every step the same: {'yes' if py_out == c_out else 'NO'}")
        c_steady_state(*POINTS[0], 85.0, 1500.0)  # loads the binary's steady-state function once
        tc_ss, css = steady_states(c_steady_state)
        same = all(dict(a_) == dict(b_) and a_.cycles == b_.cycles for a_, b_ in zip(ss, css, strict=True))
        print(f"C steady state (cosim.sim.fmu_plant.steady_state): {tc_ss * 1e3:.2f} ms per operating point, "
              f"x{t_ss / tc_ss:.0f} faster; the same results: {'yes' if same else 'NO'}")
    return verdict([Target("EngineModel.step wall median", float(np.median(t)), TARGET_MS, "ms",
                           basis=f"{a.cycles} cycles")], a)


if __name__ == "__main__":
    raise SystemExit(main())
