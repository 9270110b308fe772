"""The native FMUs: FMI 2.0 and FMI 3.0 co-simulation FMUs written in C (no Python at run time).

Every native FMU is one model (its C beside its Python twin: ``fmus/engine/native/``,
``controllers_fmu/{benchmark,imitation,mpc}/native/``) over the one shared FMI layer in
``fmu_common/native/`` (the core ``fmu_layer.c`` with its face ``fmi2_cs.c`` or ``fmi3_cs.c``, the
model contract ``fmu_model.h``), plus generated C: the model's data
(network weights, maps, plant parameters) exported by :mod:`cosim.fmubuild.export_c` with the SHA-256 of
its source in the header comment, and ``fmu_vars.h``, the variable table. A native FMU stands in
for a Python FMU, its *twin*: the variable table and ``modelDescription.xml`` are taken from the
twin's own declarations (its slave class is instantiated here, as pythonfmu's builder does, and
asked for its XML), so names, value references, causalities, variabilities, start values, units
and descriptions are the twin's; only the model name, identifier, GUID, the CoSimulation flags
(``needsExecutionTool="false"``, ``canSerializeFMUstate="true"``) and ``<SourceFiles>`` change
(and the variables a spec drops, e.g. the imitation twin's ``network`` choice).

Assembled by ``python -m cosim build`` (``cosim.fmubuild.build`` calls :func:`build_native_fmu` with the
twin; this module imports nothing from ``cosim.fmubuild.build``):

1. the twin's modelDescription -> ``fmu_vars.h``; the spec's generator -> the data sources;
2. the layer + the model + the generated sources, compiled with the system C compiler into
   ``binaries/linux64/<name>.so`` (FMI 3.0: ``x86_64-linux``); when ``x86_64-w64-mingw32-gcc`` is on
   PATH also into ``binaries/win64/<name>.dll`` (``x86_64-windows``; ``-static``: no DLL beside it),
   else a one-line note; FMI 3.0 also into ``binaries/aarch64-linux/`` when
   ``aarch64-linux-gnu-gcc`` is on PATH;
3. every source in ``sources/`` with ``buildDescription.xml``, so any tool can compile the FMU
   for its platform (e.g. ``fmpy compile``); the data's provenance JSON (when it has one) in
   ``resources/``.

Without a C compiler a native FMU is skipped, with a message.
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import os
import re
import shutil
import subprocess
import sys
import tempfile
import uuid
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from . import export_c

REPO = Path(__file__).resolve().parents[2]
NATIVE_DIR = REPO / "fmu_common" / "native"
FMI2_HEADER = NATIVE_DIR / "fmi2_abi.h"  #: FMI 2.0 types, shared by all our C code
#: the shared FMI layer of every native FMU: its version-free core, the model contract, the own math ...
CORE = ("fmu_layer.c", "fmu_layer.h", "fmu_model.h", "vec_math.h", "fmi2_abi.h")
#: ... and its face for each FMI version (the exported functions), with that version's types
FACES = {2: ("fmi2_cs.c",), 3: ("fmi3_cs.c", "fmi3_abi.h")}
#: the binaries' folders per FMI version: linux64 / x86_64-linux, win64 / x86_64-windows
PLATFORMS = {2: {"linux": "linux64", "windows": "win64"},
             3: {"linux": "x86_64-linux", "windows": "x86_64-windows", "aarch64": "aarch64-linux"}}
#: the options every build of our C takes, on every platform: no contraction of a*b + c into a fused
#: multiply-add (GCC contracts by default outside ISO mode; aarch64 and AVX2 targets have FMA) and sqrt
#: as the instruction (no errno path), so that the native FMUs' arithmetic, with vec_math.h's own
#: exp and log, gives the same bits wherever it is compiled (docs/numerics.md)
PORTABLE_CFLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-math-errno")
#: how our C is compiled for linux64 (the native FMUs and the Python FMUs' loader)
CFLAGS = (*PORTABLE_CFLAGS, "-fPIC", "-shared", "-fvisibility=hidden")
#: the win64 cross-compiler, and its flags (static: the DLL needs no MinGW runtime beside it; no time stamp
#: and the default image base, not one the linker picks per link: the same DLL bytes from every build; GNU
#: ld's long options with one dash, which it takes as with two, since buildDescription.xml's comment
#: quotes these flags and an XML comment cannot hold a double hyphen)
MINGW = "x86_64-w64-mingw32-gcc"
WIN_CFLAGS = (*PORTABLE_CFLAGS, "-shared", "-static", "-Wl,-no-insert-timestamp", "-Wl,-disable-auto-image-base")
#: the aarch64 Linux cross-compiler (Debian: gcc-aarch64-linux-gnu), for the FMI 3.0 FMUs' aarch64-linux
#: binary; FMI 2.0 names no platform for aarch64 (its platforms are {linux,win,darwin}{32,64}), so the
#: FMI 2.0 FMUs get none
AARCH64 = "aarch64-linux-gnu-gcc"


def c_compiler() -> str | None:
    """The system C compiler (``$CC``, else cc/gcc/clang), or None."""
    for cand in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    return None


def no_feedthrough(xml: str) -> str:
    """Declare in ModelStructure that no output depends directly on any input (outputs change
    only in doStep, so hosts see no algebraic loop)."""
    def fix(block: re.Match[str]) -> str:
        return re.sub(r'<Unknown index="(\d+)"\s*/>', r'<Unknown index="\1" dependencies=""/>', block.group(0))
    return re.sub(r"<Outputs>.*?</Outputs>", fix, xml, flags=re.S)


@dataclass(frozen=True)
class Twin:
    """The Python FMU a native FMU stands in for, as ``cosim.fmubuild.build`` describes it."""

    slave: Path  #: its slave script (the variables are declared there)
    files: tuple[Path, ...]  #: the data files its constructor reads from ``resources/``
    requirements: tuple[str, ...]  #: the packages its constructor checks
    inputs: tuple[Path, ...]  #: every file its variable table derives from (hashed)


@dataclass(frozen=True)
class NativeSpec:
    """How one native FMU is assembled."""

    name: str  #: model name, identifier and file name
    twin: str  #: the Python FMU (a key of ``cosim.fmubuild.build.SPECS``) it stands in for
    model: str  #: the model's C file, relative to the repository (beside its Python twin's core)
    #: the generated data sources: {file name: text} from the twin's data files by name
    generate: Callable[[dict[str, Path]], dict[str, str]]
    description: str
    data: tuple[str, ...] = ()  #: the twin data files (by name) the generator reads
    drop: tuple[str, ...] = ()  #: twin variables left out (the last ones, so value references stay)
    #: the JSON copied into resources/ (by name, from the twin's files) for the data's provenance
    #: (the benchmark's is its maps file itself, so tools read its command box from there), if any
    provenance: str | None = None
    #: further C files the model is compiled with, relative to the repository (a folder: its files, kept in
    #: a folder of that name under sources/ and not compiled on their own: a vendored library a model #includes)
    extra: tuple[str, ...] = ()
    #: the values each String variable may take ({name: choices}; see :func:`vars_header`)
    choices: tuple[tuple[str, tuple[str, ...]], ...] = ()


#: the MPC FMUs' C: the core, the QP call (beside the Python MPC), the vendored daqp (its LICENSE and VERSION
#: beside it, in controllers_fmu/mpc/native/vendor/daqp)
_MPC_DIR = "controllers_fmu/mpc/native"
_MPC_C = tuple(f"{_MPC_DIR}/{f}" for f in ("mpc_core.c", "mpc_core.h", "mpc_qp.c", "mpc_qp.h", "vendor/daqp"))
#: scheduling_method of the MPC FMUs (controllers_fmu/mpc/fmu_parameters.py), the default first
_METHODS = ("scheduling_method", ("newton", "frozen", "gauss_newton"))


NATIVE_SPECS: dict[str, NativeSpec] = {
    s.name: s
    for s in [
        NativeSpec("ImitationMPCNative", "ImitationMPC", "controllers_fmu/imitation/native/imitation_model.c",
                   lambda f: export_c.imitation_sources(f["imitation_lstm.safetensors"]),
                   "Imitative LPV-MPC (LSTM network cloning the LPV-MPC) in C, no Python needed; "
                   "one doStep = one engine cycle",
                   data=("imitation_lstm.safetensors",), drop=("network",), provenance="imitation_lstm.json"),
        NativeSpec("BenchmarkECUNative", "BenchmarkECU", "controllers_fmu/benchmark/native/benchmark_model.c",
                   lambda f: export_c.benchmark_sources(f["benchmark_maps.json"]),
                   "Production-style feed-forward benchmark ECU (BM) in C, no Python needed: FQ, SOI, VGT maps "
                   "over torque demand x speed (bilinear), smoke limiter from P_man, per-cycle rate limits; "
                   "one doStep = one engine cycle",
                   data=("benchmark_maps.json",), provenance="benchmark_maps.json"),
        NativeSpec("EnginePlantNative", "EnginePlant", "fmus/engine/native/engine_model.c",
                   lambda f: export_c.engine_sources(),
                   "Cummins QSB4.5 160 diesel in C, no Python needed: mean-value air path with VGT, per-cycle "
                   "combustion and thermal NOx; one doStep = one engine cycle (120/n s)"),
        NativeSpec("LinearMPCNative", "LinearMPC", f"{_MPC_DIR}/mpc_model.c",
                   lambda f: export_c.arx_sources(f["arx_1500rpm.npz"]),
                   "Linear MPC on the ARX model (paper Sec. 5, eq. 18) in C, no Python needed; QPs by the "
                   "vendored daqp; one doStep = one engine cycle",
                   data=("arx_1500rpm.npz",), provenance="arx_1500rpm.json", extra=_MPC_C, choices=(_METHODS,)),
        NativeSpec("LpvMPCNative", "LpvMPC", f"{_MPC_DIR}/mpc_model.c",
                   lambda f: export_c.lpv_sources(f["svm_lpv_1500rpm.npz"], (f["svm_lpv_full_range.npz"],)),
                   "LPV-MPC on the SVM-LPV model (paper Sec. 5) in C, no Python needed: SQP with the Newton "
                   "step, QPs by the vendored daqp; one doStep = one engine cycle",
                   data=("svm_lpv_1500rpm.npz", "svm_lpv_full_range.npz"), provenance="svm_lpv_1500rpm.json",
                   extra=_MPC_C,
                   choices=(_METHODS, ("model", ("svm_lpv_1500rpm", "svm_lpv_full_range")))),
    ]
}


def _twin_description(twin: Twin) -> ET.Element:
    """The twin's modelDescription.xml as pythonfmu writes it, from its slave class declared in
    ``twin.slave`` (instantiated with a resources folder holding its data files)."""
    from pythonfmu import Fmi2Slave

    name = f"_impc_twin_{twin.slave.stem}"
    spec = importlib.util.spec_from_file_location(name, twin.slave)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    classes = [c for _, c in inspect.getmembers(mod, inspect.isclass)
               if issubclass(c, Fmi2Slave) and c.__module__ == name]
    if len(classes) != 1:
        raise RuntimeError(f"{twin.slave}: expected one FMU slave class, found {[c.__name__ for c in classes]}")
    with tempfile.TemporaryDirectory(prefix="twin_resources_") as res:
        for f in twin.files:
            shutil.copy2(f, Path(res) / f.name)
        (Path(res) / "requirements.txt").write_text("\n".join(twin.requirements) + "\n")
        xml = classes[0](instance_name="twin", resources=res).to_xml()
    xml.attrib.pop("generationDateAndTime", None)  # the native FMU is reproducible byte for byte
    return ET.fromstring(no_feedthrough(ET.tostring(xml, encoding="unicode")))


def _drop(md: ET.Element, names: tuple[str, ...]) -> None:
    """Leave out the twin variables ``names``; they must be the last ones, so that every other
    value reference and the ModelStructure indices stay."""
    mv = md.find("ModelVariables")
    svs = mv.findall("ScalarVariable")
    tail = [v.get("name") for v in svs[len(svs) - len(names):]] if names else []
    if sorted(tail) != sorted(names):
        raise ValueError(f"the variables to drop {names} are not the last ones of the twin ({tail})")
    for v in svs[len(svs) - len(names):]:
        mv.remove(v)


_TYPES = {"Real": "FMU_REAL", "Integer": "FMU_INTEGER", "Boolean": "FMU_BOOLEAN", "String": "FMU_STRING"}
_CAUSALITIES = {"input": "FMU_INPUT", "output": "FMU_OUTPUT", "parameter": "FMU_PARAMETER", "local": "FMU_LOCAL"}


def vars_header(md: ET.Element, guid: str, choices: dict[str, tuple[str, ...]] | None = None) -> str:
    """``fmu_vars.h``: the variable table of the FMU (``FMU_VARS``, one ``VR_<name>`` per variable).

    A String variable takes one of ``choices[name]`` (its value is held as the index; ``VR_<name>_<CHOICE>``
    names each index); its start value must be one of them."""
    choices = choices or {}
    svs = md.find("ModelVariables").findall("ScalarVariable")
    if [int(v.get("valueReference")) for v in svs] != list(range(len(svs))):
        raise ValueError("the native layer expects value references 0..n-1 in order")
    rows, vrs, lists = [], [], []
    for i, v in enumerate(svs):
        name = v.get("name")
        kind = next((t for t in _TYPES if v.find(t) is not None), None)
        if kind is None:
            raise ValueError(f"variable {name}: only Real, Integer, Boolean and String are supported")
        start = v.find(kind).get("start", "0")
        extra = ""
        if kind == "String":
            opts = choices.get(name)
            if not opts or start not in opts:
                raise ValueError(f"String variable {name}: start {start!r} not among its choices {opts}")
            lists.append(f"static const char *const CHOICES_{name}[] = {{"
                         + ", ".join(f'"{o}"' for o in opts) + ", NULL};")
            vrs += [f"#define VR_{name}_{re.sub(r'[^0-9A-Za-z]', '_', o).upper()} {k}" for k, o in enumerate(opts)]
            value, extra = float(opts.index(start)), f", CHOICES_{name}"
        else:
            value = {"true": 1.0, "false": 0.0}.get(start, None)
            value = float(start) if value is None else value
        rows.append(f'    {{"{name}", {_TYPES[kind]}, {_CAUSALITIES[v.get("causality", "local")]}, '
                    f"{value!r}{extra}}},")
        vrs.append(f"#define VR_{name} {i}u")
    return "\n".join([
        f"/* fmu_vars.h - generated by python -m cosim build from {md.get('modelName')}'s variables */",
        "#ifndef IMPC_FMU_VARS_H", "#define IMPC_FMU_VARS_H", "#include <stddef.h>", '#include "fmu_model.h"',
        f'#define FMU_GUID "{guid}"', f"#define FMU_N_VARS {len(svs)}u", *vrs, *lists,
        "static const FmuVar FMU_VARS[FMU_N_VARS] = {", *rows, "};", "#endif", ""])


def _model_description(md: ET.Element, spec: NativeSpec, guid: str, sources: list[str]) -> str:
    md.set("modelName", spec.name)
    md.set("guid", guid)
    md.set("generationTool", "imitative-mpc-ci-engine: python -m cosim build (C, cosim.fmubuild.build_native)")
    md.set("description", spec.description)
    cs = md.find("CoSimulation")
    cs.set("modelIdentifier", spec.name)
    cs.set("needsExecutionTool", "false")
    cs.set("canGetAndSetFMUstate", "true")
    cs.set("canSerializeFMUstate", "true")
    files = ET.SubElement(cs, "SourceFiles")
    for s in sources:
        ET.SubElement(files, "File", name=s)
    ET.indent(md, "\t")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(md, encoding="unicode") + "\n"


_FMI3_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}


def model_description_3(md: ET.Element, spec: NativeSpec, token: str) -> str:
    """The FMI 3.0 ``modelDescription.xml`` of ``spec`` from the same variable table as the 2.0 one
    (the twin's, ``md``): the same names, value references, causalities, variabilities, initial and
    start values and descriptions, each FMI 2.0 type as its FMI 3.0 type (Real as Float64, Integer as
    Int32), no output depending directly on an input."""
    out = ET.Element("fmiModelDescription", {
        "fmiVersion": "3.0", "modelName": spec.name, "instantiationToken": token, "description": spec.description,
        "generationTool": "imitative-mpc-ci-engine: python -m cosim build (C, cosim.fmubuild.build_native, FMI 3.0)",
        **{k: md.get(k) for k in ("author", "license", "version", "variableNamingConvention") if md.get(k)}})
    ET.SubElement(out, "CoSimulation", {
        "modelIdentifier": spec.name, "needsExecutionTool": "false", "canBeInstantiatedOnlyOncePerProcess": "false",
        "canGetAndSetFMUState": "true", "canSerializeFMUState": "true", "providesDirectionalDerivatives": "false",
        "providesAdjointDerivatives": "false", "canHandleVariableCommunicationStepSize": "true",
        "maxOutputDerivativeOrder": "0", "providesIntermediateUpdate": "false",
        "canReturnEarlyAfterIntermediateUpdate": "false", "hasEventMode": "false"})
    cats = md.find("LogCategories")
    if cats is not None:
        c3 = ET.SubElement(out, "LogCategories")
        for c in cats:
            ET.SubElement(c3, "Category", {k: v.replace("fmi2", "fmi3") for k, v in c.attrib.items()})
    de = md.find("DefaultExperiment")
    if de is not None:
        ET.SubElement(out, "DefaultExperiment", dict(de.attrib))
    mv = ET.SubElement(out, "ModelVariables")
    svs = md.find("ModelVariables").findall("ScalarVariable")
    # FMI 3.0 wants its independent variable declared: time, one value reference past the table's
    ET.SubElement(mv, "Float64", name="time", valueReference=str(len(svs)), causality="independent",
                  variability="continuous", description="[s] simulation time (the end of the last step)")
    outputs = []
    for v in svs:
        kind = next(t for t in _FMI3_TYPES if v.find(t) is not None)
        attrs = {k: v.get(k) for k in ("name", "valueReference", "description", "causality", "variability", "initial")
                 if v.get(k) is not None}
        start = v.find(kind).get("start")
        var = ET.SubElement(mv, _FMI3_TYPES[kind], attrs)
        if start is not None:
            if kind == "String":
                ET.SubElement(var, "Start", value=start)
            else:
                var.set("start", start)
        for bound in ("min", "max"):
            if v.find(kind).get(bound) is not None:
                var.set(bound, v.find(kind).get(bound))
        if attrs.get("causality") == "output":
            outputs.append(attrs["valueReference"])
    ms = ET.SubElement(out, "ModelStructure")
    for vr in outputs:
        ET.SubElement(ms, "Output", valueReference=vr, dependencies="")
    ET.indent(out, "\t")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(out, encoding="unicode") + "\n"


def build_description(name: str, sources: list[str]) -> str:
    """``sources/buildDescription.xml``: how to compile the binary from ``sources/`` alone."""
    files = "\n".join(f'      <SourceFile name="{s}"/>' for s in sources)
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<!-- Rebuild binaries/<platform>/{name}.<so|dll|dylib> from this folder, e.g.
     linux64: cc {' '.join(CFLAGS)} -o {name}.so {' '.join(sources)} -lm
     win64:   {MINGW} {' '.join(WIN_CFLAGS)} -o {name}.dll {' '.join(sources)}
     darwin64: cc {' '.join(PORTABLE_CFLAGS)} -dynamiclib -o {name}.dylib {' '.join(sources)}
     The generated files name their source artifact and its SHA-256 in their header comment. -->
<fmiBuildDescription fmiVersion="3.0">
  <BuildConfiguration modelIdentifier="{name}">
    <SourceFileSet language="C99" compilerOptions="{' '.join(PORTABLE_CFLAGS)}">
{files}
    </SourceFileSet>
    <Library name="m"/>
  </BuildConfiguration>
</fmiBuildDescription>
"""


#: compiled objects of the native FMUs' sources, shared by every build on this machine (the test suite's
#: workers, ``reproduce``'s own FMU folder, ``build/fmus``): one file per (compiler, flags, source and the
#: headers it includes), so daqp's translation unit (``mpc_qp.c``, ~5 s at -O3 per platform), the same in
#: the linear and the LPV MPC and in their FMI 2.0 and 3.0 builds, is compiled once per platform.
#: ``$IMPC_OBJ_CACHE`` moves it; an empty value turns it off. Objects are compiled from the source's
#: bare name in the build folder, so they hold no path of the machine.
OBJ_CACHE = REPO / "build" / "obj"
_INCLUDE = re.compile(r'^[ \t]*#[ \t]*include[ \t]*"([^"]+)"', re.M)


def _obj_cache() -> Path | None:
    where = os.environ.get("IMPC_OBJ_CACHE")
    d = OBJ_CACHE if where is None else (Path(where) if where else None)
    if d is None:
        return None
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None  # not writable: compile without it
    return d


def included(files: dict[str, str], name: str) -> list[str]:
    """``name`` and every file of ``files`` it includes with ``#include "..."``, directly or through
    another (looked up beside the including file, then at the top), sorted; an include inside a
    preprocessor branch counts (the key of an object may only be too wide, never too narrow)."""
    seen: set[str] = set()
    todo = [name]
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen.add(f)
        here = f.rsplit("/", 1)[0] + "/" if "/" in f else ""
        for inc in _INCLUDE.findall(files[f]):
            found = next((c for c in (here + inc, inc) if c in files), None)
            if found is not None:
                todo.append(found)
    return sorted(seen)


_COMPILER_IDS: dict[str, str] = {}


def _compiler_id(cc: str) -> str:
    """What identifies the compiler's output: its path, target and version text."""
    if cc not in _COMPILER_IDS:
        out = [subprocess.run([cc, *a], capture_output=True, text=True).stdout.strip()
               for a in (("-dumpmachine",), ("--version",))]
        _COMPILER_IDS[cc] = repr((cc, *out))
    return _COMPILER_IDS[cc]


def _run_all(jobs: list[tuple[list[str], str]], cwd: Path) -> None:
    """Run the commands ``(cmd, what)`` (independent), as many at once as there are cores, in the
    order given; then report the first that failed."""
    from concurrent.futures import ThreadPoolExecutor

    def one(job: tuple[list[str], str]) -> str | None:
        cmd, what = job
        r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
        return None if r.returncode == 0 else f"compiling {what} failed:\n{' '.join(cmd)}\n{r.stderr}"

    with ThreadPoolExecutor(max(2, os.cpu_count() or 2)) as pool:
        failed = [e for e in pool.map(one, jobs) if e is not None]
    if failed:
        raise RuntimeError(failed[0])


def compile_binaries(files: dict[str, str], sources: list[str], targets: list[tuple[str, tuple[str, ...], Path, str]],
                     work: Path) -> None:
    """Compile ``sources`` (names in ``files``, written under ``work``) for each target ``(compiler, flags,
    output, what)`` and link each output: every object once, all of them at once, from :data:`OBJ_CACHE`
    where it is there (the link flags ``-shared``, ``-static`` and ``-Wl,...`` are left out of the compile; ``-lm`` is
    added on the system compiler's link)."""
    cache = _obj_cache()
    deps = {src: included(files, src) for src in sources}
    text = {src: b"".join(f.encode() + b"\0" + files[f].encode() + b"\0" for f in fs) for src, fs in deps.items()}
    compiles: list[tuple[int, list[str], str]] = []  # (the source's size with its headers, command, what)
    moves: list[tuple[Path, Path]] = []
    links: list[tuple[list[str], str]] = []
    for cc, flags, out, what in targets:
        cflags = [f for f in flags if f not in ("-shared", "-static") and not f.startswith("-Wl,")]
        objs = []
        for k, src in enumerate(sources):
            key = hashlib.sha256(repr((_compiler_id(cc), cflags)).encode() + text[src]).hexdigest()
            obj = cache / f"{key}.o" if cache is not None else work / f"{out.stem}.{k}.{key[:12]}.o"
            if not obj.exists():
                # compiled beside its place in the cache (the same file system, so the move is atomic;
                # the build folder may be on another, e.g. a tmpfs /tmp), under a name no build shares
                tmp = obj if cache is None else cache / f"{key}.{os.getpid()}.{uuid.uuid4().hex[:8]}.part"
                compiles.append((len(text[src]), [cc, *cflags, "-c", src, "-o", str(tmp)], f"{what}: {src}"))
                if tmp != obj:
                    moves.append((tmp, obj))
            objs.append(str(obj))
        links.append(([cc, *flags, "-o", str(out), *objs, *(["-lm"] if cc == c_compiler() else [])], what))
    compiles.sort(key=lambda job: -job[0])  # the longest first
    try:
        _run_all([(cmd, what) for _n, cmd, what in compiles], work)
    except RuntimeError:
        for tmp, _obj in moves:  # a failed build leaves nothing half-made in the cache
            tmp.unlink(missing_ok=True)
        raise
    for tmp, obj in moves:
        os.replace(tmp, obj)  # atomic: another build sees the whole object or none
    _run_all(links, work)


_NOTED: list[str] = []  #: the missing cross-compiler is noted once per process


def fmu_file_name(name: str, fmi_version: int = 2) -> str:
    """The file a native FMU is written to: ``<name>.fmu`` (FMI 2.0), ``<name>_fmi3.fmu`` (FMI 3.0,
    beside it; its model identifier, and so its binaries' names, are the same)."""
    return f"{name}.fmu" if fmi_version == 2 else f"{name}_fmi{fmi_version}.fmu"


def up_to_date(out: Path, stamp: Path, digest: str) -> bool:
    """The FMU ``out`` exists and its stamp records the inputs' ``digest``."""
    return out.exists() and stamp.exists() and stamp.read_text() == digest


@contextmanager
def build_lock(out: Path) -> Iterator[None]:
    """Hold the build of the FMU file ``out`` against other processes building it at the same time
    (the test suite's workers, a sweep's workers, two commands): an exclusive ``flock`` on
    ``.<name>.lock`` beside it. The caller checks the stamp again inside: the FMU may have been built
    meanwhile. Where ``fcntl`` is missing (Windows) nothing is locked."""
    try:
        import fcntl
    except ImportError:
        yield
        return
    with open(out.parent / f".{out.stem}.lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def build_native_fmu(spec: NativeSpec, twin: Twin, dest: Path, force: bool = False,
                     fmi_version: int = 2) -> Path | None:
    """Build the FMI ``fmi_version`` (2 or 3) FMU of ``spec`` into ``dest`` as :func:`fmu_file_name`
    names it (skipped when its stamp is current); None without a C compiler."""
    if fmi_version not in FACES:
        raise ValueError(f"fmi_version must be one of {sorted(FACES)}, got {fmi_version!r}")
    cc = c_compiler()
    if cc is None:
        print(f"cosim build: no C compiler found (cc/gcc/clang, or $CC): {spec.name}.fmu is skipped",
              file=sys.stderr)
        return None
    mingw = shutil.which(MINGW)
    arm = shutil.which(AARCH64) if fmi_version == 3 else None
    by_name = {f.name: f for f in twin.files}
    missing = [d for d in spec.data if d not in by_name]
    if missing:
        raise FileNotFoundError(f"cannot build {spec.name}.fmu: its twin {spec.twin} has no {missing}")
    face = FACES[fmi_version]
    layer = [NATIVE_DIR / f for f in (*face, *CORE)] + [REPO / spec.model]
    nested: dict[str, Path] = {}  # sources/<folder>/<file> of a vendored library
    for e in spec.extra:
        p = REPO / e
        if p.is_dir():
            nested.update({f"{p.name}/{f.name}": f for f in sorted(p.iterdir()) if f.is_file()})
        else:
            layer.append(p)
    h = hashlib.sha256(repr((spec.name, spec.twin, spec.data, spec.drop, spec.description, cc, CFLAGS,
                             mingw, WIN_CFLAGS, fmi_version, arm)).encode())
    for f in (*twin.inputs, *layer, *nested.values(), Path(__file__), Path(export_c.__file__)):
        h.update(f.name.encode() + (f.read_bytes() if f.exists() else b"<missing>"))
    digest = h.hexdigest()
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    out = dest / fmu_file_name(spec.name, fmi_version)
    stamp = dest / f".{out.stem}.stamp"
    if not force and up_to_date(out, stamp, digest):
        return out
    with build_lock(out):
        if not force and up_to_date(out, stamp, digest):
            return out  # built meanwhile by another process
        if mingw is None and not _NOTED:
            _NOTED.append(MINGW)
            print(f"cosim build: {MINGW} not found: the native FMUs get no win64 binary "
                  "(apt-get install gcc-mingw-w64-x86-64)", file=sys.stderr)
        guid = str(uuid.uuid5(uuid.NAMESPACE_URL, f"impc:{spec.name}:{digest}"))
        md = _twin_description(twin)
        _drop(md, spec.drop)
        files = {"fmu_vars.h": vars_header(md, guid, dict(spec.choices)), **spec.generate(by_name)}
        for f in layer:
            files[f.name] = f.read_text()
        for n, f in nested.items():
            files[n] = f.read_text()
        sources = [s for s in files if s.endswith(".c") and "/" not in s]
        first = [face[0], "fmu_layer.c", Path(spec.model).name]
        sources = [*first, *sorted(s for s in sources if s not in first)]
        plat = PLATFORMS[fmi_version]
        with tempfile.TemporaryDirectory(prefix="build_native_") as tmp:
            t = Path(tmp)
            for n, text in files.items():
                (t / n).parent.mkdir(parents=True, exist_ok=True)
                (t / n).write_text(text)
            targets = [(cc, CFLAGS, t / f"{spec.name}.so", f"{spec.name}.fmu (linux64)")]
            if mingw:
                targets.append((mingw, WIN_CFLAGS, t / f"{spec.name}.dll", f"{spec.name}.fmu (win64)"))
            if arm:
                (t / "aarch64").mkdir()
                targets.append((arm, CFLAGS, t / "aarch64" / f"{spec.name}.so", f"{out.name} (aarch64-linux)"))
            compile_binaries(files, sources, targets, t)
            tmp_out = out.with_suffix(".tmp")
            with zipfile.ZipFile(tmp_out, "w", zipfile.ZIP_DEFLATED) as z:
                z.writestr("modelDescription.xml", _model_description(md, spec, guid, sources) if fmi_version == 2
                           else model_description_3(md, spec, guid))
                z.write(t / f"{spec.name}.so", f"binaries/{plat['linux']}/{spec.name}.so")
                if mingw:
                    z.write(t / f"{spec.name}.dll", f"binaries/{plat['windows']}/{spec.name}.dll")
                if arm:
                    z.write(t / "aarch64" / f"{spec.name}.so", f"binaries/{plat['aarch64']}/{spec.name}.so")
                for n in sorted(files):
                    z.writestr(f"sources/{n}", files[n])
                z.writestr("sources/buildDescription.xml", build_description(spec.name, sources))
                if spec.provenance and spec.provenance in by_name:
                    z.write(by_name[spec.provenance], f"resources/{spec.provenance}")
            tmp_out.replace(out)
        stamp.write_text(digest)
        return out
