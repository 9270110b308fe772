"""``python -m cosim reproduce``: the whole paper from scratch, stage by stage, cached.

Stages (each a command of its own, run with this run's folders):

1. ``benchmark``  - calibrate the production-style benchmark maps on the plant
   (``python -m cosim calibrate-benchmark``);
2. ``identify``   - excitation data -> ARX and SVM-LPV with Bayesian
   optimisation -> test NRMSE, figures (``python -m cosim identify``);
3. ``identify_full`` - excitation over 1000-2500 rpm -> SVM-LPV with speed in the
   scheduling vector and a speed-scheduled ARX, NRMSE at 1200/1500/2000/2400 rpm beside
   the 1500 rpm models (``python -m cosim identify --full-range``; beyond the paper);
4. ``imitation``  - LPV-MPC closed-loop data -> LSTM training (+ DAgger)
   (``python -m cosim train-imitation``);
5. ``imitation_full`` - the same recipe on the full-range LPV-MPC at 1000-2400 rpm;
6. ``evaluate``   - BM / LMPC / LPV-MPC / imitation (and the full-range pair) in closed
   loop at 1500 and 1200 rpm and on the transient speed-and-load scenario, the results and
   timing tables, figures (``python -m cosim compare`` on FMUs built from this run's artifacts);
7. ``speed_sweep`` - the same controllers at constant 1000-2400 rpm (``python -m cosim
   compare --speeds ...``);
8. ``tradeoff``   - the NOx-fuel trade-off: MPC weight sweeps, BM at several
   NOx targets, the production-schedule BM, imitation networks at two
   weightings (``python -m cosim tradeoff`` on this run's models);
9. ``population`` - every controller on the population of engines against the BM on each
   (``python -m cosim population``), then a network trained on 32 of them
   (``train-imitation --population-engines 32``) on the other 32 (``population --from-engine 32
   --network ...``: docs/population.md);
10. ``report``    - one Markdown file gathering every table and figure.

A stage is cached by a key over its inputs: the source files of the code it
runs, the data files it reads (the benchmark stage: the production CSV
``cosim/data/engine_nox_production.csv``), its options and the keys of the
stages it uses. A second run redoes only the stages whose key changed;
``--force`` redoes all. Everything lands in ``--out`` (default
``results/reproduce``): ``artifacts/`` (maps, models, network), ``fmus/``
(FMUs built from them) and one folder per stage.
The shipped default artifacts in ``controllers_fmu/artifacts`` are not touched.

``--jobs N`` runs up to N stages at once, each in a process of its own (``--stage NAME``), a stage
as soon as the stages it needs are done, of the ready ones the one with the longest estimated path
to the end first (:func:`critical_path_s`; on two cores: the two imitation trainings side by side,
the trade-off beside the full-range training and the evaluation, then the population); each stage's output goes to its
folder's ``log.txt`` and is printed when it ends; each stage runs the same command as one at a time.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ..common.provenance import provenance_command
from ..fmubuild.build import REPO

DEFAULT_OUT = Path("results") / "reproduce"  #: relative to the working directory, as every command's output
PRODUCTION_CSV = "cosim/data/engine_nox_production.csv"  #: the benchmark calibration's data (in its stage key)


#: what of a folder in a stage's ``code`` is in its key: the Python and the C (the native FMUs, the C plant the
#: in-process loops and steady states run on: ``cosim.sim.fmu_plant``)
SOURCE_SUFFIXES = (".py", ".c", ".h")
#: the C plant of the in-process loops and steady states, and what builds it
C_PLANT = ("cosim/sim/fmu_plant.py", "fmu_common/native", "cosim/fmubuild")


@dataclass(frozen=True)
class Stage:
    """One cached step of the pipeline."""

    name: str
    code: tuple[str, ...]  #: repo-relative files (source or data) and folders (their .py) the stage depends on
    needs: tuple[str, ...]  #: upstream stages
    run: Callable[[Path, Path, bool], None]  #: (stage dir, artifacts dir, quick) -> None


def _files(paths: tuple[str, ...]) -> list[Path]:
    out: list[Path] = []
    for p in paths:
        q = REPO / p
        out.extend(sorted(f for f in q.rglob("*") if f.suffix in SOURCE_SUFFIXES) if q.is_dir() else [q])
    return out


def stage_key(stage: Stage, upstream: dict[str, str], options: dict) -> str:
    """Hash of the stage's code, its options and its upstream keys."""
    h = hashlib.sha256(stage.name.encode())
    for f in _files(stage.code):
        h.update(str(f.relative_to(REPO)).encode())
        h.update(f.read_bytes() if f.exists() else b"")
    h.update(json.dumps(options, sort_keys=True).encode())
    for n in stage.needs:
        h.update(upstream[n].encode())
    return h.hexdigest()[:16]


