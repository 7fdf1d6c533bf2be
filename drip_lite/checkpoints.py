"""Checkpoint files: one ``torch.save`` dict per trained model, with its kind (``sac``, ``dp``, ...), its
config and the encoder's config, so that a file of another kind or shape is refused with a message that
names both (issue 7: "a checkpoint of the wrong kind or shape fails with a message naming what was
expected"). Files are written to a temporary name, then renamed.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import torch

FORMAT_VERSION = 1


def save_checkpoint(path: str | os.PathLike, kind: str, payload: dict[str, Any]) -> None:
    """Write ``{"format": FORMAT_VERSION, "kind": kind, **payload}`` to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    os.close(fd)
    try:
        torch.save({"format": FORMAT_VERSION, "kind": kind, **payload}, tmp)
        os.chmod(tmp, 0o644)  # mkstemp makes files private; results are for everyone
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_checkpoint(path: str | os.PathLike, kinds: tuple[str, ...] | None = None) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint`; refuse a missing file, a file that is not a
    drip_lite checkpoint, or (when ``kinds`` is given) one of another kind."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {str(path)!r} does not exist")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # torch raises several types for a corrupt or foreign file
        raise ValueError(f"checkpoint {str(path)!r} could not be read as a torch file: {e}") from None
    if not isinstance(ck, dict) or "kind" not in ck or "format" not in ck:
        raise ValueError(f"{str(path)!r} is not a drip_lite checkpoint (no 'kind' / 'format' entries)")
    if ck["format"] != FORMAT_VERSION:
        raise ValueError(f"checkpoint {str(path)!r} has format {ck['format']!r}; expected {FORMAT_VERSION}")
    if kinds is not None and ck["kind"] not in kinds:
        raise ValueError(
            f"checkpoint {str(path)!r} holds a {ck['kind']!r} model; expected one of {list(kinds)}"
        )
    return ck


def require_entries(ck: dict, names: tuple[str, ...], what: str) -> None:
    """Refuse a checkpoint dict that lacks any of ``names`` (a truncated save, a hand-edited file), naming
    the missing entries and ``what`` the file was read as, instead of a bare KeyError further down."""
    missing = [n for n in names if n not in ck]
    if missing:
        raise ValueError(f"{what} checkpoint lacks {', '.join(map(repr, missing))}; expected {list(names)}")


def load_state_checked(module: torch.nn.Module, state: dict, what: str) -> None:
    """``module.load_state_dict(state)`` with a message naming the mismatched tensors and both shapes."""
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    extra = sorted(set(state) - set(own))
    wrong = [
        f"{k}: file {tuple(state[k].shape)} vs model {tuple(own[k].shape)}"
        for k in own
        if k in state and state[k].shape != own[k].shape
    ]
    if missing or extra or wrong:
        raise ValueError(
            f"{what}: the checkpoint does not fit this network (missing {missing[:4]}, "
            f"unexpected {extra[:4]}, "
            f"shape mismatches {wrong[:4]})"
        )
    module.load_state_dict(state)
