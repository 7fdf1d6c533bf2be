"""The layer contracts of pyproject.toml ([tool.importlinter], ARCHITECTURE.md "Layers"): the tree keeps
them, and each contract catches the import it forbids when one is planted in a copy of the package."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def lint_imports(tree: Path) -> subprocess.CompletedProcess:
    """``lint-imports`` on the package under ``tree`` (the copy first on the path, not the installed one)."""
    if not LINT_IMPORTS.exists():
        pytest.fail(f"{LINT_IMPORTS} is missing: the dev extra installs import-linter")
    env = {**os.environ, "PYTHONPATH": str(tree)}
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache", "--no-logo"], cwd=tree, env=env, capture_output=True, text=True
    )


def planted_copy(tmp_path: Path, module: str, line: str) -> Path:
    """A copy of drip_lite and pyproject.toml with ``line`` appended to ``drip_lite/<module>.py``."""
    shutil.copytree(ROOT / "drip_lite", tmp_path / "drip_lite", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    with open(tmp_path / "drip_lite" / f"{module}.py", "a") as f:
        f.write(f"\n\ndef _planted():\n    {line}  # noqa\n")
    return tmp_path


def test_the_library_keeps_every_layer_contract():
    run = lint_imports(ROOT)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "3 kept, 0 broken" in run.stdout


@pytest.mark.parametrize(
    ("module", "line", "broken"),
    [
        # the world imports the harness, even inside a function
        (
            "geometry",
            "from drip_lite import evaluate",
            "geometry is not allowed to import drip_lite.evaluate",
        ),
        # the checkpoint format imports a learner (the cycle this layering removed)
        (
            "checkpoints",
            "from drip_lite import sac",
            "checkpoints is not allowed to import drip_lite.sac",
        ),
        # the world reaches for torch
        ("scenes", "import torch", "drip_lite.scenes is not allowed to import torch"),
        # two siblings of one layer import each other: rollouts imports sac already
        ("sac", "from drip_lite import rollouts", "No cycles are allowed in drip_lite"),
    ],
)
def test_a_planted_import_breaks_its_contract(tmp_path, module, line, broken):
    run = lint_imports(planted_copy(tmp_path, module, line))
    assert run.returncode != 0
    assert broken in run.stdout, run.stdout
