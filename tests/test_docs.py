"""The documentation: it builds in strict mode, its generated tables are what the shipped artifacts
and the main job give, and no result figure is typed by hand into the README or a page.

The hand-typed-figure scan works on README.md and docs/*.md (not docs/generated/, which only
``python -m cosim docs`` and the benchmarks write): outside code, a decimal with a unit, any
percentage, a time, a speed-up factor, a test count, an "N of M" count or a decimal in a table row
is a result figure and must come from a generated file. ``ALLOWED`` lists the few conventions and design values that
look like one.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.docsgen import docs

REPO = Path(__file__).resolve().parents[1]
GEN = REPO / "docs" / "generated"

#: conventions and design values (not results) that the figure patterns would catch
ALLOWED = (
    "120/n s", "80 ms at 1500 rpm", "SSP 1.0", "4.5 L", "13 L", "VGT 70-100 %", "70-100 % open", "100 % = fully open",
    "25 ms lag", "40 ms delay", "0.45 s first-order lag", "0.08 s", "0.6-1.4×", "within 5 %",
    "6 mg, 1 CAD, 5 % per cycle", "target < 10 %",
)
#: pages that are quoted sources, not results: the team's plant design note (targets it was built to)
NOT_SCANNED = {"plant-notes.md"}

UNIT = r"(?:%|pp|ppm|ms|µs|us|s|min|h|mg|N·m|Nm|kPa|bar|rpm|CAD|kW|K|×|GB|MB|kB)"
FIGURE = re.compile("|".join([
    rf"\d+\.\d+\s?{UNIT}(?![\w/])",        # a decimal with a unit: 0.58 ppm, 4.6 µs
    r"\d+(?:\.\d+)?\s?%",                  # any percentage
    r"\d+(?:\.\d+)?\s?(?:ms|µs|us|s|min)\b",  # a time
    r"\d+(?:\.\d+)?\s?×|\b\d+(?:\.\d+)?x\b",  # a factor
    r"\b\d+\s+tests\b",                    # a test count
    r"\b\d+\s+of\s+\d+\b",                 # a count of cases
    r"\d\.?\d*e-\d+",                      # a tolerance or gap in scientific notation
]))


def prose(text: str) -> str:
    """The text a reader sees as prose: the README's generated block, code blocks, inline code,
    comments, snippet lines and link targets removed."""
    start, end = text.find(docs.README_START), text.find(docs.README_END)
    if 0 <= start < end:
        text = text[:start] + "\n" * text[start:end].count("\n") + text[end:]

    def blank(m: re.Match) -> str:  # keep the line numbers
        return "\n" * m.group(0).count("\n")

    text = re.sub(r"```.*?```", blank, text, flags=re.S)
    text = re.sub(r"<!--.*?-->", blank, text, flags=re.S)
    text = re.sub(r"`[^`\n]*`", " ", text)
    text = re.sub(r"\]\([^)]*\)", "]", text)
    text = "\n".join(ln for ln in text.splitlines() if "--8<--" not in ln)
    for allowed in ALLOWED:
        text = text.replace(allowed, " ")
    # a Python version ("Python 3.11", "python3.12", "install 3.11", "on 3.11 only") is no figure
    return re.sub(r"(?i)(?:python\s?|install |on )3\.1\d\b(?!\s?(?:%|pp|ppm|ms|µs|us|s)\b)", " ", text)


TABLE_DECIMAL = re.compile(r"(?<![\w.])[-+]?\d+\.\d+(?![\w.])")  # a version such as 0.7.0 is no figure


def typed_figures(text: str) -> list[str]:
    out = []
    for n, line in enumerate(prose(text).splitlines(), 1):
        out += [f"line {n}: {m.group(0)!r} in {line.strip()[:100]!r}" for m in FIGURE.finditer(line)]
        if line.lstrip().startswith("|"):  # a table typed by hand: any decimal in its cells
            out += [f"line {n}: {m.group(0)!r} in a table row" for m in TABLE_DECIMAL.finditer(line)]
    return out


def pages() -> list[Path]:
    return [REPO / "README.md", *(p for p in sorted((REPO / "docs").glob("*.md")) if p.name not in NOT_SCANNED)]


def test_no_hand_typed_figure_in_readme_or_docs():
    found = {p.name: typed_figures(p.read_text()) for p in pages()}
    found = {k: v for k, v in found.items() if v}
    assert not found, "result figures typed by hand (put them in a generated file):\n" + "\n".join(
        f"{k}: {x}" for k, v in found.items() for x in v)


@pytest.mark.parametrize("typed", ["cuts NOx by 37.4 % at 1500 rpm", "the comparison takes 17 s",
                                   "325 tests pass", "6.2× faster", "54 of 57 targets met",
                                   "a gap of 1.1e-7", "NRMSE 0.58 %", "median 0.070 ms",
                                   "\n| LMPC | -37.3 | +13.6 |"])
def test_the_scan_catches_a_typed_figure(typed):
    assert typed_figures(f"Some prose: {typed}.\n"), typed
    inline = "" if "\n" in typed else f"In code: `{typed}`.\n"
    assert not typed_figures(f"{inline}```\n{typed}\n```\n"), typed


def test_the_scan_lets_conventions_and_words_through():
    text = ("One engine cycle is 120/n s (80 ms at 1500 rpm) on the 4.5 L engine; the LPV-MPC cuts NOx "
            "by about a third at a fuel cost, FQ 10-80 mg, 1200 rpm, seed 20221, Np = 5.\n"
            "| pythonfmu 0.7.0 | Python 3.11 |\n")
    assert typed_figures(text) == []


def test_readme_is_short_and_keeps_the_two_commands():
    text = (REPO / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    for command in ("python3.11 -m venv .venv && .venv/bin/pip install -e . && .venv/bin/python -m cosim compare",
                    'python3.11 -m venv .venv && .venv/bin/pip install -e ".[dev]" && .venv/bin/python -m pytest'):
        assert command in text


# ----------------------------------------------------------------------------- generated files
def test_artifact_tables_are_what_the_shipped_artifacts_give():
    files = {**docs.render_identification(), **docs.render_imitation(), **docs.render_benchmark_calibration()}
    assert docs.differences(files, GEN, None) == [], "regenerate with: python -m cosim docs"
    # the figures really come from the artifacts: the shipped SVM-LPV NOx NRMSE is in the table
    svm = docs._json(docs.ARTIFACTS / "svm_lpv_1500rpm.json")["test_nrmse_free_run"]["nox_ppm"]
    assert f"| NOx | {svm:.2f} |" in files["identify_1500rpm.md"]


def test_a_hand_edit_of_a_generated_table_is_caught(tmp_path):
    files = docs.render_identification()
    gen = tmp_path / "generated"
    shutil.copytree(GEN, gen)
    assert docs.differences(files, gen, None) == []
    name = "identify_1500rpm.md"
    text = (gen / name).read_text()
    edited = re.sub(r"\| NOx \| (\d+)\.(\d+) \|", lambda m: f"| NOx | {m.group(1)}.{int(m.group(2)) + 1:02d} |",
                    text, count=1)
    assert edited != text
    (gen / name).write_text(edited)
    assert docs.differences(files, gen, None) == [name]
    # and the README's generated block: a digit changed inside the markers is caught
    readme = tmp_path / "README.md"
    original = (REPO / "README.md").read_text()
    block = original[original.index(docs.README_START):original.index(docs.README_END)]
    readme.write_text(original.replace(block, block.replace("LPV-MPC | -", "LPV-MPC | -1", 1)))
    assert readme.read_text() != original
    assert docs.differences({"readme_results.md": (GEN / "readme_results.md").read_text()}, GEN, readme) == \
        ["README.md"]


def test_the_check_command_fails_on_a_hand_edit(tmp_path, capsys):
    gen = tmp_path / "generated"
    shutil.copytree(GEN, gen)
    args = ["--out", str(gen), "--readme", str(REPO / "README.md"), "--compare", str(tmp_path / "none"),
            "--speed-sweep", str(tmp_path / "none"), "--tradeoff", str(tmp_path / "none"),
            "--reliability", str(tmp_path / "none")]
    assert docs.main([*args, "--check"]) == 0
    (gen / "imitation.md").write_text((gen / "imitation.md").read_text().replace("| train |", "| train  |", 1))
    assert docs.main([*args, "--check"]) == 1
    assert "imitation.md differs" in capsys.readouterr().out


@pytest.fixture(scope="module")
def main_job(project_fmus, native_fmus, tmp_path_factory):
    """A fresh ``python -m cosim compare`` on the shipped artifacts (in-process, the full 1200-cycle runs
    and the transient scenario): the README's main job, run once for the tests of it here and in
    test_pipeline.py's end-to-end checks (``tests/test_pipeline.py::check_main_job``)."""
    from cosim.studies import experiments

    tmp = tmp_path_factory.mktemp("main_job")
    fmu_dir = tmp / "fmus"
    fmu_dir.mkdir()
    for name, path in {**project_fmus, **native_fmus}.items():
        (fmu_dir / f"{name}.fmu").symlink_to(path)
    out = tmp / "compare"
    assert experiments.main(["--executor", "inprocess", "--fmu-dir", str(fmu_dir), "--out", str(out)]) == 0
    return out


