"""``python -m cosim compare``: the main job, the paper's closed-loop comparison.

On the shipped default artifacts (benchmark maps, ARX and SVM-LPV models,
the trained imitation network) it builds the FMUs if needed, runs BM, LMPC,
LPV-MPC and the imitative LPV-MPC in closed loop with EnginePlant.fmu at 1500
and 1200 rpm on an unseen random step torque reference (the same reference
for every controller), prints the paper's results table beside the paper's
numbers and writes the figures, the data and a Markdown report into
``results/compare/``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .build import NATIVE, SPECS, c_compiler, ensure_built, missing_inputs
from .executor import make_executor, run_scenarios
from .metrics import relative_to_benchmark, summary
from .paper import PAPER_NRMSE, PAPER_TABLE
from .plots import six_panel
from .scenario import TRANSIENT_SPEED, closed_loop

#: controller label -> FMU name
CONTROLLERS: dict[str, str] = {
    "BM": "BenchmarkECU",
    "LMPC": "LinearMPC",
    "LPV-MPC": "LpvMPC",
    "Imitative LPV-MPC": "ImitationMPC",
    "Imitative LPV-MPC (C)": "ImitationMPCNative",
}
#: The full-range controllers (issue 16): the LPV-MPC on the SVM-LPV model with speed in its
#: scheduling vector, and the imitation network trained on that LPV-MPC.
FULL_RANGE: dict[str, tuple[str, dict[str, Any]]] = {
    "LPV-MPC (full range)": ("LpvMPC", {"model": "svm_lpv_full_range"}),
    "Imitative LPV-MPC (full range)": ("ImitationMPC", {"network": "imitation_lstm_full_range"}),
}
#: Extra runs shown beside the main four: label -> (FMU, parameters). The README argues the
#: default weights from these rows: the paper's fuel weight taken literally (raw units), and
#: the alternative of raising the torque weight instead of lowering the fuel weight; then the
#: full-range controllers.
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "LPV-MPC, paper w_fuel=0.06": ("LpvMPC", {"w_fuel": 0.06}),
    "LPV-MPC, paper w_fuel=0.06, w_T=1.0": ("LpvMPC", {"w_fuel": 0.06, "w_torque": 1.0}),
    **FULL_RANGE,
}
#: Controllers of the transient speed-and-load table (the C network equals the numpy one).
TRANSIENT_RUNS: tuple[str, ...] = ("BM", "LMPC", "LPV-MPC", "LPV-MPC (full range)", "Imitative LPV-MPC",
                                   "Imitative LPV-MPC (full range)")
TRANSIENT_CYCLES = 3000
TRANSIENT = "transient"  #: the key of the transient speed-and-load runs
SPEEDS_RPM: tuple[float, ...] = (1500.0, 1200.0)
#: The seed of the evaluation torque reference; no identification or training run uses it.
UNSEEN_SEED = 20221
N_CYCLES = 1200



def available_controllers(wanted: list[str] | None = None) -> dict[str, str]:
    """Controllers whose FMU can be built (code and artifacts present); warns about the rest."""
    out = {}
    for label, fmu in CONTROLLERS.items():
        if wanted and label not in wanted and fmu not in wanted:
            continue
        miss = missing_inputs(SPECS.get(fmu, SPECS["ImitationMPC"]))
        if fmu in NATIVE and c_compiler() is None:
            miss = [*miss, "a C compiler (cc/gcc/clang)"]
        if miss:
            print(f"warning: {label} ({fmu}.fmu) skipped: missing {', '.join(miss)}", file=sys.stderr)
        else:
            out[label] = fmu
    return out


def run_comparison(
    speeds: tuple[float, ...] = SPEEDS_RPM,
    controllers: dict[str, str] | None = None,
    n_cycles: int = N_CYCLES,
    seed: int = UNSEEN_SEED,
    executor: str = "processes",
    address: str | None = None,
    plant_parameters: dict[str, Any] | None = None,
    progress: bool = True,
    fmu_dir: Path | None = None,
    variants: dict[str, tuple[str, dict[str, Any]]] | None = None,
    transient_cycles: int = 0,
) -> dict[float | str, dict[str, Any]]:
    """Run every controller at every speed; return {speed: {label: Result}}.

    ``transient_cycles > 0`` adds the transient speed-and-load scenario (key ``"transient"``:
    :data:`cosim.scenario.TRANSIENT_SPEED` and the same random step torque reference) for the
    controllers of :data:`TRANSIENT_RUNS`.

    FMUs come from ``fmu_dir`` when given (``<name>.fmu``), else the project's
    default build (built from the shipped artifacts if needed)."""
    controllers = controllers or available_controllers()
    if "BM" not in controllers:
        raise RuntimeError("the benchmark controller (BenchmarkECU) is needed for the relative table")
    variants = {} if variants is None else {k: v for k, v in variants.items() if v[0] in controllers.values()}
    names = ["EnginePlant", *controllers.values()]
    if fmu_dir is None:
        paths = {k: str(v) for k, v in ensure_built(names).items()}
    else:
        paths = {n: str(Path(fmu_dir) / f"{n}.fmu") for n in names}
        missing = [p for p in paths.values() if not Path(p).exists()]
        if missing:
            raise FileNotFoundError(f"FMUs missing in {fmu_dir}: {missing}")
    runs = {label: (fmu, {}) for label, fmu in controllers.items()} | variants
    jobs = [(s, label, closed_loop(paths[fmu], s, n_cycles, seed, plant_parameters=plant_parameters,
                                   controller_parameters=params, name=_slug(label, s), plant=paths["EnginePlant"]))
            for s in speeds for label, (fmu, params) in runs.items()]
    if transient_cycles > 0:
        jobs += [(TRANSIENT, label, closed_loop(paths[fmu], TRANSIENT_SPEED, transient_cycles, seed,
                                                plant_parameters=plant_parameters, controller_parameters=params,
                                                name=_slug(label, TRANSIENT), plant=paths["EnginePlant"]))
                 for label, (fmu, params) in runs.items() if label in TRANSIENT_RUNS]
    with make_executor(executor, address, max_workers=min(len(jobs), os.cpu_count() or 1)) as ex:
        results = run_scenarios([j[2] for j in jobs], ex, progress)
    out: dict[float | str, dict[str, Any]] = {s: {} for s in speeds}
    if transient_cycles > 0:
        out[TRANSIENT] = {}
    for (s, label, _), res in zip(jobs, results, strict=True):
        if res.error:
            where = s if isinstance(s, str) else f"{s:.0f} rpm"
            print(f"warning: {label} at {where} stopped early: {res.error}", file=sys.stderr)
        out[s][label] = res
    return out


def _speed_key(speed: float | str) -> int | str:
    """The table's speed_rpm entry: the speed as an integer, or the scenario name (``"transient"``)."""
    return speed if isinstance(speed, str) else int(speed)


