"""The same numbers on every machine: each OpenBLAS kernel this CPU can run and two numpy dispatch
settings, each in its own process (tests/fixtures/same_numbers_probe.py), against this process's default.

What is held, and why (docs/numerics.md):

* the identification (Chebyshev basis, exactly rounded Gram, deterministic Cholesky, a Bayesian search)
  gives **bit-identical** models;
* the imitation network's numpy step gives **bit-identical** commands under every OpenBLAS kernel (its
  mat-vecs run in numpy's own matmul loop, not BLAS) and within ``IMI_REL`` of each command's scale under
  another numpy dispatch (numpy's SIMD ``tanh``/``exp`` differ in the last bit);
* the LPV-MPC (the Python core, LpvMPC.fmu and LpvMPCNative.fmu) on a fixed measurement sequence:
  **bit-identical** (its hot path is plain floats, the model's sums run in a fixed order, daqp is C);
* the Python plant core and the LPV-MPC in closed loop with it (the core, LpvMPC.fmu, LpvMPCNative.fmu):
  **bit-identical** under every OpenBLAS kernel and every numpy dispatch. The plant computes its exp, log
  and powers with ``fmu_common.vec_math`` (only correctly rounded operations, as the native FMUs'
  vec_math.h) and sums in a fixed order. Before (numpy's SIMD ``exp``/``log``/``**``), another numpy
  dispatch moved the plant's outputs in the last bits and the loop's commands by up to 6e-15 of their
  scale; with the old RBF model the same comparison differed by 2e-5 (issue 27): its kernel sums
  cancelled 9 digits.

A kernel the CPU cannot run is not skipped silently: the test names what it ran, and fails if
OPENBLAS_CORETYPE had no effect on any setting (no second kernel compared).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.fmubuild.build import build_any

PROBE = Path(__file__).resolve().parent / "fixtures" / "same_numbers_probe.py"
REPO = Path(__file__).resolve().parents[1]
#: the C LPV-MPC against the Python core in one process, relative to each column's largest magnitude
#: (measured 4.8e-13 absolute on commands up to 80 mg: 6e-15)
MPC_REL = 1e-10
#: the imitation step under another numpy dispatch (np.tanh / np.exp of another instruction set), relative
#: to each command's largest magnitude (measured 1.8e-16 with X86_V3 and X86_V4 off: 1.4e-14 mg on 80 mg,
#: 1.8e-15 CAD on an SOI of -0.016 CAD; bit-identical under every OpenBLAS kernel)
IMI_REL = 1e-13


def _cpu_flags() -> set[str]:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def settings() -> list[tuple[str, dict[str, str]]]:
    flags = _cpu_flags()
    out = [("Prescott", {"OPENBLAS_CORETYPE": "Prescott"})]
    if "avx" in flags:
        out.append(("Sandybridge", {"OPENBLAS_CORETYPE": "Sandybridge"}))
    if {"avx2", "fma"} <= flags:
        out.append(("Haswell", {"OPENBLAS_CORETYPE": "Haswell"}))
    if "avx512f" in flags:
        out.append(("SkylakeX", {"OPENBLAS_CORETYPE": "SkylakeX"}))
    out += [("numpy without X86_V4", {"NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"}),
            ("numpy without X86_V3/V4", {"NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL AVX512_SPR"})]
    return out


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("same_numbers")
    out = {n: build_any(n, d) for n in ("LpvMPCNative", "LpvMPC")}
    assert all(out.values()), "a C compiler is needed to build LpvMPCNative.fmu"
    return out


def _probe(env_extra: dict[str, str], fmus: dict[str, Path]) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES")}
    env.update(env_extra)
    r = subprocess.run([sys.executable, str(PROBE), str(fmus["LpvMPCNative"]), str(fmus["LpvMPC"])], env=env,
                       cwd=REPO, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def _rows(hexrows: list[list[str]]) -> np.ndarray:
    return np.array([[float.fromhex(v) for v in r] for r in hexrows])


def assert_close(got: np.ndarray, want: np.ndarray, rel: float, what: str) -> None:
    """Every element within ``rel`` times the largest magnitude of its column (a command near zero, an
    SOI of -0.016 CAD, is judged on the command's scale, not on its own)."""
    scale = np.abs(want).max(axis=0)
    worst = (np.abs(got - want) / np.where(scale > 0, scale, 1.0)).max()
    assert worst <= rel, f"{what}: {worst:.2e} of the column's scale > {rel:.0e}"


def test_every_kernel_and_dispatch_gives_the_same_numbers(fmus):
    ref = _probe({}, fmus)
    base = {k: _rows(ref[k]) for k in ("lpv_core", "lpv_native", "lpv_fmu")}
    # within one process the Python FMU is the core, and the C MPC is the Python's to a few ulp
    assert np.array_equal(base["lpv_core"], base["lpv_fmu"])
    assert ref["open_loop_core"] == ref["open_loop_fmu"]
    for a, b in (("lpv_native", "lpv_core"), ("open_loop_native", "open_loop_core")):
        assert_close(_rows(ref[a]), _rows(ref[b]), MPC_REL, f"LpvMPCNative against the core ({b})")
    assert np.ptp(base["lpv_core"][:, 0]) > 5.0, "a loop that moves"
    kernels_seen = set(ref["blas"])
    ran = []
    for name, env in settings():
        got = _probe(env, fmus)
        if "OPENBLAS_CORETYPE" in env:  # OpenBLAS may report a kernel by its family name (Prescott: Katmai)
            assert got["blas"] and (env["OPENBLAS_CORETYPE"] != "Haswell" or got["blas"] == ["Haswell"]), \
                (name, got["blas"])
        else:
            assert got["numpy_dispatch"] != ref["numpy_dispatch"], (name, "NPY_DISABLE_CPU_FEATURES had no effect")
        kernels_seen |= set(got["blas"])
        assert got["identify"] == ref["identify"], f"{name}: another identified model"
        for k in ("open_loop_core", "open_loop_fmu", "open_loop_native"):  # the MPC on the same measurements
            assert got[k] == ref[k], f"{name}: {k} moved"
        # the plant's exp/log/power are vec_math's and its sums run in a fixed order: the plant, and the
        # closed loops through it, are the same bits under every kernel and every numpy dispatch
        assert got["plant"] == ref["plant"], f"{name}: the Python plant moved"
        for k in base:
            assert got[k] == ref[k], f"{name}: the closed loop through the Python plant moved ({k})"
        if "OPENBLAS_CORETYPE" in env:
            assert got["imitation"] == ref["imitation"], f"{name}: other imitation commands"
        else:  # numpy's own SIMD tanh/exp differ in the last bit (measured 1.5e-15 relative)
            assert_close(_rows(got["imitation"]), _rows(ref["imitation"]), IMI_REL, f"{name} imitation")
        ran.append(f"{name} ({'/'.join(got['blas'])})")
    assert len(kernels_seen) >= 2, f"only one OpenBLAS kernel compared ({kernels_seen})"
    print("compared:", ", ".join(ran))


#: the CPU paths torch's training could take on another x86-64 machine with AVX2, each selected here by a
#: variable: oneDNN's instruction set, MKL's (the BLAS of torch's x86 wheels) and ATen's vectorised kernels
#: (MKL_ENABLE_INSTRUCTIONS=SSE4_2, a CPU without AVX2, gives another network: MKL_CBWR=AVX2 cannot run there)
TORCH_SETTINGS = [("oneDNN AVX2", {"ONEDNN_MAX_CPU_ISA": "AVX2"}), ("ATen AVX-512", {"ATEN_CPU_CAPABILITY": "avx512"}),
                  ("MKL AVX2", {"MKL_ENABLE_INSTRUCTIONS": "AVX2"}),
                  ("ATen AVX2", {"ATEN_CPU_CAPABILITY": "avx2"})]


def _train_tiny(tmp: Path, env_extra: dict[str, str]) -> bytes:
    env = {k: v for k, v in os.environ.items()
           if k not in ("ONEDNN_MAX_CPU_ISA", "MKL_ENABLE_INSTRUCTIONS", "ATEN_CPU_CAPABILITY", "MKL_CBWR")}
    env.update(env_extra)
    art = tmp / "art"
    r = subprocess.run([sys.executable, "-m", "cosim", "train-imitation", "--quick", "--expert", "synthetic",
                        "--no-eval", "--dagger-rounds", "0", "--epochs", "3", "--total-s", "30", "--no-progress",
                        "--out", str(tmp / "out"), "--artifacts", str(art)],
                       env=env, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return (art / "imitation_lstm.safetensors").read_bytes()


def test_training_gives_the_same_network_on_every_cpu_path(tmp_path):
    """The imitation network trained (a short run of train-imitation) under each CPU path torch could take
    on another x86-64 machine with AVX2 is the same network, bit for bit (the file too): the training runs
    without oneDNN and with MKL's reproducible mode (cosim.imitation.training), and the file's header is
    written in a fixed order (cosim.imitation.export.canonical_header). With oneDNN on, ONEDNN_MAX_CPU_ISA
    gave another network. (ATen's scalar kernels, ATEN_CPU_CAPABILITY=default, the path of a CPU without
    AVX2, still give another one: docs/numerics.md.)"""
    ref = _train_tiny(tmp_path / "ref", {})
    for name, env in TORCH_SETTINGS:
        assert _train_tiny(tmp_path / name.replace(" ", "_"), env) == ref, f"{name}: another network"
