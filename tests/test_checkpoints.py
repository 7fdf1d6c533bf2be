"""Checkpoint files: read without running code from them (weights_only, numpy arrays allow-listed), every
shipped file still read exactly as before."""

import os
from pathlib import Path

import numpy as np
import pytest
import torch

from drip_lite.checkpoints import generator_from_state, load_checkpoint, save_checkpoint

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = sorted((ROOT / "data").rglob("*.pt"))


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