def test_the_main_job_runs_every_controller_at_both_speeds(main_job):
    from tests.test_pipeline import check_main_job

    check_main_job(main_job)


def test_the_main_job_tables_are_what_the_compare_gives(main_job):
    """The committed results tables and the README block against the fresh compare (``main_job``)."""
    out = main_job
    files = docs.render_compare(out)
    assert docs.differences(files, GEN, REPO / "README.md") == [], \
        "the compare's numbers moved: regenerate with python -m cosim docs --run"
    for figure in docs.FIGURES.values():
        assert (GEN / figure).stat().st_size > 10_000, figure


def test_every_generated_file_a_page_includes_exists():
    for page in (REPO / "docs").glob("*.md"):
        for name in re.findall(r'^\s*--8<-- "generated/([^"]+)"', page.read_text(), flags=re.M):
            assert (GEN / name).exists(), (page.name, name)


# ----------------------------------------------------------------------------- the site
def test_the_docs_build_in_strict_mode(tmp_path):
    """``mkdocs build --strict``: a broken link, a missing page or a missing included file fails.
    mkdocs comes with the ``docs`` extra (part of ``dev``); without it this test fails."""
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (tmp_path / "site" / "results" / "index.html").exists()


@pytest.mark.parametrize("break_it", ["link", "snippet", "page"])
def test_a_broken_link_a_missing_snippet_or_an_unlisted_page_fails_the_strict_build(tmp_path, break_it):
    site = tmp_path / "repo"
    shutil.copytree(REPO / "docs", site / "docs")
    shutil.copy(REPO / "mkdocs.yml", site / "mkdocs.yml")
    page = site / "docs" / "conventions.md"
    if break_it == "link":
        page.write_text(page.read_text() + "\nSee [nowhere](no-such-page.md).\n")
        expect = "no-such-page.md"
    elif break_it == "snippet":
        (site / "docs" / "generated" / "tradeoff.md").unlink()
        expect = "generated/tradeoff.md"
    else:
        (site / "docs" / "orphan.md").write_text("# A page nobody links\n")
        expect = "orphan.md"
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                          cwd=site, capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0
    assert expect in proc.stdout + proc.stderr


