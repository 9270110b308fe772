"""``--docs`` for the benchmark scripts: their figures as a Markdown report in the documentation.

A timing means nothing without the machine and the load it was measured under, so no timing is
typed into the README or the docs: a script run with ``--docs`` writes what it printed, its
targets and the machine (CPU model, logical CPUs) and the load average (``os.getloadavg``) at
its start and at its end into ``docs/generated/bench_<name>.md``; ``python -m cosim docs``
gathers those reports into the benchmarks page.

:func:`capture` starts copying the script's standard output (the scripts built on
``_targets`` start it in ``add_check_options``); :func:`write_report` writes the file.
"""

from __future__ import annotations

import argparse
import datetime as dt
import io
import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
OUT_DIR = REPO / "docs" / "generated"


class _Tee(io.TextIOBase):
    """Standard output that also keeps a copy of everything written."""

    def __init__(self, stream):
        self.stream, self.parts = stream, []

    def write(self, s: str) -> int:
        self.parts.append(s)
        return self.stream.write(s)

    def flush(self) -> None:
        self.stream.flush()

    def text(self) -> str:
        return "".join(self.parts)


_state: dict[str, object] = {}


def capture() -> None:
    """Start keeping a copy of standard output and note the load average (once per process)."""
    if "tee" not in _state:
        _state["tee"] = sys.stdout = _Tee(sys.stdout)
        _state["load_start"] = os.getloadavg()


def add_docs_option(ap: argparse.ArgumentParser) -> None:
    """Add ``--docs`` to a benchmark's parser and start capturing its output."""
    ap.add_argument("--docs", action="store_true",
                    help="also write the printed figures, the machine and the load to "
                         "docs/generated/bench_<name>.md (the documentation's benchmarks page)")
    capture()


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; the platform's processor string elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                             check=True).stdout.strip()
        # the reports themselves (docs/generated) do not make the code version dirty
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                ":(exclude)docs/generated"], cwd=REPO,
                               capture_output=True, text=True, check=True).stdout.strip()
        return rev + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _load(values: object) -> str:
    return " / ".join(f"{v:.2f}" for v in values) if values else "-"  # type: ignore[union-attr]


def write_report(name: str, args: argparse.Namespace, targets: list | tuple = (), scale: float = 1.0,
                 out_dir: Path | None = None) -> Path | None:
    """With ``args.docs``, write ``bench_<name>.md``: the command, the machine, the load at start
    and end, each target (a ``_targets.Target``) and everything the script printed. Returns the
    path, or None without ``--docs``."""
    if not getattr(args, "docs", False):
        return None
    tee = _state.get("tee")
    printed = tee.text() if isinstance(tee, _Tee) else ""
    script = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else f"bench_{name}.py"
    command = "python benchmarks/" + " ".join([script, *map(shlex.quote, sys.argv[1:])])
    now = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [f"<!-- written by `{command}`; do not edit by hand -->", "", f"### `bench_{name}`", "",
             f"`{command}` at git {_git()}, {now}.", "",
             f"Machine: {cpu_model()}, {os.cpu_count()} logical CPUs, Python {platform.python_version()}. "
             f"Load average (1 / 5 / 15 min) at the start: {_load(_state.get('load_start'))}; "
             f"at the end: {_load(os.getloadavg())}.", ""]
    if targets:
        lines += ["| figure | measured | target | |", "|---|---|---|---|"]
        for t in targets:
            op = "<=" if t.upper else ">="
            basis = f" ({t.basis})" if t.basis else ""
            lines.append(f"| {t.name}{basis} | {t.value:.4g} {t.unit} | {op} {t.scaled_limit(scale):.4g} {t.unit} | "
                         f"{'met' if t.met(scale) else 'MISSED'} |")
        lines.append("")
    lines += ["What the script printed:", "", "```text", printed.rstrip("\n"), "```", ""]
    out = Path(out_dir) if out_dir else OUT_DIR
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"bench_{name}.md"
    path.write_text("\n".join(lines))
    print(f"report: {path}", file=sys.stderr)
    return path
