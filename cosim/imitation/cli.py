"""Imitative LPV-MPC (paper Sec. 6): data generation, LSTM training, DAgger, export.

The command line ``python -m cosim train-imitation [--quick] [--paper-recipe] ...``
(also ``python -m cosim.imitation``). torch is imported only once the arguments are
parsed (``--help`` does not load it).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from controllers_fmu.imitation import default_weights_path

from ..common.provenance import git_commit, repo_relative
from ..sim.engines import POPULATION_FILE, load_population
from ..sim.scenario import bad_value
from .config import (
    DEFAULT_SVM_LPV,
    PAPER_ACCURACY,
    DataConfig,
    EvalConfig,
    TrainConfig,
    paper_recipe,
)
from .dataset import Episode, generate_dataset, load_dataset, save_dataset
from .evaluate import evaluate_gap, gap_score
from .experts import expert_description, make_expert
from .export import core_from, export_weights, json_default
from .report import format_accuracy, format_gap, report_markdown


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m cosim train-imitation", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="small fast run (tests): 120 s of data, few epochs")
    p.add_argument("--paper-recipe", action="store_true", help="the paper's L2 = 0.8, no gradient clip")
    p.add_argument("--expert", default="auto", choices=["auto", "lpv-mpc", "synthetic"])
    p.add_argument("--svm-lpv", type=Path, default=DEFAULT_SVM_LPV, help="SVM-LPV artifact of the expert")
    p.add_argument("--mpc-parameter", action="append", default=[], metavar="NAME=VALUE",
                   help="an LPV-MPC expert setting by its LpvMPC.fmu parameter name (e.g. w_nox=4e-05); "
                        "repeatable; default the FMU's defaults")
    p.add_argument("--data", type=Path, default=None, help="reuse a data set (NPZ written by an earlier run)")
    p.add_argument("--total-s", type=float, default=None, help="engine time of the data set [s]")
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--l2", type=float, default=None, help="override the L2 factor")
    p.add_argument("--raw-outputs", action="store_true",
                   help="targets in physical units (not standardised): the scale at which L2 = 0.8 may have worked")
    p.add_argument("--activation", default=None, choices=["relu", "tanh"])
    p.add_argument("--dagger-rounds", type=int, default=None)
    p.add_argument("--dagger-s", type=float, default=None, help="engine time per DAgger round [s]")
    p.add_argument("--dagger-epochs", type=int, default=None)
    p.add_argument("--dagger-beta", type=float, default=0.0)
    p.add_argument("--eval-s", type=float, default=None, help="duration of each closed-loop check [s]")
    p.add_argument("--no-eval", action="store_true", help="skip the closed-loop gap check")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default 1, see TrainConfig)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None,
                   help="folder for data and report (default results/train-imitation/full or /quick, "
                        "relative to the working directory)")
    p.add_argument("--artifacts", type=Path, default=None,
                   help="model folder: the expert's svm_lpv_1500rpm.npz is read from it and "
                        "imitation_lstm.safetensors written to it (default controllers_fmu/artifacts)")
    p.add_argument("--weights", type=Path, default=None,
                   help="where the network goes (default: ARTIFACTS/imitation_lstm.safetensors; "
                        "with --quick and no --artifacts: OUT/)")
    p.add_argument("--speeds", type=float, nargs="+", default=None,
                   help="constant speeds of the data runs [rpm] (default 1100-1700 in steps of 100)")
    p.add_argument("--eval-speeds", type=float, nargs="+", default=None,
                   help="speeds of the closed-loop check [rpm] (default 1500 1200)")
    p.add_argument("--population-engines", type=int, default=None, metavar="N",
                   help="draw the data (and the DAgger rounds) from the first N engines of the population file "
                        "instead of the nominal engine; the others stay unseen (python -m cosim population)")
    p.add_argument("--population", type=Path, default=None,
                   help="population file of --population-engines (default: the shipped one)")
    p.add_argument("--no-progress", action="store_true")
    return p


def command_line(parser: argparse.ArgumentParser, argv: list[str]) -> str:
    """The command as given, each path option's value made repository-relative (provenance
    records no absolute path of this machine); relative values are taken from the working
    directory, as the command reads them."""
    path_options = {o for a in parser._actions if a.type is Path for o in a.option_strings}
    out: list[str] = []
    for i, tok in enumerate(argv):
        key, eq, value = tok.partition("=")
        if i > 0 and argv[i - 1] in path_options:
            out.append(repo_relative(tok))
        elif eq and key in path_options:
            out.append(f"{key}={repo_relative(value)}")
        else:
            out.append(tok)
    return " ".join(["python -m cosim train-imitation", *out])


def parse_mpc_parameters(items: list[str]) -> dict[str, Any]:
    """``["w_nox=4e-05", ...]`` -> ``{"w_nox": 4e-05}``, names checked against the MPC FMU parameters."""
    from controllers_fmu.mpc.fmu_parameters import MPC_PARAMETERS

    defaults = {name: default for name, default, _ in MPC_PARAMETERS}
    out: dict[str, Any] = {}
    for item in items:
        name, eq, value = item.partition("=")
        if not eq or name not in defaults:
            raise SystemExit(f"--mpc-parameter {item!r}: expected NAME=VALUE with NAME one of {sorted(defaults)}")
        kind = type(defaults[name])
        out[name] = (value.lower() in ("1", "true", "yes")) if kind is bool else kind(value)
    return out


def dagger_lr(cfg: TrainConfig, hist: dict[str, Any]) -> float:
    """The learning rate each DAgger retraining starts at: ``cfg.dagger_lr``, or where the first
    training's schedule ended."""
    return cfg.dagger_lr if cfg.dagger_lr is not None else hist["final_lr"]


@dataclass(frozen=True)
class DaggerSettings:
    """How DAgger runs: rounds, engine time per round [s], training epochs per round."""

    rounds: int
    round_s: float
    epochs: int


def _output_paths(args: argparse.Namespace) -> tuple[Path, Path]:
    """The output folder (created) and the weights file; ``--artifacts`` redirects the expert's
    model and the weights into that folder."""
    out = args.out or (Path("results") / "train-imitation" / ("quick" if args.quick else "full"))
    out.mkdir(parents=True, exist_ok=True)
    if args.artifacts is not None:
        if args.svm_lpv == DEFAULT_SVM_LPV:
            args.svm_lpv = args.artifacts / DEFAULT_SVM_LPV.name
        weights = args.weights or args.artifacts / "imitation_lstm.safetensors"
    else:
        weights = args.weights or (out / "imitation_lstm.safetensors" if args.quick else default_weights_path())
    return out, weights


def _settings(args: argparse.Namespace) -> tuple[DataConfig, TrainConfig, DaggerSettings, EvalConfig]:
    """Data, training, DAgger and evaluation settings from the command line (``--quick``: small)."""
    quick = args.quick
    data_cfg = DataConfig(seed=args.seed, total_s=args.total_s or (120.0 if quick else 2000.0),
                          speeds_rpm=tuple(args.speeds) if args.speeds else
                          ((1200.0, 1500.0) if quick else DataConfig.speeds_rpm),
                          engines=_population_engines(args))
    cfg = TrainConfig(seed=args.seed)
    if args.paper_recipe:
        cfg = paper_recipe(cfg)
    if quick:
        cfg = replace(cfg, epochs=30, window=32, stride=8, burn_in=8, lr_drop_period=10)
    if args.epochs is not None:
        cfg = replace(cfg, epochs=args.epochs)
    if args.l2 is not None:
        cfg = replace(cfg, l2=args.l2)
    if args.activation:
        cfg = replace(cfg, activation=args.activation)
    if args.threads:
        cfg = replace(cfg, threads=args.threads)
    if args.raw_outputs:
        cfg = replace(cfg, standardise_outputs=False)
    dag = DaggerSettings(rounds=args.dagger_rounds if args.dagger_rounds is not None else (1 if quick else 3),
                         round_s=args.dagger_s or (40.0 if quick else 300.0),
                         epochs=args.dagger_epochs or (10 if quick else 30))
    ev = EvalConfig(duration_s=args.eval_s or (20.0 if quick else 60.0),
                    **({"speeds_rpm": tuple(args.eval_speeds)} if args.eval_speeds else {}))
    return data_cfg, cfg, dag, ev


def _population_engines(args: argparse.Namespace) -> tuple[tuple[tuple[str, float], ...], ...]:
    """The plant parameters of the first ``--population-engines`` engines of the population file, each
    checked by the plant's core before any run; none: the nominal engine."""
    if args.population_engines is None:
        return ()
    engines = load_population(args.population or POPULATION_FILE, "train-imitation", "--population")
    if not 1 <= args.population_engines <= len(engines):
        raise bad_value("train-imitation", "--population-engines", args.population_engines,
                        f"allowed: 1 to {len(engines)} (the engines of the population file)")
    return tuple(tuple(sorted(e["parameters"].items())) for e in engines[: args.population_engines])


