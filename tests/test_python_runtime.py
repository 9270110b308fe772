"""How a Python describes itself to the FMUs' native loader (``fmu_common/python_runtime.py``),
run as the loader runs it: a script, given the FMU's ``requirements.txt``."""

from __future__ import annotations

import os
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import numpy

from fmu_common import python_runtime

SCRIPT = Path(python_runtime.__file__)


def _ask(python: str, *args: str, env: dict[str, str] | None = None) -> dict[str, list[str]]:
    r = subprocess.run([python, str(SCRIPT), *args], capture_output=True, text=True, timeout=120,
                       stdin=subprocess.DEVNULL, env=env)
    assert r.returncode == 0, r.stderr
    out: dict[str, list[str]] = {}
    for line in r.stdout.splitlines():
        key, _, value = line.partition("=")
        out.setdefault(key, []).append(value)
    return out


def test_this_python_describes_what_the_loader_needs(tmp_path):
    """Version, executable, an existing shared libpython, a home with a standard library, the
    existing site-packages; only the requirement that does not import is reported missing."""
    reqs = tmp_path / "requirements.txt"
    reqs.write_text("# the FMU imports\nnumpy\n\nno-such-module-xyz>=1.0  # absent\n")
    d = _ask(sys.executable, str(reqs))
    assert d["version"] == ["3.11"]
    assert d["executable"] == [sys.executable]
    assert Path(d["libpython"][0]).is_file(), d["libpython"]
    assert (Path(d["home"][0]) / "lib" / "python3.11" / "encodings" / "__init__.py").is_file()
    assert d["site"] and all(Path(p).is_dir() for p in d["site"])
    assert any(Path(p).samefile(Path(numpy.__file__).parents[1]) for p in d["site"])
    assert len(d["missing"]) == 1 and d["missing"][0].startswith(
        "no-such-module-xyz ModuleNotFoundError: No module named 'no_such_module_xyz'"), d["missing"]


def test_without_a_requirements_file_nothing_is_missing():
    assert "missing" not in _ask(sys.executable)
    assert "missing" not in _ask(sys.executable, "/nonexistent/requirements.txt")


def test_a_broken_package_counts_as_missing(tmp_path):
    """A requirement that is found but fails on import (any exception) is missing, with its error."""
    (tmp_path / "brokenpkg").mkdir()
    (tmp_path / "brokenpkg" / "__init__.py").write_text("raise RuntimeError('built for another ABI')\n")
    reqs = tmp_path / "requirements.txt"
    reqs.write_text("brokenpkg\n")
    d = _ask(sys.executable, str(reqs), env={**os.environ, "PYTHONPATH": str(tmp_path)})
    assert d["missing"] == ["brokenpkg RuntimeError: built for another ABI"]


def test_a_virtual_environment_reports_its_own_site_packages(tmp_path):
    """A venv made from this Python: its own executable and site-packages, the base's home and
    libpython (what the loader starts)."""
    venv = tmp_path / "v"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    d = _ask(str(venv / "bin" / "python"))
    assert d["executable"] == [str(venv / "bin" / "python")]
    assert d["home"] == [sys.base_prefix]
    assert str(venv / "lib" / "python3.11" / "site-packages") in d["site"]
    assert Path(d["libpython"][0]).is_file()


def test_build_record_is_a_hint_with_the_requirements_versions():
    text = python_runtime.build_record(("numpy", "scipy>=1.11", "no-such-dist-xyz"))
    lines = [line for line in text.splitlines() if not line.startswith("#")]
    assert lines == ["version=3.11", f"executable={sys.executable}", f"requirement=numpy=={version('numpy')}",
                     f"requirement=scipy=={version('scipy')}", "requirement=no-such-dist-xyz"]
    assert "hint" in text


def test_requirement_names_reads_the_fmu_listing(tmp_path):
    reqs = tmp_path / "requirements.txt"
    reqs.write_text("numpy\n  scipy  # solver\n# nothing\n\ndaqp\n")
    assert python_runtime.requirement_names(reqs) == ["numpy", "scipy", "daqp"]
    assert python_runtime.requirement_names(tmp_path / "absent.txt") == []