def _slug(label: str, speed: float | str) -> str:
    keep = "".join(c if c.isalnum() else "_" for c in label).strip("_")
    return f"{keep}_{speed}" if isinstance(speed, str) else f"{keep}_{int(speed)}rpm"


def results_table(runs: dict[float, dict[str, Any]]) -> pd.DataFrame:
    """The paper's table recomputed, with the paper's numbers beside ours."""
    rows = []
    for s, by in runs.items():
        bm = summary(by["BM"].data)
        for label, res in by.items():
            m = summary(res.data)
            rel = relative_to_benchmark(m, bm)
            paper = PAPER_TABLE.get(s, {}).get(label, (np.nan,) * 4)
            rows.append({
                "speed_rpm": _speed_key(s), "controller": label,
                "NOx_pct": rel["nox_pct"], "paper_NOx_pct": paper[0],
                "FQ_pct": rel["fq_pct"], "paper_FQ_pct": paper[1],
                "load_error_pct": rel["load_error_pct"], "paper_load_error_pct": paper[2],
                "time_ms": rel["time_ms"], "paper_time_ms": paper[3],
                "abs_load_error_pct": m.get("load_error_pct"), "nox_violations": m.get("nox_violations"),
                "nox_max_exceed_ppm": m.get("nox_max_exceed_ppm"), "mean_nox_ppm": m.get("mean_nox_ppm"),
                "cum_fuel_mg": m.get("cum_fuel_mg"), "ctrl_step_ms_median": m.get("ctrl_step_ms_median"),
                "ctrl_step_ms_p99": m.get("ctrl_step_ms_p99"), "fallbacks": m.get("ctrl_fallbacks", 0),
                "overshoot_at_fq_max_longest": m.get("overshoot_at_fq_max_longest"),
                "overshoot_at_fq_max_cycles": m.get("overshoot_at_fq_max_cycles"),
                "cycles": m["cycles"],
            })
    return pd.DataFrame(rows)