def _cmd(module: str, argv: list[str]) -> None:
    print("$ " + provenance_command(f"python -m cosim {module.split('.')[-1]}", argv, keep_outside=True), flush=True)
    rc = importlib.import_module(module).main(argv)
    if rc:
        raise RuntimeError(f"{module} {' '.join(argv)} failed with exit code {rc}")


def _benchmark(d: Path, art: Path, quick: bool) -> None:
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        _cmd("cosim.studies.benchmark_calibration", ["--out", str(art / "benchmark_maps.json")]
             + (["--quick"] if quick else []))
    text = buf.getvalue()
    print(text)
    (d / "report.md").write_text("## Benchmark calibration (python -m cosim calibrate-benchmark)\n\n```\n"
                                 + text + "\n```\n")


def _identify(d: Path, art: Path, quick: bool) -> None:
    _cmd("cosim.studies.identify", ["--out", str(d), "--artifacts", str(art)] + (["--quick"] if quick else []))


#: Speeds of the full-range imitation data, of its closed-loop check and of the speed sweep [rpm].
FULL_RANGE_DATA_RPM = ("1000", "1200", "1400", "1600", "1800", "2000", "2200", "2400")
FULL_RANGE_EVAL_RPM = ("1000", "1500", "2000", "2400")
SWEEP_RPM = ("1000", "1200", "1500", "1800", "2000", "2400")


def _identify_full(d: Path, art: Path, quick: bool) -> None:
    _cmd("cosim.studies.identify", ["--full-range", "--out", str(d), "--artifacts", str(art)]
         + (["--quick"] if quick else []))


def _imitation_full(d: Path, art: Path, quick: bool) -> None:
    _cmd("cosim.imitation", ["--out", str(d), "--expert", "lpv-mpc", "--svm-lpv", str(art / "svm_lpv_full_range.npz"),
                             "--weights", str(art / "imitation_lstm_full_range.safetensors"), "--no-progress"]
         + (["--quick", "--speeds", "1200", "2000", "--eval-speeds", "1200", "2000"] if quick else
            ["--speeds", *FULL_RANGE_DATA_RPM, "--eval-speeds", *FULL_RANGE_EVAL_RPM]))


def _speed_sweep(d: Path, art: Path, quick: bool) -> None:
    from .experiments import main as compare_main

    argv = ["--out", str(d), "--fmu-dir", str(d.parent / "fmus"), "--artifacts", str(art), "--transient-cycles", "0",
            "--speeds", *(("1000", "2400") if quick else SWEEP_RPM)] + (["--cycles", "300"] if quick else [])
    print("$ " + provenance_command("python -m cosim compare", argv, keep_outside=True), flush=True)
    if compare_main(argv):
        raise RuntimeError("speed sweep failed")


def _imitation(d: Path, art: Path, quick: bool) -> None:
    _cmd("cosim.imitation", ["--out", str(d), "--artifacts", str(art), "--expert", "lpv-mpc",
                             "--svm-lpv", str(art / "svm_lpv_1500rpm.npz"), "--no-progress"]
         + (["--quick"] if quick else []))


def _evaluate(d: Path, art: Path, quick: bool) -> None:
    from ..fmubuild.build import ALL_FMUS, ensure_built
    from .experiments import main as compare_main

    fmus = ensure_built(list(ALL_FMUS), d.parent / "fmus", artifact_dir=art)
    argv = ["--out", str(d), "--fmu-dir", str(fmus["EnginePlant"].parent), "--artifacts", str(art)]
    if quick:
        argv += ["--cycles", "300", "--transient-cycles", "300"]
    print("$ " + provenance_command("python -m cosim compare", argv, keep_outside=True), flush=True)
    if compare_main(argv):
        raise RuntimeError("evaluation failed")


def _tradeoff(d: Path, art: Path, quick: bool) -> None:
    argv = ["--out", str(d), "--artifacts", str(art), "--fmu-dir", str(d.parent / "fmus"), "--no-progress"]
    _cmd("cosim.studies.tradeoff", argv + (["--quick"] if quick else []))


#: the engines the population-trained network learns from; the others are held out
POPULATION_TRAIN_ENGINES = 32


