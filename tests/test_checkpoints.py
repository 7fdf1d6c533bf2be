"""Checkpoint files: read without running code from them (weights_only, numpy arrays allow-listed), every
shipped file still read exactly as before; the format version, the kind, the entries and the shapes a file
must have, each refused with a message naming what was found and what was expected."""

import os
from pathlib import Path

import numpy as np
import pytest
import torch

from drip_lite.checkpoints import (
    FORMAT_VERSION,
    generator_from_state,
    load_checkpoint,
    load_state_checked,
    require_entries,
    save_checkpoint,
)

ROOT = Path(__file__).resolve().parent.parent
# every shipped checkpoint; notebook 02's toy results (data/results/toy/, tensors only, read with
# weights_only by drip_lite.toy and tested in tests/test_toy.py) are not checkpoints
SHIPPED = sorted(p for p in (ROOT / "data").rglob("*.pt") if "toy" not in p.relative_to(ROOT / "data").parts)


class _Payload:
    """What a hostile file carries: unpickling it calls os.system."""

    def __init__(self, command: str):
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


def _same(a, b) -> bool:
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return type(a) is type(b) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, float) and a != a:
        return isinstance(b, float) and b != b
    return type(a) is type(b) and a == b


def test_every_shipped_checkpoint_reads_as_it_did_with_full_unpickling():
    assert len(SHIPPED) >= 23
    for path in SHIPPED:
        trusted = torch.load(path, map_location="cpu", weights_only=False)  # our own files: trusted here
        assert _same(load_checkpoint(path), trusted), path


def test_a_checkpoint_carrying_code_is_refused_and_its_payload_never_runs(tmp_path, capsys):
    from drip_lite.__main__ import main

    marker = tmp_path / "ran"
    ck = load_checkpoint(ROOT / "data/checkpoints/sac.pt")
    torch.save({**ck, "note": _Payload(f"touch {marker}")}, tmp_path / "evil.pt")
    with pytest.raises(ValueError, match=r"evil.pt.*system.*refused"):
        load_checkpoint(tmp_path / "evil.pt")
    argv = ["evaluate", "--policy", str(tmp_path / "evil.pt"), "--trials", "1"]
    assert main(argv) == 2
    assert "refused: reading it could run code from the file" in capsys.readouterr().err
    assert not marker.exists()
    # the same payload in a resume file: refused before a training resumes from it
    from drip_lite.sac import SACTrainer

    save_checkpoint(
        tmp_path / "evil.resume", "sac_resume", {"config": {}, "state": _Payload(f"touch {marker}")}
    )
    with pytest.raises(ValueError, match="refused"):
        SACTrainer.load_resume(None, tmp_path / "evil.resume")
    assert not marker.exists()


def test_an_object_array_is_refused_like_any_other_python_object(tmp_path):
    save_checkpoint(tmp_path / "obj.pt", "sac", {"stats": np.array([{"a": 1}, None], dtype=object)})
    with pytest.raises(ValueError, match="refused"):
        load_checkpoint(tmp_path / "obj.pt")


def test_a_generator_restored_from_its_state_draws_the_same_numbers():
    rng = np.random.default_rng(7)
    rng.standard_normal(5)
    copy = generator_from_state(rng.bit_generator.state)
    np.testing.assert_array_equal(copy.standard_normal(9), rng.standard_normal(9))
    with pytest.raises(ValueError, match="bit generator 'os.system'"):
        generator_from_state({"bit_generator": "os.system", "state": {}})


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
