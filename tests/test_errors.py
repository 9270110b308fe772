"""First contact: every bad input of ``python -m cosim run`` / ``export-ssp`` is one line
naming the file, the key, the bad value and what is allowed, with exit status 2 and no
traceback; a missing optional extra is one line naming the extra (exit status 3); the
FMUs' repeated warnings are printed once per run."""

from __future__ import annotations

import logging
import os
import re
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import pytest

from cosim.__main__ import COMMANDS, EXTRAS, main

REPO = Path(__file__).resolve().parent.parent
SHIPPED = REPO / "cosim" / "scenarios" / "benchmarkecu_1500.toml"


def scenario_file(tmp_path: Path, project_fmus, edit: tuple[str, str] | None = None, n_cycles: int = 20) -> Path:
    """The shipped BM scenario, shortened, on the test's FMUs, with one text edit."""
    text = SHIPPED.read_text()
    text = re.sub(r"^n_cycles = \d+", f"n_cycles = {n_cycles}", text, flags=re.M)
    for name in ("BenchmarkECU", "EnginePlant"):
        text = text.replace(f'path = "{name}"', f'path = "{project_fmus[name].as_posix()}"')
    if edit is not None:
        assert edit[0] in text, edit
        text = text.replace(edit[0], edit[1], 1)
    path = tmp_path / "edited.toml"
    path.write_text(text)
    return path


# (edit of the file, what the one line must name: key, value, what is allowed)
CASES = {
    "negative speed": (("value = 1500.0", "value = -5.0"), ["signals.speed_rpm.value", "-5.0", "> 0 rpm"]),
    "unknown output": (('"plant.nox_ppm", "ctrl.nox_ppm"', '"plant.nox_pp", "ctrl.nox_ppm"'),
                       ["connections[2]", "nox_pp", "did you mean 'nox_ppm'", "its outputs"]),
    "unknown input": (('"plant.nox_ppm", "ctrl.nox_ppm"', '"plant.nox_ppm", "ctrl.nox"'),
                      ["connections[2]", "ctrl has no input 'nox'", "its inputs"]),
    "unknown FMU": (('path = "BM"', 'path = "LpvMPCX"'), ["fmus[0].path", "LpvMPCX", "did you mean 'LpvMPC'"]),
    "unknown parameter": (('name = "plant",', 'name = "plant", parameters = { noise_on = false, bogus_param = 1.0 },'),
                          ["fmus[1].parameters.bogus_param", "1.0", "its parameters: noise_on"]),
    "parameter type": (('name = "plant",', 'name = "plant", parameters = { noise_on = "yes" },'),
                       ["fmus[1].parameters.noise_on", "'yes'", "Boolean"]),
    "unknown signal kind": (('kind = "random_steps"', 'kind = "wobble"'),
                            ["signals.torque_ref_Nm.kind", "'wobble'", "constant, random_steps"]),
    "missing signal argument": (("hold_max = 160\n", ""), ["signals.torque_ref_Nm.hold_max is missing"]),
    "signal destination": (('to = ["ctrl.torque_ref_Nm"]', 'to = ["ctrl.torque_ref"]'),
                           ["signals.torque_ref_Nm.to", "ctrl has no input 'torque_ref'", "torque_ref_Nm"]),
    "negative n_cycles": (("n_cycles = 20", "n_cycles = -3"), ["n_cycles", "-3", "positive integer"]),
    "bad ordering": (("seed = ", 'ordering = "random"\nseed = '), ["ordering", "'random'", "gauss-seidel, jacobi"]),
    "unknown key": (("seed = ", "n_cycle = 5\nseed = "), ["n_cycle", "did you mean 'n_cycles'"]),
    "malformed TOML": (("seed = ", "seed = = "), ["not valid TOML"]),
}


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    return err


