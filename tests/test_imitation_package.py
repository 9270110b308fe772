"""The ``cosim.imitation`` package: torch only where training needs it, provenance
without absolute paths of this machine."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from cosim import imitation as im


def _imports_torch(code: str) -> bool:
    r = subprocess.run([sys.executable, "-c", code + "\nimport sys\nprint('torch' in sys.modules)"],
                       capture_output=True, text=True, cwd=im.REPO, check=True)
    return r.stdout.strip().splitlines()[-1] == "True"


def test_evaluation_and_cli_help_do_not_import_torch() -> None:
    assert not _imports_torch(
        "import contextlib, io\nimport cosim.imitation as im\nfrom cosim.__main__ import main\n"
        "im.evaluate_gap, im.core_from, im.export_weights, im.run_in_process\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        "    main(['train-imitation', '--help'])")
    assert im.train.__module__ == "cosim.imitation.training" and "torch" in sys.modules  # loaded on use


def test_provenance_paths_are_repository_relative(tmp_path: Path) -> None:
    parser = im.build_parser()
    art = im.REPO / "controllers_fmu" / "artifacts"
    cmd = im.command_line(parser, ["--quick", "--out", str(tmp_path), f"--artifacts={art}",
                                   "--svm-lpv", str(im.DEFAULT_SVM_LPV), "--seed", "3"])
    assert not any(Path(t).is_absolute() for t in cmd.replace("=", " ").split()), cmd
    assert "--artifacts=controllers_fmu/artifacts" in cmd and "--seed 3" in cmd, cmd
    assert f"--svm-lpv controllers_fmu/artifacts/{im.DEFAULT_SVM_LPV.name}" in cmd, cmd
    d = im.expert_description(im.SyntheticExpert(), im.DEFAULT_SVM_LPV)
    assert d["model_file"] == f"controllers_fmu/artifacts/{im.DEFAULT_SVM_LPV.name}"
