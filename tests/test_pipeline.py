"""End to end: the main job on the shipped artifacts, and the cached reproduce pipeline."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd

from cosim.studies import experiments


def check_main_job(out: Path) -> None:
    """What the main job's output must hold, end to end: every controller at both speeds and the transient
    scenario, finite metrics, the report's sections and figures, the timing table. Run on the fresh
    compare of ``tests/test_docs.py::main_job`` (the README's main job, run once for both files)."""
    table = pd.read_csv(out / "results_table.csv")
    labels = set(experiments.CONTROLLERS) | set(experiments.VARIANTS) | set(experiments.NATIVE_ROWS)
    assert set(table.controller) == labels
    assert set(table.scenario) == {"1500rpm", "1200rpm", experiments.TRANSIENT.name}
    trans = table[table.scenario == experiments.TRANSIENT.name]
    assert set(trans.controller) == set(experiments.TRANSIENT_RUNS)
    assert (trans.cycles == experiments.TRANSIENT_CYCLES).all()
    assert trans.speed_rpm.isna().all() and set(table.speed_rpm.dropna()) == {1500, 1200}
    assert (table[table.scenario != experiments.TRANSIENT.name].cycles == experiments.N_CYCLES).all()
    assert " nan " not in (out / "report.md").read_text()  # a dash where the paper has no number
    assert table.overshoot_at_fq_max_longest.map(math.isfinite).all()
    for col in ("NOx_pct", "FQ_pct", "load_error_pct", "time_ms"):
        assert table[col].map(math.isfinite).all(), col
    bm = table[table.controller == "BM"]
    assert (bm.NOx_pct == 0).all() and (bm.FQ_pct == 0).all()
    report = (out / "report.md").read_text()
    for needle in ("Results table", "Model accuracy", "Imitation accuracy", "Controller time per cycle",
                   "bm_lmpc_lpvmpc_1500rpm.png", "lpvmpc_vs_imitation_1500rpm.png", "Transient speed and load",
                   "bm_lmpc_lpvmpc_transient.png", "lpvmpc_vs_imitation_full_range_transient.png"):
        assert needle in report
    for png in ("bm_lmpc_lpvmpc_1500rpm.png", "bm_lmpc_lpvmpc_1200rpm.png", "lpvmpc_vs_imitation_1500rpm.png"):
        assert (out / png).stat().st_size > 10_000
    timing = json.loads((out / "results.json").read_text())["timing"]
    assert any("speedup_vs_lpv_mpc" in r and r["controller"] == "Imitative LPV-MPC" for r in timing)


def test_the_cycle_counts_are_the_options(tmp_path):
    """--cycles and --transient-cycles set the runs' lengths (the main job's checks above run at the defaults)."""
    out = tmp_path / "compare"
    assert experiments.main(["--out", str(out), "--cycles", "40", "--transient-cycles", "30", "--no-variants",
                             "--executor", "inprocess"]) == 0
    table = pd.read_csv(out / "results_table.csv")
    trans = table[table.scenario == experiments.TRANSIENT.name]
    assert len(trans) and (trans.cycles == 30).all()
    assert (table[table.scenario != experiments.TRANSIENT.name].cycles == 40).all()


def test_reproduce_quick_runs_all_stages_then_caches(tmp_path, capsys):
    from cosim.studies import reproduce

    out = tmp_path / "rep"
    assert reproduce.main(["--quick", "--out", str(out)]) == 0
    first = capsys.readouterr().out
    for stage in reproduce.STAGES:
        assert f"[{stage.name}] done" in first, first
    assert (out / "report" / "report.md").exists()
    for f in ("benchmark_maps.json", "svm_lpv_1500rpm.npz", "arx_1500rpm.npz", "imitation_lstm.safetensors",
              "svm_lpv_full_range.npz", "arx_full_range.npz", "imitation_lstm_full_range.safetensors"):
        assert (out / "artifacts" / f).exists(), f
    assert reproduce.main(["--quick", "--out", str(out)]) == 0
    second = capsys.readouterr().out
    for stage in reproduce.STAGES:
        assert f"[{stage.name}] cached" in second, second
    # --jobs 2: each stage in a process of its own, a stage once those it needs are done, the same stamps
    three = ("benchmark", "identify", "identify_full")
    keys = {s: json.loads((out / s / "stage.json").read_text())["key"] for s in three}
    assert reproduce.main(["--quick", "--out", str(out), "--jobs", "2", "--force", "--only", *three]) == 0
    third = capsys.readouterr().out
    assert third.index("[identify] done") < third.index("[identify_full] running"), third
    # the ready stage with the longest path to the end first: identify (then the full-range chain) before
    # the benchmark, which the table lists first
    assert third.index("[identify] running") < third.index("[benchmark] running"), third
    assert "[benchmark] done" in third and "[identify_full] done" in third, third
    assert {s: json.loads((out / s / "stage.json").read_text())["key"] for s in keys} == keys
    assert (out / "identify_full" / "log.txt").read_text() in third


def test_the_critical_path_adds_each_stage_to_the_longest_chain_after_it(monkeypatch):
    from cosim.studies import reproduce
    from cosim.studies.reproduce import Stage

    def run(d, art, quick):
        return None

    chain = [Stage("a", (), (), run), Stage("b", (), ("a",), run), Stage("c", (), ("a",), run),
             Stage("d", (), ("b", "c"), run)]
    first = reproduce.critical_path_s(reproduce.STAGES)
    assert set(first) == {st.name for st in reproduce.STAGES}
    assert first["population"] > first["speed_sweep"] and first["imitation_full"] > first["tradeoff"]
    monkeypatch.setattr(reproduce, "COST_HINT_S", {"a": 1.0, "b": 10.0, "c": 3.0, "d": 2.0})
    assert reproduce.critical_path_s(chain) == {"a": 13.0, "b": 12.0, "c": 5.0, "d": 2.0}
