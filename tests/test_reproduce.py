"""Tests of the notebook runner behind `make reproduce` and of the profile switch."""

from __future__ import annotations

import nbformat
import pytest
from nbclient.exceptions import CellExecutionError

from drip_lite.config import check_profile, profile_from_env
from drip_lite.reproduce import execute_notebook


def _notebook(tmp_path, source: str, name: str = "01_demo.ipynb"):
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell(source)]
    path = tmp_path / name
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


def test_notebooks_run_side_by_side_give_each_its_own_outputs_in_order(tmp_path):
    from drip_lite.reproduce import execute_notebooks

    paths = [
        _notebook(tmp_path, f"import os\nprint({i}, os.environ['DRIP_PROFILE'])", f"0{i}_demo.ipynb")
        for i in range(3)
    ]
    seconds = execute_notebooks(paths, "ci", out_dir=tmp_path / "out", jobs=2)
    assert list(seconds) == [p.name for p in paths]
    for i, p in enumerate(paths):
        text = nbformat.read(tmp_path / "out" / p.name, as_version=4).cells[0].outputs[0]["text"]
        assert text.strip() == f"{i} ci"


def test_a_failing_notebook_among_parallel_ones_is_raised(tmp_path):
    from drip_lite.reproduce import execute_notebooks

    good = _notebook(tmp_path, "x = 1")
    bad = _notebook(tmp_path, "raise RuntimeError('boom')", "02_bad.ipynb")
    with pytest.raises(CellExecutionError, match="boom"):
        execute_notebooks([good, bad], "ci", out_dir=tmp_path / "out", jobs=2)
    assert not (tmp_path / "out" / bad.name).exists()


def test_zero_jobs_is_refused():
    from drip_lite.reproduce import execute_notebooks

    with pytest.raises(ValueError, match="at least 1"):
        execute_notebooks([], "ci", jobs=0)