# ----------------------------------------------------------------------------- benchmark reports
def test_a_benchmark_report_names_its_machine_and_load(tmp_path, monkeypatch):
    import argparse
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_report", REPO / "benchmarks" / "_report.py")
    report = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(report)
    targets_spec = importlib.util.spec_from_file_location("bench_targets_for_report",
                                                          REPO / "benchmarks" / "_targets.py")
    targets = importlib.util.module_from_spec(targets_spec)
    sys.modules[targets_spec.name] = targets
    targets_spec.loader.exec_module(targets)
    monkeypatch.setattr(sys, "stdout", sys.stdout)  # restored after the test: capture() replaces it
    monkeypatch.setattr(sys, "argv", ["bench_demo.py", "--cycles", "10"])
    ap = argparse.ArgumentParser()
    report.add_docs_option(ap)
    print("demo figure: median 1.234 ms")
    t = targets.Target("demo median", 1.234, 2.0, "ms", basis="10 cycles")
    assert report.write_report("demo", ap.parse_args([]), [t], out_dir=tmp_path) is None  # no --docs: nothing
    path = report.write_report("demo", ap.parse_args(["--docs"]), [t], out_dir=tmp_path)
    text = path.read_text()
    assert path.name == "bench_demo.md"
    assert f"{report.cpu_model()}, {os.cpu_count()} logical CPUs" in text
    assert "Load average (1 / 5 / 15 min) at the start:" in text and "at the end:" in text
    assert "demo figure: median 1.234 ms" in text  # what the script printed
    assert "| demo median (10 cycles) | 1.234 ms | <= 2 ms | met |" in text
    assert "python benchmarks/bench_demo.py --cycles 10" in text