def _expert_kind(args: argparse.Namespace) -> str:
    """The expert: as asked, or with ``auto`` the LPV-MPC when its model exists, else the synthetic one."""
    kind = args.expert
    if kind == "auto":
        kind = "lpv-mpc" if args.svm_lpv.exists() else "synthetic"
        if kind == "synthetic":
            print(f"note: {args.svm_lpv} not found: the synthetic expert stands in for the LPV-MPC")
    return kind


def _expert_data(args: argparse.Namespace, data_cfg: DataConfig, expert_factory: Callable[[], Any],
                 expert_kind: str, out: Path, cmd: str) -> tuple[list[Episode], Path]:
    """The expert's closed-loop data set: loaded (``--data``) or generated and saved."""
    t0 = time.perf_counter()
    if args.data:
        eps = load_dataset(args.data)
        data_path = args.data
    else:
        eps = generate_dataset(data_cfg, expert_factory, progress=not args.no_progress)
        data_path = save_dataset(eps, out / "imitation_data.npz",
                                 {"command": cmd, "data_config": asdict(data_cfg), "expert": expert_kind,
                                  "git_commit": git_commit()})
    t_data = time.perf_counter() - t0
    n_tr = sum(e.n_train for e in eps)
    n_all = sum(len(e.features) for e in eps)
    print(f"data: {len(eps)} runs, {n_all} cycles ({n_tr} train / {n_all - n_tr} validation), "
          f"expert {expert_kind}, {t_data:.1f} s -> {data_path}")
    return eps, data_path


