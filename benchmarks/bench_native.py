"""Per-cycle time of the native FMUs (EnginePlantNative, BenchmarkECUNative, LpvMPCNative, LinearMPCNative,
ImitationMPCNative) against their Python twins, on the closed-loop cycles of ``benchmarks/bench_speed.py``,
in one run.

    python benchmarks/bench_native.py [--cycles 20000] [--python-cycles 2000] [--instructions N] [--check]
                                      [--json PATH]

1. The cycles: the LPV-MPC core in closed loop with the plant core (``fmus.engine.EngineModel``, no
   noise) at 1500 rpm on a random step torque reference (60-350 N*m, each level held 60-160
   cycles), as bench_speed.py; every cycle's plant inputs (the commands) and controller inputs
   (the measurements) are recorded.
2. EnginePlantNative's core in a C loop: the model's step function (fmu_common/native/
   engine_model.c, as built into the FMU, ``cc -O2``) over the recorded plant inputs, each call
   timed with the monotonic clock, in 5 passes (each from the initial state; every pass's median
   is printed, the figures are those of the pass with the lowest median); the Python core
   ``EngineModel.step`` over the same inputs.
3. The controllers' cores on the recorded measurements: LpvMPCNative, LinearMPCNative and
   ImitationMPCNative (the model step functions, ``mpc_model.c`` / ``imitation_model.c`` with their
   FMU's sources) in the same C loop, and the Python cores ``LpvMpc.step`` and ``LinearMpc.step``; the
   LPV-MPC and the imitation also on the same loop at 1200 rpm. The row the paper's claim is about:
   the native imitation against the native LPV-MPC (the ratio of their medians, and of their means),
   beside the paper's 50x (1500 rpm) and 77x (1200 rpm), MATLAB against MATLAB.
4. Through fmpy (setReal, then doStep alone timed, then getReal): EnginePlantNative.fmu and
   EnginePlant.fmu over the plant inputs, BenchmarkECUNative.fmu, BenchmarkECU.fmu, LpvMPCNative.fmu,
   LinearMPCNative.fmu and LpvMPC.fmu over the measurements. The FMUs are built when missing
   (``python -m cosim build``).

5. ``--instructions N``: the instructions per step of each native core (EnginePlantNative, LpvMPCNative,
   LinearMPCNative, ImitationMPCNative) over the first N cycles, counted by valgrind's callgrind around
   each step in the same C loop: median, mean, p99.9 and worst per cycle. A count does not depend on the
   machine's load; it does depend on the instruction set the own math dispatches to (AVX2 or scalar).
   With it, the LPV-MPC's worst case per cycle as a bound (:func:`lpv_worst_case`): the caps' most model
   evaluations and QPs a cycle times the most instructions one costs on these cycles.

Each native figure is printed with its ratio to the Python twin measured in the same run.
``--check`` exits 1 when a target is missed: EnginePlantNative core <= 2 us per cycle (median, C
loop), EnginePlantNative doStep via fmpy <= 6 us, BenchmarkECUNative doStep via fmpy <= 3 us
(medians); LpvMPCNative core <= 10 us median and <= 50 us p99.9 (C loop), its doStep via fmpy
<= 15 us (median); LinearMPCNative core <= 3 us (median, C loop). Wall-clock figures on a shared
machine include the time other processes take the CPU (the load average is printed).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _targets import Target, add_check_options, verdict  # noqa: E402
from bench_speed import fmt, stats  # noqa: E402

from cosim.fmubuild.build import build_any, c_compiler  # noqa: E402
from fmu_common.signals import CONTROLLER_INPUTS, CONTROLLER_OUTPUTS, PLANT_INPUTS  # noqa: E402

ART = ROOT / "controllers_fmu" / "artifacts"
#: the C loop over the model's step function (compiled with the FMU's own sources)
HARNESS = r"""
#define _POSIX_C_SOURCE 200809L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "fmu_model.h"
#include "fmu_vars.h"
#ifdef IMPC_COUNT /* instructions per step: callgrind counts from the zeroing to the dump, the step alone */
#include <valgrind/callgrind.h>
#define COUNT_START CALLGRIND_ZERO_STATS
#define COUNT_STOP CALLGRIND_DUMP_STATS
#else
#define COUNT_START
#define COUNT_STOP
#endif
static double ns(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec * 1e9 + t.tv_nsec; }
int main(int argc, char **argv) {
    const unsigned in[NIN] = IN_VRS;
    FILE *f = fopen(argv[1], "rb");
    fseek(f, 0, SEEK_END);
    long n = ftell(f) / (NIN * sizeof(double));
    rewind(f);
    double *u = malloc(n * NIN * sizeof(double)), *per = malloc(n * sizeof(double)), vals[FMU_N_VARS], sink = 0.0;
    if (fread(u, sizeof(double), n * NIN, f) != (size_t)(n * NIN)) return 1;
    fclose(f);
    void *data = calloc(1, FMU_MODEL.data_size);
    for (unsigned i = 0; i < FMU_MODEL.n_vars; i++) vals[i] = FMU_MODEL.vars[i].start;
    FMU_MODEL.start(data, vals);
    if (FMU_MODEL.init(data, vals, NULL) != 0) return 2;
    for (long k = 0; k < n; k++) {
        for (int j = 0; j < NIN; j++) vals[in[j]] = u[NIN * k + j];
        const double h = 120.0 / vals[VR_speed_rpm], t0 = ns();
        COUNT_START;
        FMU_MODEL.step(data, vals, k * h, h, NULL);
        COUNT_STOP;
        per[k] = ns() - t0;
        sink += vals[SINK];
    }
    f = fopen(argv[2], "wb");
    fwrite(per, sizeof(double), n, f);
    fclose(f);
    printf("%ld %.17g\n", n, sink);
    return 0;
}
"""
#: the C loops: FMU -> (its model's C file, the inputs of a row in order, the output summed so that the
#: compiler keeps every step)
C_LOOPS = {
    "EnginePlantNative": ("engine_model.c", PLANT_INPUTS, "torque_Nm"),
    "LpvMPCNative": ("mpc_model.c", CONTROLLER_INPUTS, "fuel_mg"),
    "LinearMPCNative": ("mpc_model.c", CONTROLLER_INPUTS, "fuel_mg"),
    "ImitationMPCNative": ("imitation_model.c", CONTROLLER_INPUTS, "fuel_mg"),
}


def closed_loop_cycles(n: int, seed: int, speed: float) -> tuple[np.ndarray, np.ndarray]:
    """(plant inputs (n, 4), controller inputs (n, 5)) of the LPV-MPC + plant core loop."""
    from controllers_fmu.base import Measurement
    from controllers_fmu.lpv import SvmLpvModel
    from controllers_fmu.mpc import LpvMpc, MpcConfig
    from cosim.sim.signals_gen import random_steps
    from fmus.engine import EngineModel

    ctrl = LpvMpc(SvmLpvModel.load(ART / "svm_lpv_1500rpm.npz"), MpcConfig())
    plant = EngineModel()
    refs = random_steps(n, seed, 60.0, 350.0, 60, 160)
    u = (*ctrl.u_prev.tolist(), speed)
    y = plant.step(*u)
    pin, cin = np.empty((n, 4)), np.empty((n, 5))
    for k, r in enumerate(refs.tolist()):
        cin[k] = (r, y["torque_Nm"], y["p_man_kPa"], y["nox_ppm"], speed)
        c = ctrl.step(Measurement(*cin[k]))
        pin[k] = (c.fuel_mg, c.soi_deg_atdc, c.vgt_pct_open, speed)
        y = plant.step(*pin[k])
    return pin, cin


def _harness(fmu: Path, work: Path, count: bool = False) -> Path:
    """The C loop of a native FMU's model step function (:data:`HARNESS`, :data:`C_LOOPS`), compiled from the
    FMU's own sources (``cc -O2``) into ``work/<name>``; ``count``: with callgrind's client requests around
    each step (:func:`count_c_core`)."""
    name = fmu.stem
    model_c, ins, sink = C_LOOPS[name]
    src = work / name
    with zipfile.ZipFile(fmu) as z:
        for member in z.namelist():
            if member.startswith("sources/") and not member.endswith("/"):
                (src / member[len("sources/"):]).parent.mkdir(parents=True, exist_ok=True)
                (src / member[len("sources/"):]).write_bytes(z.read(member))
    (src / "harness.c").write_text(HARNESS)
    exe = src / ("harness_count" if count else "harness")
    top = sorted(str(p) for p in src.glob("*.c") if p.name != "harness.c")
    defs = [f"-DNIN={len(ins)}", "-DIN_VRS={" + ",".join(f"VR_{v}" for v in ins) + "}", f"-DSINK=VR_{sink}"]
    defs += ["-DIMPC_COUNT"] if count else []
    assert any(t.endswith(model_c) for t in top), f"{name}: {model_c} not among its sources"
    subprocess.run([c_compiler(), "-std=c99", "-O2", *defs, "-I", str(src), "-o", str(exe), str(src / "harness.c"),
                    *top, "-lm"], check=True)
    return exe


def count_c_core(fmu: Path, rows: np.ndarray, work: Path) -> dict[str, float]:
    """Instructions per step of a native FMU's model step function over ``rows``, counted by valgrind's
    callgrind (the harness zeroes the count before each step and dumps it after: the step alone, its own
    math included, whatever the machine's load): median, mean, p99.9 and worst per cycle, and the worst
    cycle's index. The same build flags as the timed loop (``cc -O2``), run on this CPU's instruction set."""
    import shutil

    if shutil.which("valgrind") is None:
        raise SystemExit("bench_native --instructions: valgrind is needed (apt-get install valgrind)")
    exe = _harness(fmu, work, count=True)
    src = exe.parent
    rows.astype(np.float64).tofile(src / "in.bin")
    out = src / "cg"
    out.mkdir(exist_ok=True)
    subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}/cg.%p", str(exe), str(src / "in.bin"),
                    str(src / "out.bin")], check=True, capture_output=True)
    dumps = sorted((p for p in out.iterdir() if p.name.count(".") == 2), key=lambda p: int(p.name.rsplit(".", 1)[1]))
    counts = []
    for p in dumps:
        for line in p.read_text().splitlines():
            if line.startswith("summary:") or line.startswith("totals:"):
                counts.append(int(line.split()[1]))
                break
    x = np.array(counts, dtype=np.float64)
    if len(x) != len(rows):
        raise RuntimeError(f"{fmu.stem}: {len(x)} callgrind dumps for {len(rows)} steps")
    return {"median": float(np.median(x)), "mean": float(x.mean()), "p99.9": float(np.percentile(x, 99.9)),
            "max": float(x.max()), "worst_cycle": int(np.argmax(x)), "cycles": int(len(x)), "per_cycle": x.tolist()}


def lpv_worst_case(counts: np.ndarray, cin: np.ndarray, ns_per_instruction: float) -> dict[str, float]:
    """The LPV-MPC's worst case per cycle as a bound: the caps' most model evaluations and QPs in a cycle
    times the most instructions one costs on these cycles.

    The caps (``LpvMpc._run`` and ``_globalise``, the same in ``mpc_core.c``): at most three SQP runs a
    cycle (the first and at most two second starts), each with at most ``max_iterations + 1`` QPs (the cap
    and one second-order correction) and ``max_iterations + 5`` model evaluations (the first, one per QP
    and at most four merit rejections). The unit costs come from the callgrind counts ``counts`` of the
    native core on ``cin`` and the Python twin's evaluations and QPs on the same cycles (the twins take the
    same iterations): an evaluation (with its linearisation and the cycle's fixed work) costs at most the
    worst cycle that needed one evaluation and no QP, ``c_e``; a QP (with the Newton term and what else it
    adds) at most ``c_q``, the largest (count - evaluations c_e) / QPs of the cycles with QPs. The bound
    is ``E_max c_e + Q_max c_q`` instructions, and in time at ``ns_per_instruction`` (the median over the
    counted cycles of the timed C loop's time of a cycle over its instructions). A QP's daqp iterations are bounded only
    by daqp's ``iter_limit``: ``c_q`` is the most these cycles took, not a proof for every QP."""
    from controllers_fmu.base import Measurement

    ctrl = _python_mpc("lpv")
    n_eval = [0]
    evaluate = ctrl._evaluate  # type: ignore[attr-defined]

    def counted(*a, **k):
        n_eval[0] += 1
        return evaluate(*a, **k)

    ctrl._evaluate = counted  # type: ignore[attr-defined]
    evals, qps = np.empty(len(cin)), np.empty(len(cin))
    for k, x in enumerate(cin.tolist()):
        n_eval[0] = 0
        qps[k] = ctrl.step(Measurement(*x)).diagnostics["iterations"]  # type: ignore[attr-defined]
        evals[k] = n_eval[0]
    settled = (qps == 0) & (evals == 1)
    if not settled.any():
        raise ValueError("lpv_worst_case: no counted cycle took one evaluation and no QP (count more cycles)")
    c_e = float(counts[settled].max())
    busy = qps > 0
    c_q = float(max(0.0, ((counts[busy] - evals[busy] * c_e) / qps[busy]).max())) if busy.any() else 0.0
    cap = ctrl.cfg.max_iterations  # type: ignore[attr-defined]
    e_max, q_max = 3 * (cap + 5), 3 * (cap + 1)
    bound = e_max * c_e + q_max * c_q
    return {"cap": cap, "c_e": c_e, "c_q": c_q, "e_max": e_max, "q_max": q_max, "bound": bound,
            "bound_us": bound * ns_per_instruction * 1e-3, "ns_per_instruction": ns_per_instruction,
            "evals_max": float(evals.max()), "qps_max": float(qps.max()), "settled_cycles": int(settled.sum()),
            "worst_measured": float(counts.max())}


def time_c_core(fmu: Path, rows: np.ndarray, work: Path, passes: int = 5,
                keep: dict[str, np.ndarray] | None = None) -> dict[str, float]:
    """A native FMU's model step function in a C loop over ``rows`` (its inputs, :data:`C_LOOPS`), compiled
    from the FMU's own sources (``cc -O2``): per-call wall time [us] of the pass (of ``passes``, each over
    all of ``rows`` from the initial state) with the lowest median; ``keep``: that pass's time per cycle
    [us] stored under the FMU's name."""
    name = fmu.stem
    exe = _harness(fmu, work)
    src = exe.parent
    rows.astype(np.float64).tofile(src / "in.bin")
    runs, per = [], []
    for _ in range(passes):  # a pass takes ~50 ms: a burst of other load can take one whole
        subprocess.run([str(exe), str(src / "in.bin"), str(src / "out.bin")], check=True, capture_output=True)
        per.append(np.fromfile(src / "out.bin", dtype=np.float64) * 1e-3)
        runs.append(stats(per[-1]))
    print(f"{name} core (C loop), median of each pass [us]: " + " ".join(f"{r['median']:.2f}" for r in runs))
    best = min(range(passes), key=lambda i: runs[i]["median"])
    if keep is not None:
        keep[name] = per[best]
    return runs[best]


def time_mpc_core(core: object, cin: np.ndarray) -> dict[str, float]:
    """A Python MPC core's ``step`` over the recorded measurements (its own memory carried on) [us]."""
    from controllers_fmu.base import Measurement

    per = np.empty(len(cin))
    pc = time.perf_counter_ns
    gc.collect()
    for k, x in enumerate(cin.tolist()):
        m = Measurement(*x)
        t0 = pc()
        core.step(m)  # type: ignore[attr-defined]
        per[k] = pc() - t0
    return stats(per * 1e-3)


def _python_mpc(kind: str) -> object:
    """A fresh Python MPC core on the shipped model (the twin of the native one)."""
    from controllers_fmu.lpv import ArxModel, SvmLpvModel
    from controllers_fmu.mpc import LinearMpc, LpvMpc, MpcConfig

    if kind == "lpv":
        return LpvMpc(SvmLpvModel.load(ART / "svm_lpv_1500rpm.npz"), MpcConfig())
    return LinearMpc(ArxModel.load(ART / "arx_1500rpm.npz"), MpcConfig())


def time_py_core(pin: np.ndarray) -> dict[str, float]:
    from fmus.engine import EngineModel

    m = EngineModel()
    per = np.empty(len(pin))
    pc = time.perf_counter_ns
    gc.collect()
    for k, u in enumerate(pin.tolist()):
        t0 = pc()
        m.step(*u)
        per[k] = pc() - t0
    return stats(per * 1e-3)


def time_fmu(path: Path, rows: np.ndarray, names: tuple[str, ...], outs: tuple[str, ...], plant: bool,
             ) -> dict[str, float]:
    """doStep alone through fmpy (setReal before, getReal after, untimed) [us]."""
    from cosim.sim.master import FmuInstance

    inst = FmuInstance("x", path)
    inst.initialize(0.0)
    vin, vout = [inst.vr(v) for v in names], [inst.vr(v) for v in outs]
    fmu, pc = inst.fmu, time.perf_counter_ns
    per = np.empty(len(rows))
    t = 0.0
    gc.collect()
    for k, r in enumerate(rows.tolist()):
        h = 120.0 / r[-1] if plant else 0.08
        fmu.setReal(vin, r)
        t0 = pc()
        fmu.doStep(t, h)
        per[k] = pc() - t0
        fmu.getReal(vout)
        t += h
    inst.close()
    return stats(per * 1e-3)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=20_000, help="closed-loop cycles for the native figures")
    ap.add_argument("--python-cycles", type=int, default=2000, help="cycles for the Python twins (the first ones)")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None, help="write the figures here")
    ap.add_argument("--instructions", type=int, default=0, metavar="N",
                    help="also count the instructions per step of each native core over the first N cycles "
                         "(valgrind's callgrind; median and worst per cycle: the figure an ECU budget needs)")
    add_check_options(ap)
    args = ap.parse_args(argv)
    if c_compiler() is None:
        print("bench_native: no C compiler: the native FMUs cannot be built", file=sys.stderr)
        return 2
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs; {args.cycles} closed-loop cycles "
          f"(LPV-MPC + plant core, 1500 rpm, seed {args.seed})")
    pin, cin = closed_loop_cycles(args.cycles, args.seed, 1500.0)
    _pin12, cin12 = closed_loop_cycles(args.cycles, args.seed, 1200.0)
    npy = min(args.python_cycles, args.cycles)
    fmus = {n: build_any(n) for n in ("EnginePlantNative", "EnginePlant", "BenchmarkECUNative", "BenchmarkECU",
                                      "LpvMPCNative", "LinearMPCNative", "ImitationMPCNative", "LpvMPC")}
    res = {}
    with tempfile.TemporaryDirectory(prefix="bench_native_") as tmp:
        res["EnginePlantNative core (C loop)"] = time_c_core(fmus["EnginePlantNative"], pin, Path(tmp))
        per_cycle: dict[str, np.ndarray] = {}
        for name in ("LpvMPCNative", "LinearMPCNative", "ImitationMPCNative"):
            res[f"{name} core (C loop)"] = time_c_core(fmus[name], cin, Path(tmp), keep=per_cycle)
        os.makedirs(Path(tmp) / "1200", exist_ok=True)
        for name in ("LpvMPCNative", "ImitationMPCNative"):
            res[f"{name} core (C loop, 1200 rpm)"] = time_c_core(fmus[name], cin12, Path(tmp) / "1200")
        instr = {}
        if args.instructions > 0:
            n_i = min(args.instructions, args.cycles)
            os.makedirs(Path(tmp) / "count", exist_ok=True)
            for name, rows in (("EnginePlantNative", pin), ("LpvMPCNative", cin), ("LinearMPCNative", cin),
                               ("ImitationMPCNative", cin)):
                instr[name] = count_c_core(fmus[name], rows[:n_i], Path(tmp) / "count")
            print(f"instructions per step (callgrind, the first {n_i} of the cycles above, this CPU's instruction "
                  "set; independent of the load):")
            for name, c in instr.items():
                print(f"  {name:20s} median {c['median']:12,.0f}  mean {c['mean']:12,.0f}  p99.9 {c['p99.9']:12,.0f}"
                      f"  worst {c['max']:12,.0f} (cycle {c['worst_cycle']})")
            counts = np.array(instr["LpvMPCNative"]["per_cycle"])
            # ns per instruction: the median over the counted cycles of each cycle's time over its count (a
            # cycle that another process pre-empted is an outlier there, not in a sum)
            t_lpv = float(np.median(per_cycle["LpvMPCNative"][:n_i] * 1e3 / counts))
            wc = lpv_worst_case(counts, cin[:n_i], t_lpv)
            instr["LpvMPCNative"]["worst_case_bound"] = wc
            print(f"LpvMPCNative worst case per cycle, a bound (the caps: at most {wc['e_max']} model evaluations and "
                  f"{wc['q_max']} QPs a cycle, max_iterations {wc['cap']}): an evaluation at most {wc['c_e']:,.0f} "
                  f"instructions (the worst of the {wc['settled_cycles']} cycles with one evaluation and no QP), a QP "
                  f"at most {wc['c_q']:,.0f} more; bound {wc['bound']:,.0f} instructions, "
                  f"{wc['bound_us']:.0f} us at the core's {wc['ns_per_instruction']:.3f} ns per instruction "
                  "(median over those cycles) "
                  f"(these cycles: at most {wc['evals_max']:.0f} evaluations and {wc['qps_max']:.0f} QPs, worst "
                  f"{wc['worst_measured']:,.0f} instructions)")
            for c in instr.values():
                c.pop("per_cycle")
    res["EngineModel.step (Python core)"] = time_py_core(pin[:npy])
    res["LpvMpc.step (Python core)"] = time_mpc_core(_python_mpc("lpv"), cin)
    res["LinearMpc.step (Python core)"] = time_mpc_core(_python_mpc("linear"), cin)
    res["EnginePlantNative.fmu doStep"] = time_fmu(fmus["EnginePlantNative"], pin, PLANT_INPUTS, ("torque_Nm",), True)
    res["EnginePlant.fmu doStep"] = time_fmu(fmus["EnginePlant"], pin[:npy], PLANT_INPUTS, ("torque_Nm",), True)
    for name in ("BenchmarkECUNative", "BenchmarkECU", "LpvMPCNative", "LinearMPCNative", "LpvMPC"):
        rows = cin if name.endswith("Native") else cin[:npy]
        res[f"{name}.fmu doStep"] = time_fmu(fmus[name], rows, CONTROLLER_INPUTS, CONTROLLER_OUTPUTS, False)
    for name, s in res.items():
        print(f"{name:42s} {fmt(s)}")
    pairs = (("EnginePlantNative core (C loop)", "EngineModel.step (Python core)"),
             ("LpvMPCNative core (C loop)", "LpvMpc.step (Python core)"),
             ("LinearMPCNative core (C loop)", "LinearMpc.step (Python core)"),
             ("EnginePlantNative.fmu doStep", "EnginePlant.fmu doStep"),
             ("BenchmarkECUNative.fmu doStep", "BenchmarkECU.fmu doStep"),
             ("LpvMPCNative.fmu doStep", "LpvMPC.fmu doStep"))
    ratios = {}
    for nat, py in pairs:
        ratios[nat] = res[py]["median"] / res[nat]["median"]
        print(f"{nat}: {ratios[nat]:.1f}x faster than {py} (medians, this run)")
    # the paper's deployment claim: the imitation network against the LPV-MPC it replaces, both native
    paper = {"1500 rpm": ("", 50.0), "1200 rpm": (", 1200 rpm", 77.0)}
    claim = {}
    for label, (tag, fig) in paper.items():
        lpv, imi = res[f"LpvMPCNative core (C loop{tag})"], res[f"ImitationMPCNative core (C loop{tag})"]
        claim[label] = {"median": lpv["median"] / imi["median"], "mean": lpv["mean"] / imi["mean"], "paper": fig}
        print(f"native imitation vs native LPV-MPC at {label}: {claim[label]['median']:.1f}x (medians), "
              f"{claim[label]['mean']:.1f}x (means); the paper: {fig:.0f}x (MATLAB against MATLAB)")
    if args.json:
        args.json.write_text(json.dumps({"figures_us": res, "speedup_median": ratios, "imitation_vs_lpv": claim,
                                         "instructions_per_step": instr,
                                         "cycles": args.cycles, "python_cycles": npy, "seed": args.seed},
                                        indent=2) + "\n")
    targets = [
        Target("EnginePlantNative core, C loop, median", res["EnginePlantNative core (C loop)"]["median"], 2.0,
               "us", basis=f"{args.cycles} cycles"),
        Target("EnginePlantNative.fmu doStep via fmpy, median", res["EnginePlantNative.fmu doStep"]["median"], 6.0,
               "us", basis=f"{args.cycles} cycles"),
        Target("BenchmarkECUNative.fmu doStep via fmpy, median", res["BenchmarkECUNative.fmu doStep"]["median"],
               3.0, "us", basis=f"{args.cycles} cycles"),
        Target("LpvMPCNative core, C loop, median", res["LpvMPCNative core (C loop)"]["median"], 10.0, "us",
               basis=f"{args.cycles} cycles"),
        Target("LpvMPCNative core, C loop, p99.9", res["LpvMPCNative core (C loop)"]["p99.9"], 50.0, "us",
               basis=f"{args.cycles} cycles"),
        Target("LpvMPCNative.fmu doStep via fmpy, median", res["LpvMPCNative.fmu doStep"]["median"], 15.0, "us",
               basis=f"{args.cycles} cycles"),
        Target("LinearMPCNative core, C loop, median", res["LinearMPCNative core (C loop)"]["median"], 3.0, "us",
               basis=f"{args.cycles} cycles"),
    ]
    return verdict(targets, args)


if __name__ == "__main__":
    raise SystemExit(main())
