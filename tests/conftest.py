"""Shared fixtures: FMUs built once per test session into a temporary folder."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

HERE = Path(__file__).parent


@pytest.fixture(scope="session")
def toy_fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The two foreign-style toy FMUs (plain pythonfmu), built into a temp folder."""
    from pythonfmu.builder import FmuBuilder

    dest = tmp_path_factory.mktemp("toy_fmus")
    return {name: FmuBuilder.build_FMU(HERE / "fixtures" / f"{name}.py", dest=dest)
            for name in ("toyplant", "toyctrl")}


@pytest.fixture(scope="session")
def project_fmus() -> dict[str, Path]:
    """Every Python-backed project FMU (``cosim.fmubuild.build.SPECS``), built with ``cosim.fmubuild.build`` into
    ``build/fmus``, where the master and the studies build them too: one build per session for all
    the workers (the build's lock and stamp; an FMU whose inputs changed is rebuilt). A missing input
    fails the build (and so the tests that need it). Tests never change these files: one that needs
    a broken or moved FMU copies it first."""
    from cosim.fmubuild.build import DEFAULT_DEST, SPECS, build_fmu

    return {name: build_fmu(spec, DEFAULT_DEST) for name, spec in SPECS.items()}


@pytest.fixture(scope="session")
def native_fmu(project_fmus: dict[str, Path]) -> Path:
    """ImitationMPCNative.fmu (C), built beside the Python FMUs; a C compiler is required."""
    from cosim.fmubuild.build import build_any

    path = build_any("ImitationMPCNative", next(iter(project_fmus.values())).parent)
    assert path is not None, "a C compiler is needed to build ImitationMPCNative.fmu"
    return path


@pytest.fixture(scope="session")
def native_fmus(project_fmus: dict[str, Path]) -> dict[str, Path]:
    """Every native FMU (``cosim.fmubuild.build.NATIVE``), built beside the Python FMUs; a C compiler is required."""
    from cosim.fmubuild.build import NATIVE, build_any

    out = {name: build_any(name, next(iter(project_fmus.values())).parent) for name in NATIVE}
    assert all(out.values()), "a C compiler is needed to build the native FMUs"
    return out


@pytest.fixture(scope="session")
def chost(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The plain C FMI host of the tests (``tests/native/chost.c``), compiled here."""
    import subprocess

    from cosim.fmubuild.build import c_compiler

    cc = c_compiler()
    assert cc is not None, "a C compiler is needed to build the FMUs' native loader and the test host"
    exe = tmp_path_factory.mktemp("chost") / "chost"
    subprocess.run([cc, "-std=c99", "-O1", "-o", str(exe), str(HERE / "native" / "chost.c"), "-ldl"], check=True)
    return exe


@pytest.fixture(scope="session")
def wine_env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, str]]:
    """The environment of the tests' wine runs: one wine prefix per worker, set up once, with its
    wineserver kept running for the session (``-p``) and its services started here with no pipes.
    Why: a wine run starts the wineserver and the prefix's services when none runs, and they inherit
    the run's stdout and stderr, so a run whose output is captured waited for the server's exit (2-3 s
    after the run) or, with a persistent server, for ever; set up here they hold /dev/null, and each run
    takes a few ms. Without wine nothing is started (the wine tests skip or fail on their own)."""
    import shutil
    import subprocess

    from tests.test_native_wine import _wine

    home = tmp_path_factory.mktemp("wine")
    env = {"WINEDEBUG": "-all", "WINEPREFIX": str(home / "prefix"), "HOME": str(home),
           "PATH": os.environ.get("PATH", "")}
    wine = _wine()
    server = None
    if wine is not None:
        server = shutil.which("wineserver") or str(Path(wine).with_name("wineserver"))
        quiet = {"stdin": subprocess.DEVNULL, "stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "env": env}
        (home / "prefix").mkdir()
        subprocess.run([server, "-p"], timeout=60, **quiet)
        subprocess.run([wine, "wineboot", "-i"], timeout=300, **quiet)
    yield env
    if server is not None:
        subprocess.run([server, "-k"], timeout=60, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL, env=env)


#: the test files that take longest (``pytest --durations=0``, summed per file), run first: the workers
#: take whole files (``--dist loadfile``) in collection order, and a long file collected last (test_pipeline
#: is) left one worker running it alone at the end. Every other file keeps its place after these.
LONG_FILES = ("test_pipeline.py", "test_fmi3.py", "test_docs.py", "test_same_numbers.py", "test_hosts.py",
              "test_compliance.py", "test_reliability.py", "test_tradeoff.py", "test_instruction_counts.py")


def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list[pytest.Item]) -> None:
    rank = {name: k for k, name in enumerate(LONG_FILES)}
    items.sort(key=lambda it: rank.get(it.path.name, len(LONG_FILES)))  # stable: the rest keep their order
