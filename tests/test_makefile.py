"""The Makefile: `make lab` starts JupyterLab as root too (a container, a CI box), where it needs
--allow-root, and passes nothing extra otherwise."""

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _lab_command(tmp_path, uid: str) -> str:
    fake = tmp_path / "bin"
    fake.mkdir(exist_ok=True)
    (fake / "id").write_text(f"#!/bin/sh\necho {uid}\n")
    (fake / "id").chmod(0o755)
    env = {**os.environ, "PATH": f"{fake}{os.pathsep}{os.environ['PATH']}"}
    out = subprocess.run(
        ["make", "-n", "-s", "lab"], cwd=ROOT, env=env, capture_output=True, text=True, check=True
    )
    return next(line for line in out.stdout.splitlines() if "jupyter lab" in line)


@pytest.mark.skipif(shutil.which("make") is None, reason="no make")
def test_make_lab_passes_allow_root_only_when_run_as_root(tmp_path):
    assert _lab_command(tmp_path, "0").endswith("jupyter lab notebooks --allow-root")
    assert "--allow-root" not in _lab_command(tmp_path, "1000")
