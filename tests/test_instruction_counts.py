"""``benchmarks/bench_native.py --instructions``: callgrind counts each native core's instructions per
step in the timed C loop. The counts are the step's alone (the harness zeroes before and dumps after
each call): the imitation network's step costs the same every cycle, the LPV-MPC's varies with its
SQP iterations, and a step that does more work counts more."""

from __future__ import annotations

import importlib.util
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
pytestmark = pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")


def _bench():
    sys.path.insert(0, str(BENCH))
    spec = importlib.util.spec_from_file_location("bench_native", BENCH / "bench_native.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_instruction_counts_are_per_step_and_follow_the_work(native_fmus, tmp_path):
    bench = _bench()
    pin, cin = bench.closed_loop_cycles(40, 3, 1500.0)
    imi = bench.count_c_core(native_fmus["ImitationMPCNative"], cin, tmp_path / "a")
    lpv = bench.count_c_core(native_fmus["LpvMPCNative"], cin, tmp_path / "b")
    assert imi["cycles"] == lpv["cycles"] == 40
    assert 1_000 < imi["median"] < 1_000_000 and imi["max"] <= 1.01 * imi["median"]  # a fixed-cost network
    assert lpv["max"] > 1.5 * lpv["median"]  # some cycles run more SQP iterations
    # a longer input (the same cycles twice) gives the same per-step figures for the fixed-cost network
    twice = bench.count_c_core(native_fmus["ImitationMPCNative"], np.vstack([cin, cin]), tmp_path / "c")
    assert twice["cycles"] == 80 and abs(twice["median"] - imi["median"]) <= 0.01 * imi["median"]


def test_the_worst_case_bound_holds_the_caps_and_every_counted_cycle(native_fmus, tmp_path):
    """``lpv_worst_case``: the caps' most evaluations and QPs a cycle (three runs of max_iterations + 5 and
    max_iterations + 1), unit costs from cycles that took one evaluation and no QP and from the rest, and
    the Python twin's evaluations and QPs on the same cycles within the caps."""
    bench = _bench()
    _pin, cin = bench.closed_loop_cycles(300, 3, 1500.0)  # the first cycles are transients: none settled
    counts = np.array(bench.count_c_core(native_fmus["LpvMPCNative"], cin, tmp_path / "b")["per_cycle"])
    wc = bench.lpv_worst_case(counts, cin, 0.1)
    assert (wc["e_max"], wc["q_max"]) == (3 * (wc["cap"] + 5), 3 * (wc["cap"] + 1))
    assert wc["settled_cycles"] > 0 and wc["c_e"] > 0 and wc["c_q"] > 0
    assert wc["evals_max"] <= wc["e_max"] and wc["qps_max"] <= wc["q_max"]
    assert counts.max() <= wc["bound"] and wc["bound_us"] == wc["bound"] * 0.1e-3