def _sidecar(args: argparse.Namespace, *, cmd: str, expert: dict[str, Any], expert_kind: str,
             eps: list[Episode], data_path: Path, data_cfg: DataConfig, cfg: TrainConfig, dag: DaggerSettings,
             ev: EvalConfig, hist: dict[str, Any], dlog: list[dict[str, Any]], total_train: tuple[float, float],
             acc: tuple[Any, Any], gaps: tuple[Any, Any], selected: str, torch_version: str) -> dict[str, Any]:
    """The weights' JSON sidecar (and report.json): provenance, data, training, DAgger,
    accuracy, closed-loop gap and which network is shipped."""
    n_tr = sum(e.n_train for e in eps)
    n_all = sum(len(e.features) for e in eps)
    return {
        "expert": expert,
        "provenance": {
            "command": cmd,
            "seed": args.seed,
            "git_commit": git_commit(),
            "torch": torch_version,
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "training_time_s": total_train[0],
            "training_cpu_s": total_train[1],
            "threads": cfg.threads,
        },
        "data": {
            "description": f"{expert_kind} expert in closed loop with fmus.engine.EngineModel, "
                           f"{len(eps)} runs at {sorted({e.speed_rpm for e in eps})} rpm, random step torque "
                           f"references; first {data_cfg.train_fraction:.0%} of each run trains, the rest validates",
            "file": repo_relative(data_path),
            "cycles_train": n_tr,
            "cycles_validation": n_all - n_tr,
            "config": asdict(data_cfg),
        },
        "training": {"config": asdict(cfg), "epochs_run": hist["epochs_run"], "windows": hist["windows"],
                     "final_data_loss": hist["final_data_loss"], "final_l2_term": hist["final_l2_term"],
                     "recipe": "paper" if args.paper_recipe else "ours",
                     "windowing": f"windows of {cfg.window} cycles every {cfg.stride}, zero initial state, "
                                  f"first {cfg.burn_in} cycles out of the loss (but at run start)",
                     "l2_applied": "Adam weight_decay on weight matrices only (coupled L2 = MATLAB's "
                                   "L2Regularization with BiasL2Factor 0)"},
        "dagger": {"rounds": dag.rounds, "seconds_per_round": dag.round_s, "epochs_per_round": dag.epochs,
                   "lr_start": dagger_lr(cfg, hist), "schedule": cfg.schedule,
                   **({"lr_drop_period": max(1, dag.epochs // 2)} if cfg.schedule == "step" else {}),
                   "beta": args.dagger_beta, "log": dlog},
        "accuracy": {
            "definition": "NRMSE % = 100 RMSE / (max - min) of the expert's signal, per output "
                          "(controllers_fmu.lpv.nrmse); stateful prediction from reset over each run",
            "behaviour_cloning": acc[0],
            "after_dagger": acc[1],
            "paper": PAPER_ACCURACY,
        },
        "closed_loop_gap": {"without_dagger": gaps[0], "with_dagger": gaps[1], "eval_config": asdict(ev),
                            "score_definition": "mean over speeds of |ΔNOx %| + |Δfuel %| + |Δload error pp|"},
        "selected": selected,
    }


def main(argv: list[str] | None = None) -> int:
    """``python -m cosim train-imitation``: data, training, DAgger, export, report."""
    parser = build_parser()
    args = parser.parse_args(argv)
    import torch

    from .training import accuracy, dagger, train

    t_start = time.perf_counter()
    out, weights = _output_paths(args)
    prog = not args.no_progress
    data_cfg, cfg, dag, ev = _settings(args)
    expert_kind = _expert_kind(args)
    mpc_parameters = parse_mpc_parameters(args.mpc_parameter)

    def expert_factory() -> Any:
        return make_expert(expert_kind, args.svm_lpv, mpc_parameters)

    cmd = command_line(parser, sys.argv[2:] if argv is None else argv)
    eps, data_path = _expert_data(args, data_cfg, expert_factory, expert_kind, out, cmd)

    # ---- behaviour cloning
    model, norm, hist = train(eps, cfg, progress=prog)
    acc0 = accuracy(model, norm, eps)
    print(f"trained {hist['epochs_run']} epochs on {hist['windows']} windows in {hist['train_time_s']:.1f} s "
          f"({hist['train_cpu_s']:.1f} s CPU) "
          f"(data loss {hist['final_data_loss']:.4f}, L2 term {hist['final_l2_term']:.4f})")
    print(format_accuracy("behaviour cloning", acc0))
    gap0 = None
    if not args.no_eval:
        m0 = model
        gap0 = evaluate_gap(lambda: core_from(m0, norm), expert_factory, data_cfg, ev)
        print(format_gap("without DAgger", gap0))

    # ---- DAgger
    dlog: list[dict[str, Any]] = []
    acc1, gap1 = acc0, None
    model_bc = model
    if dag.rounds > 0:
        import copy

        model = copy.deepcopy(model)
        model, eps_agg, dlog = dagger(eps, model, norm, cfg, data_cfg, expert_factory, dag.rounds, dag.round_s,
                                      dag.epochs, beta=args.dagger_beta, progress=prog, lr=dagger_lr(cfg, hist))
        acc1 = accuracy(model, norm, eps)
        print(format_accuracy("after DAgger (on the expert data set)", acc1))
        if not args.no_eval:
            m1 = model
            gap1 = evaluate_gap(lambda: core_from(m1, norm), expert_factory, data_cfg, ev)
            print(format_gap("with DAgger", gap1))
    total_train = (hist["train_time_s"] + sum(d["train_time_s"] for d in dlog),
                   hist["train_cpu_s"] + sum(d["train_cpu_s"] for d in dlog))
    # ship the DAgger network only if it narrows the closed-loop gap
    selected = "dagger" if dag.rounds > 0 else "behaviour_cloning"
    if gap0 is not None and gap1 is not None:
        s0, s1 = gap_score(gap0), gap_score(gap1)
        selected = "dagger" if s1 <= s0 else "behaviour_cloning"
        print(f"gap score (mean over speeds of |ΔNOx %| + |Δfuel %| + |Δload error pp|): "
              f"without DAgger {s0:.2f}, with DAgger {s1:.2f} -> shipping {selected}")
        if selected == "behaviour_cloning":
            model = model_bc

    # ---- export and report
    info = _sidecar(args, cmd=cmd,
                    expert=expert_description(expert_factory(), args.svm_lpv if expert_kind == "lpv-mpc" else None),
                    expert_kind=expert_kind, eps=eps, data_path=data_path, data_cfg=data_cfg, cfg=cfg, dag=dag,
                    ev=ev, hist=hist, dlog=dlog, total_train=total_train, acc=(acc0, acc1), gaps=(gap0, gap1),
                    selected=selected, torch_version=torch.__version__)
    export_weights(model, norm, weights, info)
    (out / "report.json").write_text(json.dumps(info, indent=1, default=json_default))
    (out / "report.md").write_text(report_markdown(info, weights))
    print(f"network -> {weights} (+ .json); report -> {out / 'report.json'}; "
          f"training {total_train[0]:.1f} s ({total_train[1]:.1f} s CPU), total {time.perf_counter() - t_start:.1f} s")
    return 0