@pytest.mark.parametrize("case", list(CASES))
def test_bad_scenario_is_one_line_naming_file_key_value_allowed(case, project_fmus, tmp_path, capsys):
    edit, words = CASES[case]
    if edit[0] == 'path = "BM"':  # the controller's FMU, by its project name
        edit = (f'path = "{project_fmus["BenchmarkECU"].as_posix()}"', edit[1])
    path = scenario_file(tmp_path, project_fmus, edit)
    assert main(["run", str(path), "--no-progress", "--out", str(tmp_path / "out")]) == 2
    err = one_line_error(capsys)
    assert str(path) in err, err
    for w in words:
        assert w in err, (w, err)
    assert main(["export-ssp", str(path), str(tmp_path / "x.ssp")]) == 2
    assert str(path) in one_line_error(capsys)


def test_a_parameter_value_the_fmu_refuses_is_one_line(project_fmus, tmp_path, capsys):
    path = scenario_file(tmp_path, project_fmus, (f'path = "{project_fmus["BenchmarkECU"].as_posix()}"',
                                                  f'path = "{project_fmus["LpvMPC"].as_posix()}", '
                                                  'parameters = { model = "svm_lpv_bogus" }'))
    assert main(["run", str(path), "--no-progress", "--out", str(tmp_path / "out")]) == 2
    err = one_line_error(capsys)
    for w in (str(path), "fmus[0].parameters", "svm_lpv_bogus", "refused them at initialisation", "choose one of"):
        assert w in err, (w, err)


def test_missing_file_and_bad_cycles_are_one_line(tmp_path, project_fmus, capsys):
    assert main(["run", str(tmp_path / "absent.toml")]) == 2
    assert "absent.toml: the scenario file does not exist" in one_line_error(capsys)
    path = scenario_file(tmp_path, project_fmus)
    assert main(["run", str(path), "--cycles", "0"]) == 2
    assert "--cycles 0" in one_line_error(capsys)


@pytest.mark.parametrize("args, words", [
    (["--controllers", "LPVMPC"], ["--controllers = 'LPVMPC'", "did you mean 'LPV-MPC'", "BenchmarkECU"]),
    (["--speeds", "-5"], ["--speeds = -5.0", "> 0 rpm"]),
    (["--cycles", "0"], ["--cycles = 0", ">= 1"]),
    (["--fmu-dir", "EMPTY"], ["--fmu-dir", "lacks EnginePlant.fmu"]),
])
def test_bad_compare_options_are_one_line(args, words, tmp_path, capsys):
    args = [str(tmp_path) if a == "EMPTY" else a for a in args]
    assert main(["compare", *args, "--no-variants", "--executor", "inprocess", "--out", str(tmp_path / "o")]) == 2
    err = one_line_error(capsys)
    for w in words:
        assert w in err, (w, err)


def test_debug_shows_the_traceback_and_no_debug_does_not(project_fmus, tmp_path):
    path = scenario_file(tmp_path, project_fmus, ('kind = "random_steps"', 'kind = "wobble"'))
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    plain = subprocess.run([sys.executable, "-m", "cosim", "run", str(path)], capture_output=True, text=True,
                           env=env, cwd=tmp_path, timeout=120)
    assert plain.returncode == 2 and "Traceback" not in plain.stderr
    assert plain.stderr.strip().count("\n") == 0, plain.stderr
    debug = subprocess.run([sys.executable, "-m", "cosim", "--debug", "run", str(path)], capture_output=True,
                           text=True, env=env, cwd=tmp_path, timeout=120)
    assert debug.returncode == 2 and "Traceback" in debug.stderr


