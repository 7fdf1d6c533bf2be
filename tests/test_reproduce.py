"""Tests of the notebook runner behind `make reproduce` and of the profile switch."""

from __future__ import annotations

import nbformat
import pytest
from nbclient.exceptions import CellExecutionError

from drip_lite.config import check_profile, profile_from_env
from drip_lite.reproduce import execute_notebook


def _notebook(tmp_path, source: str):
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell(source)]
    path = tmp_path / "01_demo.ipynb"
    nbformat.write(nb, path)
    return path


def test_unknown_profile_is_refused_with_the_choices():
    with pytest.raises(ValueError, match="ci, quick, full"):
        check_profile("fast")


def test_profile_comes_from_the_environment_variable(monkeypatch):
    monkeypatch.setenv("DRIP_PROFILE", "quick")
    assert profile_from_env() == "quick"
    monkeypatch.delenv("DRIP_PROFILE")
    assert profile_from_env() == "full"


def test_executed_notebook_sees_the_profile_and_is_written_with_outputs(tmp_path):
    path = _notebook(tmp_path, "import os\nprint(os.environ['DRIP_PROFILE'])")
    out = tmp_path / "out" / "01_demo.ipynb"
    execute_notebook(path, "ci", out=out)
    executed = nbformat.read(out, as_version=4)
    assert executed.cells[0].outputs[0]["text"].strip() == "ci"
    assert not nbformat.read(path, as_version=4).cells[0].outputs  # the source was left alone


def test_a_failing_notebook_raises_and_leaves_no_half_written_file(tmp_path):
    path = _notebook(tmp_path, "raise RuntimeError('boom')")
    out = tmp_path / "out" / "01_demo.ipynb"
    with pytest.raises(CellExecutionError, match="boom"):
        execute_notebook(path, "ci", out=out)
    assert not out.exists() and not out.with_suffix(".ipynb.tmp").exists()
