"""Checkpoint files (drip_lite/checkpoints.py): the format version, the kind, the entries and the shapes a
file must have, each refused with a message naming what was found and what was expected."""

from __future__ import annotations

import pytest
import torch

from drip_lite.checkpoints import (
    FORMAT_VERSION,
    load_checkpoint,
    load_state_checked,
    require_entries,
    save_checkpoint,
)


def test_a_saved_checkpoint_reads_back_with_its_format_kind_and_entries(tmp_path):
    save_checkpoint(tmp_path / "sub" / "a.pt", "sac", {"x": torch.arange(3), "info": {"seed": 2}})
    ck = load_checkpoint(tmp_path / "sub" / "a.pt", kinds=("sac", "ppo"))
    assert ck["format"] == FORMAT_VERSION and ck["kind"] == "sac" and ck["info"] == {"seed": 2}
    torch.testing.assert_close(ck["x"], torch.arange(3))
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["a.pt"]  # no temporary file left


@pytest.mark.parametrize("version", [0, FORMAT_VERSION + 1, "1"])
def test_a_checkpoint_of_another_format_version_is_refused_naming_both(tmp_path, version):
    torch.save({"format": version, "kind": "sac"}, tmp_path / "old.pt")
    with pytest.raises(ValueError, match=f"has format {version!r}; expected {FORMAT_VERSION}"):
        load_checkpoint(tmp_path / "old.pt")


def test_a_checkpoint_of_another_kind_a_foreign_file_and_a_missing_file_are_refused(tmp_path):
    save_checkpoint(tmp_path / "dp.pt", "dp", {})
    with pytest.raises(ValueError, match=r"holds a 'dp' model; expected one of \['sac'\]"):
        load_checkpoint(tmp_path / "dp.pt", kinds=("sac",))
    assert load_checkpoint(tmp_path / "dp.pt")["kind"] == "dp"  # no kinds: any kind
    torch.save({"kind": "sac"}, tmp_path / "no_format.pt")
    with pytest.raises(ValueError, match="not a drip_lite checkpoint"):
        load_checkpoint(tmp_path / "no_format.pt")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")


def test_require_entries_names_every_missing_entry():
    require_entries({"a": 1, "b": 2}, ("a", "b"), "SAC")
    with pytest.raises(ValueError, match=r"SAC checkpoint lacks 'b', 'c'; expected \['a', 'b', 'c'\]"):
        require_entries({"a": 1}, ("a", "b", "c"), "SAC")


def test_load_state_checked_names_missing_unexpected_and_mismatched_tensors():
    net = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.ReLU(), torch.nn.Linear(4, 2))
    state = {k: v.clone() + 1.0 for k, v in net.state_dict().items()}
    load_state_checked(net, state, "actor")  # a fitting state dict is loaded
    torch.testing.assert_close(net[0].weight, state["0.weight"])
    missing = {k: v for k, v in state.items() if k != "2.bias"}
    with pytest.raises(
        ValueError, match=r"actor: .*missing \['2.bias'\], unexpected \[\], shape mismatches \[\]"
    ):
        load_state_checked(net, missing, "actor")
    extra = {**state, "3.weight": torch.zeros(1)}
    with pytest.raises(ValueError, match=r"missing \[\], unexpected \['3.weight'\]"):
        load_state_checked(net, extra, "critic")
    wide = {**state, "0.weight": torch.zeros(5, 3)}
    with pytest.raises(ValueError, match=r"0.weight: file \(5, 3\) vs model \(4, 3\)"):
        load_state_checked(net, wide, "encoder")
    torch.testing.assert_close(net[0].weight, state["0.weight"])  # a refused state dict changes nothing