def _population(d: Path, art: Path, quick: bool) -> None:
    fmus = str(d.parent / "fmus")
    n_train = 1 if quick else POPULATION_TRAIN_ENGINES
    small = ["--engines", "1", "--cycles", "60", "--transient-cycles", "60"] if quick else []
    _cmd("cosim.studies.population", ["--out", str(d), "--fmu-dir", fmus, "--no-progress", *small])
    net = d / "network" / "imitation_lstm_population.safetensors"
    _cmd("cosim.imitation", ["--out", str(net.parent), "--expert", "lpv-mpc", "--svm-lpv",
                             str(art / "svm_lpv_1500rpm.npz"), "--population-engines", str(n_train),
                             "--weights", str(net), "--no-progress"] + (["--quick"] if quick else []))
    _cmd("cosim.studies.population", ["--out", str(d / "heldout"), "--fmu-dir", fmus, "--from-engine", str(n_train),
                                      "--controllers", "BM", "LPV-MPC", "Imitative LPV-MPC", "--network", str(net),
                                      "--artifacts", str(art), "--no-figures", "--no-progress", *small])


def _identify_section(stage_dir: Path) -> str:
    """Identification results (metrics.json and figures of ``cosim identify``) as Markdown."""
    from .experiments import nrmse_table
    from .identify import speed_nrmse_table

    m = json.loads((stage_dir / "metrics.json").read_text())
    if any(k.startswith("test_") for k in m["models"]["svm_lpv"]):
        return "\n".join(["## Full-range identification (python -m cosim identify --full-range)", "",
                          f"NRMSE: {m.get('nrmse_definition', '100 RMSE / range')}; unseen test data, free run.", "",
                          *speed_nrmse_table(m), "",
                          *[f"![{p.stem}]({p.name})" for p in sorted(stage_dir.glob("*.png"))], ""])
    lines = ["## Identification (python -m cosim identify)", "",
             f"NRMSE: {m.get('nrmse_definition', '100 RMSE / range')}; unseen test data, free run.", "",
             *nrmse_table(m["models"]["svm_lpv"]["test"]["free_run"], m["models"]["arx"]["test"]["free_run"]),
             "", *[f"![{p.stem}]({p.name})" for p in sorted(stage_dir.glob("*.png"))], ""]
    return "\n".join(lines)


def _report(d: Path, art: Path, quick: bool) -> None:
    root = d.parent
    parts = ["# Reproduction of Norouzi et al. (IFAC AAC 2022): report", "",
             "Generated by `python -m cosim reproduce`. Each section is written by its stage.", ""]
    for stage, files in (("benchmark", ("report.md",)), ("identify", ("report.md",)),
                         ("identify_full", ("report.md",)), ("imitation", ("report.md",)),
                         ("imitation_full", ("report.md",)), ("evaluate", ("report.md",)),
                         ("speed_sweep", ("report.md",)), ("tradeoff", ("report.md",)),
                         ("population", ("population.md", "heldout/population.md"))):
        for f in files:
            p = root / stage / f
            if p.exists():
                text = p.read_text()
                parts += [f"<!-- from {stage}/{f} -->", _relink(text, stage), ""]
            elif stage.startswith("identify") and (root / stage / "metrics.json").exists():
                parts += [_relink(_identify_section(root / stage), stage), ""]
    (d / "report.md").write_text("\n".join(parts))
    for stage in ("benchmark", "identify", "identify_full", "imitation", "imitation_full", "evaluate", "speed_sweep",
                  "tradeoff", "population"):
        for png in (root / stage).glob("*.png"):
            shutil.copy2(png, d / f"{stage}_{png.name}")


def _relink(md: str, stage: str) -> str:
    """Point a stage report's image links at the copies beside the main report."""
    import re

    return re.sub(r"!\[([^\]]*)\]\(([^)/]+\.png)\)", lambda m: f"![{m.group(1)}]({stage}_{m.group(2)})", md)


