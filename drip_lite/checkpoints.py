"""Checkpoint files: one ``torch.save`` dict per trained model, with its kind (``sac``, ``dp``, ...), its
config and the encoder's config, so that a file of another kind or shape is refused with a message that
names both (issue 7: "a checkpoint of the wrong kind or shape fails with a message naming what was
expected"). Files are written to a temporary name, then renamed. Resume files of the long runs (SAC, PPO,
diffusion training) are checkpoints too; :func:`read_resume` and :func:`restore_resume_state` turn any
trouble with one into :class:`UnreadableResume`.
"""

from __future__ import annotations

import os
import pickle
import re
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from drip_lite.files import BIT_GENERATORS as BIT_GENERATORS  # re-exported: resume files use them
from drip_lite.files import generator_from_state as generator_from_state

FORMAT_VERSION = 1


def _numpy_array_globals() -> list:
    """The globals numpy's pickled arrays name, and nothing else: ``_reconstruct``, ``ndarray``, ``dtype``
    and the classes of the plain dtypes stored (21 of the shipped checkpoints hold float64 arrays; resume
    files hold float32 / float64 / int64 / bool / uint8 ones). An object array needs ``ObjectDType``,
    which is not here, so it is refused like any other Python object."""
    try:
        from numpy._core.multiarray import _reconstruct
    except ImportError:  # numpy < 2
        from numpy.core.multiarray import _reconstruct
    plain = (np.float64, np.float32, np.int64, np.int32, np.bool_, np.uint8)
    return [_reconstruct, np.ndarray, np.dtype, *{type(np.dtype(t)) for t in plain}]


NUMPY_ARRAY_GLOBALS = _numpy_array_globals()
"""allowed, besides tensors and plain data, when a checkpoint is read (``torch.load(weights_only=True)``)"""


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
    drip_lite checkpoint, or (when ``kinds`` is given) one of another kind. Only tensors, plain data and
    numpy arrays are read (``weights_only=True`` with :data:`NUMPY_ARRAY_GLOBALS`): a file that names any
    other Python object is refused before anything in it runs."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {str(path)!r} does not exist")
    try:
        with torch.serialization.safe_globals(NUMPY_ARRAY_GLOBALS):
            ck = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        text = str(e)
        detail = text.split("WeightsUnpickler error:")[-1].split("Check the documentation")[0].strip()
        found = re.search(r"GLOBAL (\S+)|but got (<[^>]*>)", text)
        if found is None:  # not a pickle of plain data at all (a text file, a damaged one)
            raise ValueError(
                f"checkpoint {str(path)!r} could not be read as a torch file: {detail}"
            ) from None
        what = found.group(1) or found.group(2)
        raise ValueError(
            f"checkpoint {str(path)!r} holds a Python object other than tensors, numbers, strings and "
            f"numpy arrays ({what}); refused: reading it could run code from the file"
        ) from None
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


class UnreadableResume(ValueError):
    """A resume file that cannot be read or restored: damaged, of an older version, hand-edited, or
    holding Python objects (refused unread: :func:`drip_lite.checkpoints.load_checkpoint`)."""


def read_resume(path: Path, kind: str) -> dict:
    """The resume checkpoint ``path`` of ``kind`` (``sac_resume``, ``ppo_resume``, ``diffusion_resume``), or
    :class:`UnreadableResume`."""
    try:
        ck = load_checkpoint(path, kinds=(kind,))
    except ValueError as e:
        raise UnreadableResume(f"resume file {str(path)!r} cannot be used: {e}") from None
    if not isinstance(ck.get("config"), dict) or not isinstance(ck.get("state"), dict):
        raise UnreadableResume(f"resume file {str(path)!r} lacks its 'config' or 'state' entry")
    return ck


def restore_resume_state(path: Path, restore) -> None:
    """Call ``restore()`` (a trainer reading a resume file's state); a state that does not fit (a file of
    an older version, hand-edited or damaged) raises UnreadableResume naming the file."""
    try:
        restore()
    except (KeyError, TypeError, ValueError, RuntimeError, IndexError) as e:
        raise UnreadableResume(
            f"resume file {str(path)!r} does not hold a resumable state ({type(e).__name__}: {e})"
        ) from None