def timing_table(runs: dict[float, dict[str, Any]]) -> pd.DataFrame:
    """Controller doStep time per cycle (median, p99) and the imitation speed-up over LPV-MPC."""
    rows = []
    for s, by in runs.items():
        for label, res in by.items():
            x = res.data["ctrl.dostep_ms"].to_numpy()
            core = res.data.get("ctrl.solve_time_ms")
            core = core.to_numpy() if core is not None else np.full(1, np.nan)
            rows.append({"speed_rpm": _speed_key(s), "controller": label, "median_ms": float(np.median(x)),
                         "p99_ms": float(np.percentile(x, 99)), "mean_ms": float(np.mean(x)),
                         "core_median_ms": float(np.median(core)), "core_p99_ms": float(np.percentile(core, 99)),
                         "core_mean_ms": float(np.mean(core))})
    df = pd.DataFrame(rows)
    for s in runs:
        sel = df["speed_rpm"] == _speed_key(s)
        lpv = df[sel & (df.controller == "LPV-MPC")]
        if len(lpv):  # every controller's speed-up over the LPV-MPC (ratios of means)
            df.loc[sel, "speedup_vs_lpv_mpc"] = float(lpv.mean_ms.iloc[0]) / df.loc[sel, "mean_ms"]
            df.loc[sel, "core_speedup_vs_lpv_mpc"] = float(lpv.core_mean_ms.iloc[0]) / df.loc[sel, "core_mean_ms"]
    return df


def _md_table(df: pd.DataFrame, floatfmt: str = ".2f") -> str:
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in df.iterrows():
        cells = [format(v, floatfmt) if isinstance(v, float) else str(v) for v in r.to_numpy()]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def accuracy_section(artifact_dir: Path | None = None) -> list[str]:
    """Model and imitation accuracy recorded in the artifacts' provenance, beside the paper's."""
    art = Path(artifact_dir) if artifact_dir else Path(__file__).resolve().parent.parent / "controllers_fmu" / "artifacts"
    lines: list[str] = []
    try:
        svm = json.loads((art / "svm_lpv_1500rpm.json").read_text())["test_nrmse_free_run"]
        arx = json.loads((art / "arx_1500rpm.json").read_text()).get("test_nrmse_free_run", {})
        lines += ["## Model accuracy on unseen test data (free run, NRMSE = 100 RMSE / range, %)", "",
                  "| output | SVM-LPV | paper SVM-LPV | ARX | paper ARX |", "|---|---|---|---|---|"]
        for k in ("nox_ppm", "torque_Nm", "p_man_kPa"):
            lines.append(f"| {k} | {svm[k]:.2f} | {PAPER_NRMSE['svm_lpv'][k]} | {arx.get(k, float('nan')):.2f} | "
                         f"{PAPER_NRMSE['arx'][k]} |")
        lines.append("")
    except (OSError, KeyError, ValueError) as exc:
        lines += [f"(model accuracy not available: {exc})", ""]
    try:
        meta = json.loads((art / "imitation_lstm.json").read_text())
        acc = meta["accuracy"] if isinstance(meta["accuracy"], dict) else json.loads(meta["accuracy"])
        sel = "after_dagger" if meta.get("selected") == "dagger" and "after_dagger" in acc else "behaviour_cloning"
        lines += [f"## Imitation accuracy (shipped network: {sel.replace('_', ' ')}; NRMSE %, FQ / SOI / VGT)", "",
                  "| set | ours | paper |", "|---|---|---|"]
        for part, pp in (("train", acc["paper"]["train"]), ("validation", acc["paper"]["validation"])):
            ours = acc[sel][part]
            lines.append(f"| {part} | {ours['fuel_mg']:.1f} / {ours['soi_deg_atdc']:.1f} / {ours['vgt_pct_open']:.1f}"
                         f" | {pp[0]} / {pp[1]} / {pp[2]} |")
        lines.append("")
    except (OSError, KeyError, ValueError, TypeError) as exc:
        lines += [f"(imitation accuracy not available: {exc})", ""]
    return lines