STAGES: tuple[Stage, ...] = (
    Stage("benchmark", ("fmus/engine", "controllers_fmu/benchmark", "cosim/studies/benchmark_calibration.py",
                        *C_PLANT, PRODUCTION_CSV), (), _benchmark),
    Stage("identify", ("fmus", "controllers_fmu/lpv", "cosim/studies/identify.py", "cosim/studies/excitation.py",
                       "cosim/sim/master.py", "cosim/fmubuild/build.py"), (), _identify),
    Stage("identify_full", ("fmus", "controllers_fmu/lpv", "cosim/studies/identify.py", "cosim/studies/excitation.py",
                            "cosim/sim/master.py", "cosim/fmubuild/build.py", "cosim/sim/signals_gen.py"),
          ("identify",), _identify_full),
    Stage("imitation", ("fmus/engine", "controllers_fmu/mpc", "controllers_fmu/lpv", "controllers_fmu/imitation",
                        "cosim/imitation", *C_PLANT), ("identify",), _imitation),
    Stage("imitation_full", ("fmus/engine", "controllers_fmu/mpc", "controllers_fmu/lpv", "controllers_fmu/imitation",
                             "cosim/imitation", *C_PLANT), ("identify_full",), _imitation_full),
    Stage("evaluate", ("fmus", "controllers_fmu", "fmu_common", "cosim/studies/experiments.py", "cosim/sim/master.py",
                       "cosim/sim/metrics.py", "cosim/sim/plots.py", "cosim/sim/scenario.py",
                       "cosim/sim/signals_gen.py"),
          ("benchmark", "identify", "identify_full", "imitation", "imitation_full"), _evaluate),
    Stage("speed_sweep", ("fmus", "controllers_fmu", "fmu_common", "cosim/studies/experiments.py",
                          "cosim/sim/master.py", "cosim/sim/metrics.py", "cosim/sim/plots.py", "cosim/sim/scenario.py"),
          ("evaluate",), _speed_sweep),
    Stage("tradeoff", ("fmus", "controllers_fmu", "fmu_common", "cosim/studies/tradeoff.py",
                       "cosim/studies/benchmark_calibration.py", "cosim/studies/plant_calibration.py",
                       "cosim/imitation",
                       "cosim/studies/experiments.py", "cosim/sim/master.py", "cosim/sim/metrics.py",
                       "cosim/sim/plots.py", "cosim/common/paper.py", *C_PLANT, PRODUCTION_CSV),
          ("identify", "imitation"), _tradeoff),
    Stage("population", ("fmus", "controllers_fmu", "fmu_common", "cosim/studies/population.py",
                         "cosim/studies/experiments.py", "cosim/sim", "cosim/imitation",
                         "cosim/data/engine_population.json", *C_PLANT), ("evaluate", "identify"), _population),
    Stage("report", ("cosim/studies/reproduce.py",), ("benchmark", "identify", "identify_full", "imitation",
                                                       "imitation_full", "evaluate", "speed_sweep", "tradeoff",
                                                       "population"),
          _report),
)


def _run_stage(st: Stage, key: str, out: Path, quick: bool) -> float | None:
    """Run one stage here and stamp it; its time [s], or None when it failed."""
    d = out / st.name
    d.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    try:
        st.run(d, out / "artifacts", quick)
    except Exception as exc:  # noqa: BLE001 - report which stage failed and stop
        print(f"[{st.name}] FAILED: {exc}", file=sys.stderr)
        return None
    seconds = time.perf_counter() - t0
    (d / "stage.json").write_text(json.dumps({"key": key, "seconds": seconds}, indent=2))
    return seconds


#: each stage's wall time [s] in a ``--force --jobs 2`` run on a 2-core machine: the scheduler's estimate
COST_HINT_S = {"benchmark": 4, "identify": 10, "identify_full": 27, "imitation": 84, "imitation_full": 104,
               "evaluate": 36, "speed_sweep": 60, "tradeoff": 150, "population": 167, "report": 1}


def critical_path_s(stages: tuple[Stage, ...] | list[Stage]) -> dict[str, float]:
    """Each stage's estimated time to the end of the run: its own (``COST_HINT_S``) plus the longest
    chain of the stages that need it. ``--jobs`` starts the ready stage with the longest first (the
    population, say, before the speed sweep: measured, 60 s less than in the table's order)."""
    out: dict[str, float] = {}

    def path(name: str) -> float:
        if name not in out:
            after = [path(st.name) for st in stages if name in st.needs]
            out[name] = COST_HINT_S.get(name, 0.0) + max(after, default=0.0)
        return out[name]

    for st in stages:
        path(st.name)
    return out


