"""The import layering is enforced: `lint-imports` (import-linter) keeps the project's contract
(pyproject.toml) and fails on a package that imports against its own contract."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
LINT_IMPORTS = (shutil.which("lint-imports", path=str(Path(sys.executable).parent))
                or shutil.which("lint-imports"))

CONTRACT = """
[tool.importlinter]
root_package = "tinypkg"

[[tool.importlinter.contracts]]
name = "core below pipeline"
type = "layers"
containers = ["tinypkg"]
layers = ["pipeline", "core"]
"""


def _lint(cwd: Path, pythonpath: Path) -> subprocess.CompletedProcess[str]:
    assert LINT_IMPORTS is not None, "lint-imports is not installed (pip install import-linter)"
    env = {**os.environ, "PYTHONPATH": str(pythonpath)}
    return subprocess.run([LINT_IMPORTS, "--no-cache"], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=120)


def _tiny_package(root: Path, core_imports_pipeline: bool) -> None:
    pkg = root / "src" / "tinypkg"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "pipeline.py").write_text("from tinypkg import core\n\nVALUE = core.VALUE\n")
    core = "VALUE = 1\n"
    if core_imports_pipeline:  # the lower layer reaching up: against the contract
        core = "VALUE = 1\n\n\ndef helper():\n    from tinypkg import pipeline\n\n    return pipeline.VALUE\n"
    (pkg / "core.py").write_text(core)
    (root / "pyproject.toml").write_text(CONTRACT)


@pytest.mark.parametrize("violates", [False, True])
def test_contract_fails_an_import_against_it(tmp_path: Path, violates: bool) -> None:
    _tiny_package(tmp_path, core_imports_pipeline=violates)
    result = _lint(tmp_path, tmp_path / "src")
    if violates:
        assert result.returncode != 0, result.stdout
        assert "BROKEN" in result.stdout and "tinypkg.core -> tinypkg.pipeline" in result.stdout
    else:
        assert result.returncode == 0, result.stdout + result.stderr
        assert "1 kept, 0 broken" in result.stdout


def test_project_keeps_its_layers() -> None:
    result = _lint(REPO, REPO / "src")
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout
