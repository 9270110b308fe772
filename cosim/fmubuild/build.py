"""Build every FMU of the project into ``build/fmus/`` (``python -m cosim build``).

Each FMU is self-contained: its thin pythonfmu slave, the modules it runs and
its data artifacts. ``FmuSpec.modules`` lists those modules explicitly (the
shared FMI layer of ``fmu_common/`` and the core's files; tested to be closed
under imports and free of development dependencies), nothing else is copied.
Because every FMU loaded in one process shares ``sys.modules``, the modules go
under a package name unique to the FMU (``engineplant_pkg/fmu_common/...``,
``lpvmpc_pkg/controllers_fmu/...``) and the slave module has a unique name too;
the builder rewrites each absolute import of a project package
(``from fmu_common.fmishell import ...``) to that package
(``from lpvmpc_pkg.fmu_common.fmishell import ...``), the way vendoring tools
do. So the same files import and run from source, and in every FMU.

The FMU's linux64 binary is our own native loader (``fmu_common/native/fmu_loader.c``,
compiled here with the system C compiler); pythonfmu's export library sits beside
it as ``<name>_pythonfmu.so`` and the loader forwards every fmi2 call to it. The
loader finds a Python when the host has no interpreter (``IMPC_FMU_PYTHON``, the
Python that ran this build as recorded in ``resources/python_runtime.cfg``, then
``python3.11``/``python3`` on PATH: docs/python-fmus.md), so C hosts need no
``LD_PRELOAD``/``PYTHONPATH``. Without a C
compiler the build says so and keeps pythonfmu's binary (which then needs
``LD_PRELOAD`` in C hosts). The loader's source is in the FMU's ``sources/``.
ModelStructure declares that no output depends directly on an input (outputs
change only in ``doStep``), so hosts see no algebraic loop.

A build is skipped when a hash of all its inputs matches the stamp of the
last build (``--force`` rebuilds).
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from ..common.provenance import git_commit
from .build_native import (
    CFLAGS,
    FMI2_HEADER,
    NATIVE_SPECS,
    Twin,
    build_lock,
    build_native_fmu,
    c_compiler,
    no_feedthrough,
    up_to_date,
)

REPO = Path(__file__).resolve().parents[2]
DEFAULT_DEST = REPO / "build" / "fmus"
#: the project's top-level packages: their absolute imports are renamed inside an FMU
PROJECT_PACKAGES = ("fmu_common", "controllers_fmu", "fmus")
#: the FMI layer every Python-backed FMU runs
SHELL = ("fmu_common/__init__.py", "fmu_common/signals.py", "fmu_common/fmishell.py")
LOADER_SOURCE = REPO / "fmu_common" / "native" / "fmu_loader.c"
RUNTIME_SCRIPT = REPO / "fmu_common" / "python_runtime.py"
#: how the loader is compiled (also written into the FMU's sources/ for a rebuild elsewhere)
LOADER_CFLAGS = CFLAGS
LOADER_LIBS = ("-ldl", "-lpthread")


@dataclass(frozen=True)
class FmuSpec:
    """How one FMU is assembled (paths relative to the repository root)."""

    name: str  #: model name and file name: ``<name>.fmu``
    slave: str  #: the slave script (its file name is the FMU's unique slave module name)
    package: str  #: unique package name the modules are copied under inside the FMU
    modules: tuple[str, ...]  #: every module the FMU runs (repository paths, packages' ``__init__.py`` too)
    artifacts: tuple[str, ...] = ()  #: data files copied flat into ``resources/``
    requirements: tuple[str, ...] = ("numpy",)  #: third-party packages the FMU imports
    options: dict[str, bool] = field(default_factory=lambda: {"canGetAndSetFMUstate": True})
    #: further data files copied when present (the full-range model and network: an FMU built
    #: without them runs the paper's model and says so if a parameter asks for them)
    optional_artifacts: tuple[str, ...] = ()


ART = "controllers_fmu/artifacts"
_CTRL = ("controllers_fmu/__init__.py", "controllers_fmu/base.py")
_MPC = (*SHELL, *_CTRL,
        *(f"controllers_fmu/lpv/{m}.py" for m in ("__init__", "_io", "arx", "chebyshev", "kernel", "metrics", "svm")),
        *(f"controllers_fmu/mpc/{m}.py" for m in ("__init__", "config", "controller", "fastpath", "problem",
                                                 "fmu_shell", "fmu_parameters")))
SPECS: dict[str, FmuSpec] = {
    s.name: s
    for s in [
        FmuSpec("EnginePlant", "fmus/engineplant_slave.py", "engineplant_pkg",
                (*SHELL, "fmu_common/vec_math.py", "fmus/__init__.py",
                 *(f"fmus/engine/{m}.py" for m in ("__init__", "airpath", "combustion", "model", "params")))),
        FmuSpec("BenchmarkECU", "controllers_fmu/benchmarkecu_slave.py", "benchmarkecu_pkg",
                (*SHELL, *_CTRL, *(f"controllers_fmu/benchmark/{m}.py" for m in ("__init__", "ecu", "maps"))),
                (f"{ART}/benchmark_maps.json",)),
        FmuSpec("LinearMPC", "controllers_fmu/linearmpc_slave.py", "linearmpc_pkg", _MPC,
                (f"{ART}/arx_1500rpm.npz", f"{ART}/arx_1500rpm.json"), ("numpy", "scipy", "daqp")),
        FmuSpec("LpvMPC", "controllers_fmu/lpvmpc_slave.py", "lpvmpc_pkg", _MPC,
                (f"{ART}/svm_lpv_1500rpm.npz", f"{ART}/svm_lpv_1500rpm.json"), ("numpy", "scipy", "daqp"),
                optional_artifacts=(f"{ART}/svm_lpv_full_range.npz", f"{ART}/svm_lpv_full_range.json")),
        FmuSpec("ImitationMPC", "controllers_fmu/imitationmpc_slave.py", "imitationmpc_pkg",
                (*SHELL, *_CTRL, "controllers_fmu/imitation/__init__.py", "controllers_fmu/imitation/core.py"),
                (f"{ART}/imitation_lstm.safetensors", f"{ART}/imitation_lstm.json"), ("numpy", "safetensors"),
                optional_artifacts=(f"{ART}/imitation_lstm_full_range.safetensors",
                                    f"{ART}/imitation_lstm_full_range.json")),
    ]
}

_FROM_PROJECT = re.compile(r"^(\s*from\s+)(" + "|".join(PROJECT_PACKAGES) + r")(?=[\s.])", re.M)
_IMPORT_PROJECT = re.compile(r"^\s*import\s+(" + "|".join(PROJECT_PACKAGES) + r")\b", re.M)


def vendor_imports(text: str, package: str, where: str = "?") -> str:
    """``text`` with every absolute import of a project package moved under ``package``
    (``from fmu_common.x import y`` -> ``from <package>.fmu_common.x import y``). A bare
    ``import fmu_common...`` cannot be renamed that way and is refused."""
    bare = _IMPORT_PROJECT.search(text)
    if bare:
        raise ValueError(f"{where}: write 'from {bare.group(1)}... import ...', not '{bare.group(0).strip()}' "
                         "(the FMU builder renames project imports)")
    return _FROM_PROJECT.sub(rf"\g<1>{package}.\g<2>", text)


def _artifacts(spec: FmuSpec, artifact_dir: Path | None) -> list[Path]:
    """The spec's artifact files, from ``artifact_dir`` (same file names) when given: the
    required ones, then the optional ones that exist."""
    def where(a: str) -> Path:
        return REPO / a if artifact_dir is None else Path(artifact_dir) / Path(a).name

    return [where(a) for a in spec.artifacts] + [p for p in map(where, spec.optional_artifacts) if p.exists()]


def _inputs(spec: FmuSpec, artifact_dir: Path | None = None) -> list[Path]:
    return [REPO / spec.slave, *(REPO / m for m in spec.modules), LOADER_SOURCE, FMI2_HEADER, RUNTIME_SCRIPT,
            Path(__file__),  # this builder: a change to how FMUs are made rebuilds them
            *_artifacts(spec, artifact_dir)]


def input_hash(spec: FmuSpec, artifact_dir: Path | None = None) -> str:
    """Hash of everything that goes into the FMU (code, artifacts, spec, pythonfmu version)."""
    import pythonfmu

    h = hashlib.sha256(repr(spec).encode() + pythonfmu.__version__.encode())
    h.update(python_runtime(spec.requirements).encode())  # the loader's hint, with the requirements' versions
    h.update(repr(c_compiler()).encode())
    for f in _inputs(spec, artifact_dir):
        h.update(str(f.relative_to(REPO) if f.is_relative_to(REPO) else f.name).encode())
        h.update(f.read_bytes() if f.exists() else b"<missing>")
    return h.hexdigest()


def python_runtime(requirements: tuple[str, ...] = ()) -> str:
    """``resources/python_runtime.cfg``: this Python and its versions of ``requirements``, a hint
    for the native loader."""
    spec = importlib.util.spec_from_file_location("_impc_python_runtime", RUNTIME_SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.build_record(requirements)


def compile_loader(out: Path) -> Path | None:
    """Compile the native loader to ``out``; None (with a message) when no C compiler exists."""
    cc = c_compiler()
    if cc is None:
        print("cosim build: no C compiler found (cc/gcc/clang, or $CC): the FMUs keep pythonfmu's own "
              "binary, which C hosts can load only with LD_PRELOAD=libpython3.11.so", file=sys.stderr)
        return None
    cmd = [cc, *LOADER_CFLAGS, f"-I{FMI2_HEADER.parent}", "-o", str(out), str(LOADER_SOURCE), *LOADER_LIBS]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"compiling the native FMU loader failed:\n{' '.join(cmd)}\n{res.stderr}")
    return out


_BUILD_DESCRIPTION = """<?xml version="1.0" encoding="UTF-8"?>
<!-- How binaries/linux64/{name}.so (the native loader) is built from this folder; the
     Python slave's library ({name}_pythonfmu.so) is pythonfmu {pythonfmu}'s prebuilt export library.
     Rebuild: cc {cflags} -o {name}.so fmu_loader.c {libs} -->