def _run_parallel(todo: list[Stage], out: Path, quick: bool, jobs: int,
                  cpu: dict[str, float]) -> dict[str, float] | None:
    """Run the stages, up to ``jobs`` at once, each in a process of its own (``--stage``) once the
    stages it needs are done; each one's output goes to its folder's ``log.txt`` and is printed
    when it ends. Their wall times [s] (their CPU times into ``cpu``: user + system of the stage's
    process and its children, less dependent on the machine's load), or None when one failed (the
    running ones are finished first)."""
    import resource
    import subprocess

    def children_cpu() -> float:
        r = resource.getrusage(resource.RUSAGE_CHILDREN)
        return r.ru_utime + r.ru_stime

    names = {st.name for st in todo}
    first = critical_path_s(STAGES)
    pending, running, done = sorted(todo, key=lambda st: -first[st.name]), {}, set()
    timings: dict[str, float] = {}
    failed = False
    while pending or running:
        for st in list(pending):
            if failed or len(running) >= jobs:
                break
            if all(n in done or n not in names for n in st.needs):
                pending.remove(st)
                d = out / st.name
                d.mkdir(parents=True, exist_ok=True)
                log = (d / "log.txt").open("w")
                cmd = [sys.executable, "-m", "cosim.studies.reproduce", "--out", str(out), "--stage", st.name]
                print(f"[{st.name}] running in a process of its own, output -> {d / 'log.txt'}", flush=True)
                running[st.name] = (subprocess.Popen(cmd + (["--quick"] if quick else []), stdout=log,
                                                     stderr=subprocess.STDOUT), log, time.perf_counter())
        if not running:
            break
        time.sleep(0.2)
        for name, (proc, log, t0) in list(running.items()):
            c0 = children_cpu()
            if proc.poll() is None:
                continue
            cpu[name] = children_cpu() - c0
            log.close()
            del running[name]
            print(f"[{name}] output:\n{(out / name / 'log.txt').read_text()}", flush=True)
            if proc.returncode:
                print(f"[{name}] FAILED (exit code {proc.returncode})", file=sys.stderr)
                failed = True
            else:
                done.add(name)
                timings[name] = time.perf_counter() - t0
                print(f"[{name}] done in {timings[name]:.1f} s ({cpu[name]:.1f} s CPU)", flush=True)
    return None if failed or pending else timings


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cosim reproduce", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT,
                    help=f"output folder (default {DEFAULT_OUT}, relative to the working directory)")
    ap.add_argument("--force", action="store_true", help="redo every stage")
    ap.add_argument("--quick", action="store_true", help="small, fast settings (tests)")
    ap.add_argument("--only", nargs="+", default=None, help="run only these stages (their inputs must exist)")
    ap.add_argument("--jobs", type=int, default=1,
                    help="stages run at once, each in a process of its own, a stage once those it needs are done "
                         "(default 1: one after the other, here); a stage's output then goes to its folder's log.txt")
    ap.add_argument("--stage", default=None, help=argparse.SUPPRESS)  # one stage, run and stamped (by --jobs)
    args = ap.parse_args(argv)
    out: Path = args.out
    art = out / "artifacts"
    art.mkdir(parents=True, exist_ok=True)
    keys: dict[str, str] = {}
    todo: list[Stage] = []
    t_all = time.perf_counter()
    for st in STAGES:
        key = stage_key(st, keys, {"quick": args.quick})
        keys[st.name] = key
        if args.stage is not None:
            if st.name == args.stage:
                return 0 if _run_stage(st, key, out, args.quick) is not None else 1
            continue
        if args.only and st.name not in args.only:
            continue
        stamp = out / st.name / "stage.json"
        if not args.force and stamp.exists() and json.loads(stamp.read_text()).get("key") == key:
            print(f"[{st.name}] cached (key {key})")
            continue
        todo.append(st)
    if args.stage is not None:
        ap.error(f"--stage: no stage {args.stage!r}")
    timings: dict[str, float] = {}
    cpu: dict[str, float] = {}
    if args.jobs > 1:
        par = _run_parallel(todo, out, args.quick, args.jobs, cpu)
        if par is None:
            return 1
        timings = par
    for st in todo if args.jobs <= 1 else ():
        print(f"[{st.name}] running (key {keys[st.name]})", flush=True)
        seconds = _run_stage(st, keys[st.name], out, args.quick)
        if seconds is None:
            return 1
        timings[st.name] = seconds
        print(f"[{st.name}] done in {seconds:.1f} s", flush=True)
    total = time.perf_counter() - t_all
    (out / "timings.json").write_text(json.dumps({"stages_s": timings, "total_s": total, "jobs": args.jobs,
                                                     **({"stages_cpu_s": cpu} if cpu else {})}, indent=2))
    rep = out / "report" / "report.md"
    if rep.exists() and timings:
        rep.write_text(rep.read_text() + "\n## Stage times of the last run [s]\n\n"
                       + "\n".join(f"- {k}: {v:.1f}" for k, v in timings.items()) + f"\n- total: {total:.1f}"
                       + (f" ({args.jobs} stages at once)" if args.jobs > 1 else "") + "\n")
    print(f"reproduce: total {total:.1f} s; report: {out / 'report' / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
