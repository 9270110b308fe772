"""Using the native FMUs: built by ``python -m cosim build``, named in scenario files, exported as
an SSP that libcosim runs, loaded by a plain C host with an empty environment, and fuzzed like the
Python FMUs (cosim.reliability)."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

from cosim import reliability as rel
from cosim.fmubuild.build import ALL_FMUS, NATIVE, build_any
from cosim.interop.ssp import export_ssp, run_in_libcosim
from cosim.sim.master import simulate
from cosim.sim.scenario import closed_loop_scenario, load_scenario

NAMES = ("EnginePlantNative", "BenchmarkECUNative", "ImitationMPCNative", "LinearMPCNative", "LpvMPCNative")
ZERO = ("host_crashes", "hangs", "escaped_exceptions", "fatal_status", "bad_commands", "bad_outputs",
        "silent_rejections", "accepted_nonfinite", "corrupted_states")


@pytest.fixture(scope="module")
def natives(project_fmus):
    dest = next(iter(project_fmus.values())).parent
    return {name: build_any(name, dest) for name in (*NAMES, *(f"{n}_fmi3" for n in NAMES))}


def test_build_knows_the_native_fmus():
    assert set(NAMES) <= set(NATIVE) and set(NAMES) <= set(ALL_FMUS)


def test_all_native_scenario_file_and_ssp_in_libcosim(natives, tmp_path):
    """A scenario file naming the native plant and the native BM runs in our master, and its SSP
    runs in libcosim with the same numbers bit for bit (Jacobi order, as libcosim steps)."""
    sc = closed_loop_scenario(str(natives["BenchmarkECUNative"]), 1500.0, 150, seed=7,
                     plant=str(natives["EnginePlantNative"]), plant_parameters={"noise_on": False, "seed": 7})
    sc.write(tmp_path / "native.json")
    text = (tmp_path / "native.json").read_text()
    assert "EnginePlantNative.fmu" in text and "BenchmarkECUNative.fmu" in text
    sc = load_scenario(tmp_path / "native.json")
    ssp = export_ssp(sc, tmp_path / "native.ssp")
    members = set(zipfile.ZipFile(ssp).namelist())
    assert {"resources/EnginePlantNative.fmu", "resources/BenchmarkECUNative.fmu"} <= members
    observe = {"plant": ["torque_Nm", "nox_ppm", "p_man_kPa"], "ctrl": ["fuel_mg", "soi_deg_atdc", "vgt_pct_open"]}
    lc = run_in_libcosim(ssp, 150, observe)
    ours = simulate(sc, ordering="jacobi")
    assert ours.ok, ours.error
    for col, values in lc.items():
        assert np.array_equal(ours.data[col].to_numpy(), values), col


def test_plain_c_host_with_an_empty_environment(natives, chost, tmp_path):
    """Our C host (tests/native/chost.c) loads each native FMU with ``env -i`` (no Python, no
    variables) and steps it 200 cycles."""
    import subprocess

    for name in NAMES:  # the FMI 2.0 FMUs (test_fmi3.py runs the FMI 3.0 twins in chost3)
        path = natives[name]
        where = tmp_path / name
        with zipfile.ZipFile(path) as z:
            z.extractall(where)
        md = read_model_description(str(path))
        outs = [str(v.valueReference) for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
        r = subprocess.run([str(chost), str(where / "binaries" / "linux64" / f"{name}.so"),
                            (where / "resources").as_uri(), md.guid, "0.08", "200", *outs],
                           capture_output=True, text=True, env={}, timeout=60)
        assert r.returncode == 0, r.stderr
        values = [float(line.split("=")[1]) for line in r.stdout.split()]
        assert len(values) == len(outs) and all(np.isfinite(values))
        deps = subprocess.run(["ldd", str(where / "binaries" / "linux64" / f"{name}.so")], capture_output=True,
                              text=True).stdout
        assert "python" not in deps, deps


@pytest.mark.parametrize("name", [*NAMES, *(f"{n}_fmi3" for n in NAMES)])
def test_fuzz(natives, name):
    """The reliability fuzz (NaN, inf, huge, negative and zero steps, calls out of order, state
    round trips), of each FMI 2.0 FMU and its FMI 3.0 twin: no crash, no fatal status, no non-finite
    output, every rejection logged, the state untouched by every rejected call."""
    r = rel.fuzz_fmu(natives[name], name, n_cases=150, seed=11)
    assert r["cases_run"] == 150
    assert {k: r[k] for k in ZERO} == dict.fromkeys(ZERO, 0), json.dumps(r, indent=1)[:3000]
    assert r["statuses"].get("2", 0) > 10  # the adversarial calls were really rejected (fmi2Discard)


def test_without_mingw_the_build_says_so_once_and_ships_linux64_only(tmp_path, monkeypatch, capsys):
    import shutil as sh

    from cosim.fmubuild import build_native

    real = sh.which
    monkeypatch.setattr(build_native.shutil, "which", lambda n: None if n == build_native.MINGW else real(n))
    monkeypatch.setattr(build_native, "_NOTED", [])
    paths = [build_any(name, tmp_path) for name in ("BenchmarkECUNative", "ImitationMPCNative")]
    err = capsys.readouterr().err
    assert err.count(f"{build_native.MINGW} not found") == 1, err
    for p in paths:
        names = zipfile.ZipFile(p).namelist()
        assert not any(n.startswith("binaries/win64/") for n in names) and any(
            n.startswith("binaries/linux64/") for n in names)


def test_each_models_c_lives_beside_its_twin_and_the_fmu_carries_it_unchanged(natives):
    """The floor plan: fmu_common/native holds only what every native FMU shares (the FMI layer, its faces,
    the ABI headers, vec_math.h, the Python FMUs' loader); each model's C sits in a native/ folder of its
    Python twin's package; each FMU's sources/ carry those files byte for byte."""
    import re
    from pathlib import Path

    from cosim.fmubuild.build_native import CORE, FACES, NATIVE_DIR, NATIVE_SPECS, REPO

    assert {p.name for p in NATIVE_DIR.iterdir()} == {*CORE, *FACES[2], *FACES[3], "fmu_loader.c"}
    for name, spec in NATIVE_SPECS.items():
        model = Path(spec.model)
        assert model.parent.name == "native" and (REPO / model.parent.parent / "__init__.py").is_file(), spec.model
        z = zipfile.ZipFile(natives[name])
        for where in (spec.model, *spec.extra):
            p = REPO / where
            files = sorted(p.iterdir()) if p.is_dir() else [p]
            for f in files:
                member = f"sources/{p.name}/{f.name}" if p.is_dir() else f"sources/{f.name}"
                assert z.read(member) == f.read_bytes(), (name, member)
    # no circle: the MPC core (mpc_core.c, mpc_qp.c) names no function the FMU model (mpc_model.c) defines
    mpc = REPO / "controllers_fmu" / "mpc" / "native"
    defined = set(re.findall(r"^(?!static)[A-Za-z_][\w \*]*?\b(\w+)\([^;{]*\)\s*\{", (mpc / "mpc_model.c").read_text(),
                             re.M))
    for core in ("mpc_core.c", "mpc_qp.c", "mpc_core.h", "mpc_qp.h"):
        used = set(re.findall(r"\b(\w+)\s*\(", (mpc / core).read_text()))
        assert not used & defined, (core, used & defined)


# ----------------------------------------------------------------------------- the object cache
def test_the_object_cache_gives_the_binaries_a_fresh_compile_gives_and_is_reused(tmp_path, monkeypatch):
    """A build with the object cache and one without give the same binary bytes; a second build
    with the cache compiles nothing (every object is already there, none rewritten); a header a
    source includes is part of that source's key."""
    from cosim.fmubuild import build_native
    from cosim.fmubuild.build import build_any

    def binaries(fmu):
        z = zipfile.ZipFile(fmu)
        return {n: z.read(n) for n in z.namelist() if n.startswith("binaries/")}

    cache = tmp_path / "obj"
    monkeypatch.setenv("IMPC_OBJ_CACHE", str(cache))
    moved = []
    real_replace = build_native.os.replace

    def replace(src, dst):  # an object is moved within the cache's folder only (a tmpfs /tmp: no rename across)
        moved.append((Path(src).parent, Path(dst).parent))
        return real_replace(src, dst)

    monkeypatch.setattr(build_native.os, "replace", replace)
    with_cache = binaries(build_any("BenchmarkECUNative", tmp_path / "a"))
    assert moved and all(a == b == cache for a, b in moved if b == cache), moved
    objs = {p: p.stat().st_mtime_ns for p in cache.iterdir()}
    assert objs and all(p.suffix == ".o" for p in objs)
    calls = []
    real = build_native._run_all
    monkeypatch.setattr(build_native, "_run_all", lambda jobs, cwd: (calls.append(len(jobs)), real(jobs, cwd)))
    assert binaries(build_any("BenchmarkECUNative", tmp_path / "b")) == with_cache
    assert calls[0] == 0 and {p: p.stat().st_mtime_ns for p in cache.iterdir()} == objs  # nothing compiled
    monkeypatch.setenv("IMPC_OBJ_CACHE", "")
    assert binaries(build_any("BenchmarkECUNative", tmp_path / "c")) == with_cache
    assert calls[2] > 0 and set(cache.iterdir()) == set(objs)

    files = {"m.c": '#include "a.h"\nint f(void);\n', "a.h": '#include "sub/b.h"\n', "sub/b.h": '#include "c.h"\n',
             "sub/c.h": "", "c.h": "", "other.h": ""}
    assert build_native.included(files, "m.c") == ["a.h", "m.c", "sub/b.h", "sub/c.h"]