class _Lines(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(record.getMessage())


@pytest.fixture
def master_warnings():
    """The master's warnings, read on its own logger (the reliability commands quieten it)."""
    handler, logger = _Lines(), logging.getLogger("cosim.master")
    level, logger.level = logger.level, logging.WARNING
    logger.addHandler(handler)
    yield handler.lines
    logger.removeHandler(handler)
    logger.setLevel(level)


def test_saturation_is_one_warning_with_count_and_range(project_fmus, tmp_path, master_warnings):
    path = scenario_file(tmp_path, project_fmus, ("value = 1500.0", "value = 9000.0"), n_cycles=30)
    assert main(["run", str(path), "--no-progress", "--out", str(tmp_path / "out")]) == 0
    lines = [m for m in master_warnings if "speed_rpm" in m]
    assert lines == ["plant: speed_rpm outside [500, 3000] in 30 of 30 cycles (values 9000), saturated to the range"]


def test_implausible_torque_reference_warns_once(project_fmus, tmp_path, master_warnings):
    path = scenario_file(tmp_path, project_fmus, ("lo = 60.0\nhi = 350.0", "lo = 4000.0\nhi = 5000.0"), n_cycles=30)
    assert main(["run", str(path), "--no-progress", "--out", str(tmp_path / "out")]) == 0
    lines = [m for m in master_warnings if "more torque than the plant" in m]
    assert len(lines) == 1 and str(path) in lines[0] and "at 1500 rpm" in lines[0], lines
    master_warnings.clear()
    ok = scenario_file(tmp_path, project_fmus, n_cycles=30)  # 60-350 N·m at 1500 rpm: plausible
    assert main(["run", str(ok), "--no-progress", "--out", str(tmp_path / "out2")]) == 0
    assert not [m for m in master_warnings if "more torque" in m]


# ---------------------------------------------------------------- optional extras
def extras_modules() -> dict[str, str]:
    """Top-level module -> extra, for every package an optional extra of pyproject.toml adds
    to the base install (module names from the installed distributions where known)."""
    from importlib.metadata import packages_distributions

    meta = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    base = {_dist(r) for r in meta["dependencies"]}
    by_dist: dict[str, list[str]] = {}
    for module, dists in packages_distributions().items():
        for d in dists:
            by_dist.setdefault(_norm(d), []).append(module)
    out: dict[str, str] = {}
    for extra, reqs in meta["optional-dependencies"].items():
        for r in reqs:
            if r.startswith(meta["name"]):  # a combination of other extras ("all", "dev")
                continue
            names = [_dist(r), *re.findall(r"\[([^\]]+)\]", r.split(";")[0])[0].split(",")] if "[" in r else [_dist(r)]
            for d in names:
                d = _norm(d.strip())
                if d in base:
                    continue
                for module in by_dist.get(d, [d.replace("-", "_")]):
                    if not module.startswith("_") and module.isidentifier():
                        out.setdefault(module, extra)
    return out


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _dist(req: str) -> str:
    return _norm(re.split(r"[\s\[<>=!~;]", req, maxsplit=1)[0])


def test_every_extra_package_names_its_extra():
    mods = extras_modules()
    assert {"torch", "optuna", "threadpoolctl", "casadi", "dask"} <= set(mods)
    wrong = {m: (EXTRAS.get(m), e) for m, e in mods.items() if EXTRAS.get(m) != e}
    assert not wrong, f"cosim.__main__.EXTRAS lacks or misnames these optional packages: {wrong}"


BLOCKED_RUN = textwrap.dedent('''
    import contextlib, io, json, sys
    BLOCKED = set(json.loads(sys.argv[1]))
    class Block:
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
            return None
    sys.meta_path.insert(0, Block())
    from cosim.__main__ import COMMANDS, main
    out = {}
    for cmd in COMMANDS:
        err = io.StringIO()
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
            try:
                rc = main([cmd, "--help"])
            except SystemExit as exc:
                rc = exc.code
            except BaseException as exc:
                rc, err = 1, io.StringIO(f"{type(exc).__name__}: {exc}")
        out[cmd] = [rc, err.getvalue()]
    print(json.dumps(out))
''')


def test_every_command_on_the_base_install_works_or_names_its_extra():
    """Each command's module is imported (``--help``) with the extras' packages blocked, as on
    a base install: it works (exit 0) or prints the one-line 'needs the package ... from the
    optional extra' message (exit 3)."""
    import json

    blocked = sorted(extras_modules())
    r = subprocess.run([sys.executable, "-c", BLOCKED_RUN, json.dumps(blocked)], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(REPO)}, cwd=REPO, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(got) == set(COMMANDS)
    for cmd, (rc, err) in got.items():
        if rc == 3:
            assert err.strip().count("\n") == 0 and "from the optional extra" in err, (cmd, err)
        else:
            assert rc == 0, (cmd, rc, err)