# ----------------------------------------------------------------------------- the plant's tables
GIT = re.compile(r"git [0-9a-f]{7,40}(?:\+dirty)?|--md [^\n]*")


def _same_but_provenance(got: str, committed: str) -> bool:
    """Equal once the commit a command names (and where it was told to write) are masked: the
    figures must agree, the code version they record moves with every commit."""
    return GIT.sub("<git>", got) == GIT.sub("<git>", committed)


def test_the_plant_calibration_table_is_what_the_plant_gives(tmp_path):
    from cosim.studies import plant_calibration

    md = tmp_path / "calibration.md"
    assert plant_calibration.main(["--md", str(md)]) == 0
    got = docs.render_copy(md, "plant_calibration.md", "results/calibration/calibration.md")["plant_calibration.md"]
    assert _same_but_provenance(got, (GEN / "plant_calibration.md").read_text()), \
        "regenerate with: python -m cosim docs --run"
    edited = re.sub(r"\|( *)yes( *)\|", r"|\1no \2|", got, count=1)
    assert edited != got and not _same_but_provenance(edited, (GEN / "plant_calibration.md").read_text())


@pytest.mark.slow
def test_the_soi_sweeps_are_what_the_plant_gives(tmp_path):
    """``python -m cosim maps`` (about a minute on two cores) against the committed sweep table."""
    from cosim.studies import plant_maps

    assert plant_maps.main(["--out", str(tmp_path), "--no-png"]) == 0
    got = docs.render_copy(tmp_path / "soi_sweeps.md", "soi_sweeps.md", "results/plant_maps/soi_sweeps.md")
    assert _same_but_provenance(got["soi_sweeps.md"], (GEN / "soi_sweeps.md").read_text())


@pytest.mark.slow
def test_the_speed_sweep_table_is_what_the_sweep_gives(project_fmus, native_fmus, tmp_path):
    """The full-speed-range table against a fresh constant-speed sweep and compare (a few minutes
    in-process)."""
    from cosim.studies import experiments

    fmu_dir = tmp_path / "fmus"
    fmu_dir.mkdir()
    for name, path in {**project_fmus, **native_fmus}.items():
        (fmu_dir / f"{name}.fmu").symlink_to(path)
    common = ["--executor", "inprocess", "--fmu-dir", str(fmu_dir)]
    assert experiments.main([*common, "--out", str(tmp_path / "compare")]) == 0
    assert experiments.main([*common, "--speeds", *map(str, docs.SWEEP_SPEEDS_RPM), "--transient-cycles", "0",
                             "--out", str(tmp_path / "sweep")]) == 0
    files = docs.render_speed_sweep(tmp_path / "sweep", tmp_path / "compare")
    assert docs.differences(files, GEN, None) == []