def write_outputs(runs: dict[float, dict[str, Any]], out: Path, wall_s: float,
                  artifact_dir: Path | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Figures, data, tables and the Markdown report."""
    out.mkdir(parents=True, exist_ok=True)
    table = results_table(runs)
    timing = timing_table(runs)
    table.to_csv(out / "results_table.csv", index=False)
    timing.to_csv(out / "timing_table.csv", index=False)
    figs = []
    for s, by in runs.items():
        for label, res in by.items():
            res.write(out / "runs" / _slug(label, s))
        tag = s if isinstance(s, str) else f"{int(s)}rpm"
        where = "on the transient speed-and-load scenario" if isinstance(s, str) else f"at {int(s)} rpm"
        main = {k: v.data for k, v in by.items() if k in ("BM", "LMPC", "LPV-MPC", "LPV-MPC (full range)")}
        figs.append(six_panel(main, out / f"bm_lmpc_lpvmpc_{tag}.png",
                              f"Linear MPC, LPV-MPC and benchmark {where}"))
        for expert in ("LPV-MPC", "LPV-MPC (full range)"):
            net = "Imitative " + expert
            if expert in by and net in by:
                suffix = "_full_range" if "full" in expert else ""
                figs.append(six_panel({k: by[k].data for k in (expert, net)},
                                      out / f"lpvmpc_vs_imitation{suffix}_{tag}.png", f"{expert} and its imitation {where}"))
    const = table[table["speed_rpm"] != TRANSIENT]
    trans = table[table["speed_rpm"] == TRANSIENT]
    show = const[["speed_rpm", "controller", "NOx_pct", "paper_NOx_pct", "FQ_pct", "paper_FQ_pct",
                  "load_error_pct", "paper_load_error_pct", "time_ms", "paper_time_ms"]]
    detail = const[["speed_rpm", "controller", "abs_load_error_pct", "mean_nox_ppm", "nox_violations",
                    "nox_max_exceed_ppm", "fallbacks", "overshoot_at_fq_max_longest", "cycles"]]
    trans_cols = ["controller", "NOx_pct", "FQ_pct", "load_error_pct", "abs_load_error_pct", "nox_violations",
                  "overshoot_at_fq_max_longest", "overshoot_at_fq_max_cycles", "fallbacks", "cycles"]
    transient_md = [] if trans.empty else [
        "## Transient speed and load (third table; beyond the paper)", "",
        f"Speed: random holds over {TRANSIENT_SPEED['lo']:.0f}-{TRANSIENT_SPEED['hi']:.0f} rpm "
        f"({TRANSIENT_SPEED['hold_min']}-{TRANSIENT_SPEED['hold_max']} cycles) joined by ramps of "
        f"{TRANSIENT_SPEED['ramp_min']}-{TRANSIENT_SPEED['ramp_max']} cycles; the same random step torque "
        f"reference as above; {int(trans['cycles'].iloc[0])} cycles. Relative to BM as in the first table. "
        "overshoot_at_fq_max: cycles with FQ at its 80 mg bound and torque more than 1 N·m above the "
        "reference (longest run; cycles in runs longer than 3).", "",
        _md_table(trans[trans_cols]), ""]
    report = [
        "# Closed-loop comparison (python -m cosim compare)", "",
        f"Unseen random step torque reference (seed {UNSEEN_SEED}), {next(iter(runs.values()))['BM'].scenario.n_cycles}"
        f" engine cycles per run; total wall time {wall_s:.1f} s.", "",
        "## Results table, relative to the benchmark (ours beside the paper's)", "",
        _md_table(show), "",
        "NOx and FQ: cumulative, relative to BM [%]; load error: e_ctrl - e_BM [percentage points], "
        "e = sum|T - T_ref| / sum|T_ref|; time: mean controller doStep wall time per cycle [ms] "
        "(ours: this machine, Python FMUs; the paper: MATLAB on an i7-6700K).", "",
        "## Absolute figures", "", _md_table(detail), "",
        *transient_md,
        *accuracy_section(artifact_dir),
        "## Controller time per cycle", "",
        "median/p99/mean: the controller FMU's doStep wall time, as the master measures it (includes "
        "pythonfmu's C-to-Python call, tens of microseconds); core_*: the controller core's own compute "
        "time (its solve_time_ms output). Speed-ups are ratios of means.", "",
        _md_table(timing, ".4f"), "",
        "## Figures", "", *[f"![{f.stem}]({f.name})" for f in figs], "",
    ]
    (out / "report.md").write_text("\n".join(report))
    (out / "results.json").write_text(json.dumps({"table": table.to_dict("records"),
                                                  "timing": timing.to_dict("records")}, indent=2, default=float))
    return table, timing


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cosim compare", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/compare"))
    ap.add_argument("--cycles", type=int, default=N_CYCLES, help=f"engine cycles per run (default {N_CYCLES})")
    ap.add_argument("--seed", type=int, default=UNSEEN_SEED, help="seed of the torque reference")
    ap.add_argument("--speeds", type=float, nargs="+", default=list(SPEEDS_RPM))
    ap.add_argument("--controllers", nargs="+", default=None, help="labels or FMU names (default all)")
    ap.add_argument("--executor", choices=("inprocess", "processes", "dask"), default="processes")
    ap.add_argument("--address", default=None, help="Dask scheduler address for --executor dask")
    ap.add_argument("--noise", action="store_true", help="plant noise and cycle-to-cycle variation on")
    ap.add_argument("--fmu-dir", type=Path, default=None, help="use the FMUs in this folder (default: build/fmus)")
    ap.add_argument("--artifacts", type=Path, default=None,
                    help="artifact folder whose provenance gives the accuracy tables (default: shipped)")
    ap.add_argument("--no-variants", action="store_true",
                    help="skip the LPV-MPC runs with the paper's raw w_fuel and the full-range controllers")
    ap.add_argument("--transient-cycles", type=int, default=TRANSIENT_CYCLES,
                    help=f"cycles of the transient speed-and-load run (default {TRANSIENT_CYCLES}; 0: skip it)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    ctrls = available_controllers(args.controllers)
    if args.controllers and "BM" not in ctrls:
        ctrls = {"BM": "BenchmarkECU", **ctrls}
    runs = run_comparison(tuple(args.speeds), ctrls, args.cycles, args.seed, args.executor, args.address,
                          {"noise_on": True, "seed": args.seed} if args.noise else None, True, args.fmu_dir,
                          None if args.no_variants else VARIANTS, args.transient_cycles)
    table, timing = write_outputs(runs, args.out, time.perf_counter() - t0, args.artifacts)
    pd.set_option("display.width", 200)
    print(table[["speed_rpm", "controller", "NOx_pct", "paper_NOx_pct", "FQ_pct", "paper_FQ_pct",
                 "load_error_pct", "paper_load_error_pct", "time_ms", "paper_time_ms",
                 "nox_violations"]].to_string(index=False, float_format=lambda v: f"{v:8.2f}"))
    print()
    print(timing.to_string(index=False, float_format=lambda v: f"{v:8.4f}"))
    print(f"\nreport: {args.out / 'report.md'}  ({time.perf_counter() - t0:.1f} s)")
    return 0
