"""The compare's rows on the native FMUs give the numbers of their Python twins' rows."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from cosim import experiments

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="the native FMUs need a C compiler")


def test_the_all_native_bm_row_equals_the_python_bm_row():
    runs = experiments.run_comparison(speeds=(1500.0,), controllers={"BM": "BenchmarkECU"}, n_cycles=200,
                                      executor="inprocess", progress=False, variants={},
                                      native_rows=experiments.NATIVE_ROWS)
    table = experiments.results_table(runs).set_index("controller")
    (label,) = experiments.NATIVE_ROWS
    (by_label,) = runs.values()
    used = sorted(Path(f.path).name for f in by_label[label].scenario.fmus)
    assert used == ["BenchmarkECUNative.fmu", "EnginePlantNative.fmu"], used  # the row ran the C FMUs
    for col in ("mean_nox_ppm", "cum_fuel_mg", "abs_load_error_pct", "nox_max_exceed_ppm"):
        np.testing.assert_allclose(table.loc[label, col], table.loc["BM", col], rtol=1e-9, atol=1e-9, err_msg=col)
    for col in ("NOx_pct", "FQ_pct", "load_error_pct"):
        assert abs(table.loc[label, col]) < 1e-7, col  # relative to BM: nothing
    assert table.loc[label, "nox_violations"] == table.loc["BM", "nox_violations"]
