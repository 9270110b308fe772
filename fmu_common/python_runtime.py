"""Describe a Python for the native loader of a Python FMU (``fmu_common/native/fmu_loader.c``).

Two uses, standard library only (it runs before anything is known of the environment):

- At build time, ``python -m cosim build`` calls :func:`build_record` to write
  ``resources/python_runtime.cfg``: the Python that built the FMU, as a *hint* (its
  executable, version, and the versions of the FMU's requirements it had). Nothing in
  it is required on the machine that runs the FMU: the loader tries this Python after
  ``IMPC_FMU_PYTHON`` and before ``python3.11`` / ``python3`` on ``PATH``, and uses the
  pinned versions only to write the install command of its error message.
- At load time, the loader runs each candidate Python on this file
  (``python python_runtime.py [resources/requirements.txt]``) and reads what
  :func:`describe` prints, ``key=value`` lines:

  - ``version``: major.minor (the loader accepts 3.11);
  - ``executable``: ``sys.executable``;
  - ``libpython``: the shared libpython to load (empty when this Python has none);
  - ``home``: ``sys.base_prefix`` (the standard library's prefix);
  - ``site``: each site-packages folder of this environment, user site included when
    enabled (repeated), added with ``site.addsitedir`` so ``.pth`` files work;
  - ``missing``: ``NAME REASON`` for each requirement that does not import here.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import os
import re
import site
import sys
import sysconfig
from collections.abc import Iterable
from pathlib import Path

#: the Python (major.minor) every FMU of the project runs on
REQUIRED_VERSION = "3.11"


def shared_libpython() -> str:
    """This Python's shared libpython, or '' when none exists on disk.

    Looked up by file, not by ``Py_ENABLE_SHARED``: a statically linked interpreter
    (Debian's ``/usr/bin/python3.11`` on some releases) is still usable when the same
    build's ``libpython3.11.so.1.0`` is installed (``apt install libpython3.11``)."""
    soname = sysconfig.get_config_var("INSTSONAME") or ""
    if not soname or soname.endswith(".a"):
        soname = f"libpython{sys.version_info.major}.{sys.version_info.minor}.so.1.0"
    libdir = sysconfig.get_config_var("LIBDIR") or ""
    multiarch = sysconfig.get_config_var("MULTIARCH") or ""
    for folder in (libdir, os.path.join(libdir, multiarch), os.path.join(sys.base_prefix, "lib")):
        path = os.path.join(folder, soname)
        if folder and os.path.isfile(path):
            return path
    return ""


def site_folders() -> list[str]:
    """The site-packages folders an interpreter started with the site module would add."""
    folders = [p for p in site.getsitepackages() if os.path.isdir(p)]
    user = site.getusersitepackages() if site.ENABLE_USER_SITE else ""
    if user and os.path.isdir(user) and user not in folders:
        folders.append(user)
    return folders


def requirement_names(listing: Path) -> list[str]:
    """The requirements of a ``requirements.txt`` (one per line, ``#`` comments), as written."""
    if not listing.is_file():
        return []
    return [r for r in (line.split("#")[0].strip() for line in listing.read_text().splitlines()) if r]


def _distribution(requirement: str) -> str:
    """``numpy==1.26.4`` -> ``numpy``; ``foo[extra]>=1`` -> ``foo``."""
    return re.split(r"[\s\[<>=!~;]", requirement, maxsplit=1)[0]


def missing_requirements(requirements: Iterable[str]) -> list[str]:
    """``NAME REASON`` for each requirement whose module does not import in this Python."""
    missing = []
    for req in requirements:
        name = _distribution(req)
        try:
            importlib.import_module(name.replace("-", "_"))
        except Exception as exc:  # noqa: BLE001 - a broken install may raise anything
            reason = " ".join(f"{type(exc).__name__}: {exc}".split())
            missing.append(f"{name} {reason}")
    return missing


def describe(requirements: Iterable[str] = ()) -> str:
    """The ``key=value`` text the loader parses for a candidate Python."""
    lines = [
        f"version={sys.version_info.major}.{sys.version_info.minor}",
        f"executable={sys.executable}",
        f"libpython={shared_libpython()}",
        f"home={sys.base_prefix}",
        *(f"site={p}" for p in site_folders()),
        *(f"missing={m}" for m in missing_requirements(requirements)),
    ]
    return "\n".join(lines) + "\n"


def build_record(requirements: Iterable[str] = ()) -> str:
    """``resources/python_runtime.cfg``: the Python that builds the FMU, as a hint for the loader
    (tried second), and the versions of the requirements it has (for the install command)."""
    lines = [
        "# A hint, not a requirement: the Python that built this FMU (python -m cosim build).",
        "# The loader tries IMPC_FMU_PYTHON, this executable, then python3.11 and python3 on PATH.",
        f"version={sys.version_info.major}.{sys.version_info.minor}",
        f"executable={sys.executable}",
    ]
    for req in requirements:
        name = _distribution(req)
        try:
            lines.append(f"requirement={name}=={importlib.metadata.version(name)}")
        except importlib.metadata.PackageNotFoundError:
            lines.append(f"requirement={name}")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.stdout.write(describe(requirement_names(Path(sys.argv[1])) if len(sys.argv) > 1 else ()))