<fmiBuildDescription fmiVersion="3.0">
  <BuildConfiguration modelIdentifier="{name}" description="native loader of a Python-backed FMU">
    <SourceFileSet language="C99" compilerOptions="{cflags}">
      <SourceFile name="fmu_loader.c"/>
    </SourceFileSet>
    <!-- header beside it: fmi2_abi.h -->
    <Library name="dl"/>
    <Library name="pthread"/>
  </BuildConfiguration>
</fmiBuildDescription>
"""


def _finish(fmu: Path, name: str, loader: Path | None) -> None:
    """Post-process pythonfmu's archive: our loader as the linux64 binary, its sources, ModelStructure."""
    import pythonfmu

    with zipfile.ZipFile(fmu) as z:
        entries = [(i, z.read(i.filename)) for i in z.infolist()]
    binary = f"binaries/linux64/{name}.so"
    tmp = fmu.with_suffix(".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for info, data in entries:
            if info.filename == "modelDescription.xml":
                data = no_feedthrough(data.decode("utf-8")).encode("utf-8")
            elif info.filename == binary and loader is not None:
                z.writestr(f"binaries/linux64/{name}_pythonfmu.so", data)
                data = loader.read_bytes()
            z.writestr(info.filename, data)
        if loader is not None:
            z.writestr("sources/fmu_loader.c", LOADER_SOURCE.read_bytes())
            z.writestr("sources/fmi2_abi.h", FMI2_HEADER.read_bytes())
            z.writestr("sources/buildDescription.xml", _BUILD_DESCRIPTION.format(
                name=name, pythonfmu=pythonfmu.__version__, cflags=" ".join(LOADER_CFLAGS),
                libs=" ".join(LOADER_LIBS)))
    os.replace(tmp, fmu)


def missing_inputs(spec: FmuSpec, artifact_dir: Path | None = None) -> list[str]:
    """Inputs of ``spec`` that do not exist (an FMU cannot be built without them)."""
    return [str(f) for f in _inputs(spec, artifact_dir) if not f.exists()]


def build_fmu(spec: FmuSpec, dest: Path = DEFAULT_DEST, force: bool = False,
              artifact_dir: Path | None = None) -> Path:
    """Build one FMU into ``dest`` (skipped when its stamp is current) and return its path.

    ``artifact_dir`` replaces ``controllers_fmu/artifacts`` as the source of the
    FMU's data files (``python -m cosim reproduce`` builds from its own artifacts)."""
    from pythonfmu.builder import FmuBuilder

    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    out = dest / f"{spec.name}.fmu"
    stamp = dest / f".{spec.name}.stamp"
    digest = input_hash(spec, artifact_dir)
    if not force and up_to_date(out, stamp, digest):
        return out
    with build_lock(out):
        if not force and up_to_date(out, stamp, digest):
            return out  # built meanwhile by another process
        missing = missing_inputs(spec, artifact_dir)
        if missing:
            raise FileNotFoundError(f"cannot build {spec.name}.fmu: missing {', '.join(missing)}")

        slave_module = Path(spec.slave).stem
        for mod in [m for m in sys.modules if m == slave_module or m.split(".")[0] == spec.package]:
            del sys.modules[mod]  # a rebuild in the same process must import the fresh copy
        with tempfile.TemporaryDirectory(prefix=f"build_{spec.name}_") as tmp:
            stage = Path(tmp)
            pkg = stage / spec.package
            pkg.mkdir()
            (pkg / "__init__.py").write_text(f'"""The modules {spec.name}.fmu runs (python -m cosim build)."""\n')
            for m in spec.modules:
                (pkg / m).parent.mkdir(parents=True, exist_ok=True)
                (pkg / m).write_text(vendor_imports((REPO / m).read_text(), spec.package, m))
            slave = stage / Path(spec.slave).name
            slave.write_text(vendor_imports((REPO / spec.slave).read_text(), spec.package, spec.slave))
            extras = [pkg]
            for a in _artifacts(spec, artifact_dir):
                shutil.copy2(a, stage / a.name)
                extras.append(stage / a.name)
            req = stage / "requirements.txt"
            req.write_text("\n".join(spec.requirements) + "\n")
            runtime = stage / "python_runtime.cfg"
            runtime.write_text(python_runtime(spec.requirements))
            shutil.copy2(RUNTIME_SCRIPT, stage / RUNTIME_SCRIPT.name)
            extras += [runtime, stage / RUNTIME_SCRIPT.name]
            info = stage / "build_info.json"
            info.write_text(json.dumps({"fmu": spec.name, "git_commit": git_commit(),
                                        "command": "python -m cosim build", "inputs_sha256": digest},
                                       indent=2))
            extras += [req, info]
            try:
                FmuBuilder.build_FMU(slave, dest=out, project_files=extras,
                                     **spec.options)
                _finish(out, spec.name, compile_loader(stage / "fmu_loader.so"))
            finally:
                if str(stage) in sys.path:
                    sys.path.remove(str(stage))
        stamp.write_text(digest)
        return out


#: FMUs written in C by us (``cosim/fmubuild/build_native.py``), built when a C compiler exists
NATIVE: tuple[str, ...] = tuple(NATIVE_SPECS)
#: their FMI 3.0 twins: the same model behind the layer's FMI 3.0 face, in ``<name>_fmi3.fmu``
NATIVE_FMI3: tuple[str, ...] = tuple(f"{n}_fmi3" for n in NATIVE_SPECS)
ALL_FMUS: tuple[str, ...] = (*SPECS, *NATIVE, *NATIVE_FMI3)


def twin(name: str, artifact_dir: Path | None = None) -> Twin:
    """The Python FMU ``name`` of :data:`SPECS` as the native builder needs it (its slave, data
    files, requirements and the files its variables derive from)."""
    spec = SPECS[name]
    files = tuple(_artifacts(spec, artifact_dir))
    return Twin(REPO / spec.slave, files, spec.requirements,
                (REPO / spec.slave, *(REPO / m for m in spec.modules), *files))


def build_any(name: str, dest: Path = DEFAULT_DEST, force: bool = False,
              artifact_dir: Path | None = None) -> Path | None:
    """Build one FMU of :data:`ALL_FMUS` (None: a native FMU without a C compiler)."""
    base, fmi3 = (name[:-5], True) if name in NATIVE_FMI3 else (name, False)
    if base in NATIVE_SPECS:
        spec = NATIVE_SPECS[base]
        return build_native_fmu(spec, twin(spec.twin, artifact_dir), dest, force, 3 if fmi3 else 2)
    return build_fmu(SPECS[name], dest, force, artifact_dir)


def ensure_built(names: list[str] | None = None, dest: Path = DEFAULT_DEST, force: bool = False,
                 artifact_dir: Path | None = None) -> dict[str, Path]:
    """Build (if needed) the named FMUs, default every Python-backed one (:data:`SPECS`),
    and return their paths; a native FMU that cannot be built (no C compiler) is left out."""
    built = {n: build_any(n, dest, force, artifact_dir) for n in (names or list(SPECS))}
    return {n: p for n, p in built.items() if p is not None}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cosim build", description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help=f"FMUs to build (default all: {', '.join(ALL_FMUS)})")
    ap.add_argument("--dest", type=Path, default=DEFAULT_DEST, help="output folder (default build/fmus)")
    ap.add_argument("--force", action="store_true", help="rebuild even when up to date")
    args = ap.parse_args(argv)
    unknown = [n for n in args.names if n not in ALL_FMUS]
    if unknown:
        ap.error(f"unknown FMU(s) {unknown}; known: {list(ALL_FMUS)}")
    failed = 0
    for name in args.names or list(ALL_FMUS):
        try:
            path = build_any(name, args.dest, args.force)
            print(f"{name:18s} -> {path if path else 'skipped (no C compiler)'}")
        except Exception as exc:  # noqa: BLE001 - report every FMU, fail at the end
            failed += 1
            print(f"{name:18s} FAILED: {exc}", file=sys.stderr)
    return 1 if failed else 0
