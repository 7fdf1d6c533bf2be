"""Files, the bottom layer every other module may use: writes that appear whole or not at all, content
hashes (what "current" is judged by), paths relative to the repository root, JSON documents, and numpy
generators restored from plain data (resume files run no code when read).

A reader looking for "how does this project write a file safely" finds it here, and only here.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
"""the repository's root folder (the parent of the ``drip_lite`` package)"""


def file_sha256(path: str | os.PathLike) -> str:
    """Content hash of a file: what "current" is judged by (file times change with every checkout)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def atomic_write(path: str | os.PathLike, write: Callable[[str], object], suffix: str = ".tmp") -> None:
    """Call ``write(temporary_file_name)`` on a uniquely named file next to ``path``, then rename it over
    ``path``: the file appears whole or not at all, and two writers never share a temporary name.
    ``suffix`` ends the temporary name (a writer that picks its format from the extension, as matplotlib
    and PIL do, needs the real one, e.g. ``".tmp.png"``). The file gets the permissions of a plain new
    file (umask applied), not ``mkstemp``'s private 0600."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    try:
        write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all (temporary name in the same folder, then rename)."""
    atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def finite_or_null(doc):
    """``doc`` with every non-finite float (NaN: a level without scenes, a mean over no success; +-inf)
    replaced by None, recursively through dicts, lists and tuples: JSON has no NaN (Python writes a bare
    ``NaN`` that strict parsers refuse), so the files hold ``null`` there."""
    if isinstance(doc, float):
        return doc if math.isfinite(doc) else None
    if isinstance(doc, dict):
        return {k: finite_or_null(v) for k, v in doc.items()}
    if isinstance(doc, list | tuple):
        return [finite_or_null(v) for v in doc]
    return doc


def write_json(doc: dict, path: str | os.PathLike) -> None:
    """Write ``doc`` as indented strict JSON (non-finite floats as ``null``: :func:`finite_or_null`), whole
    or not at all (temporary name, then rename)."""
    atomic_write_text(path, json.dumps(finite_or_null(doc), indent=1, allow_nan=False) + "\n")


RESULT_METRIC_FIELDS = (
    "success_rate",
    "ci95",
    "path_length",
    "steps",
    "gear_shifts",
    "ms_per_step",
    "terminations",
    "by_kind",
    "by_level",
)
"""the fields of a result document (``evaluate.summarize``) that hold numbers only"""


_NAN = getattr(json.decoder, "NaN", float("nan"))
"""the NaN object ``json.loads`` gives for a bare ``NaN`` (one object: documents compare equal with
``==`` as they did when the files held ``NaN``)"""


def _nan_for_null(x):
    if x is None:
        return _NAN
    if isinstance(x, dict):
        return {k: _nan_for_null(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_nan_for_null(v) for v in x]
    return x


def read_result_json(path: str | os.PathLike):
    """A result document as the evaluation made it: the ``null`` that :func:`write_json` writes for a
    non-finite metric is read back as NaN under :data:`RESULT_METRIC_FIELDS` (what a fresh evaluation's
    document holds, and what files written before the change hold as a bare ``NaN``), while a ``null``
    among the metadata (a built-in policy's ``policy_sha256``, a config's ``k_ratio``) stays None."""
    doc = json.loads(Path(path).read_text())
    if isinstance(doc, dict):
        for k in RESULT_METRIC_FIELDS:
            if k in doc:
                doc[k] = _nan_for_null(doc[k])
    return doc


def repo_relative(spec: str | os.PathLike) -> str:
    """An existing path inside the repository as a path relative to its root (so results written from
    the CLI and from a notebook name the same file); anything else (a built-in name) unchanged."""
    p = Path(spec)
    if p.exists():
        try:
            return p.resolve().relative_to(REPO_ROOT).as_posix()
        except ValueError:
            return str(p)
    return str(spec)


def refuse_output_over_inputs(
    out: str | os.PathLike, inputs: Mapping[str, str | os.PathLike | None], out_name: str = "--out"
) -> None:
    """Refuse (``ValueError``) an output ``out`` that is the same file as one of ``inputs`` (what names
    it, e.g. ``"--scenes"`` -> its path; None and names of no existing file are skipped): by path, after
    ``..`` and links, or as a hard link. The command would destroy what it reads; refused before any work,
    so the input stays as it was."""
    out = Path(out)
    for name, spec in inputs.items():
        if spec is None or not Path(spec).is_file():
            continue
        same = os.path.samefile(out, spec) if out.exists() else out.resolve() == Path(spec).resolve()
        if same:
            raise ValueError(
                f"{out_name} {str(out)!r} is the same file as {name} {str(spec)!r}; refused: writing it "
                "would overwrite an input of the command (choose another output path)"
            )


BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")
"""numpy bit generators a stored generator state may name"""


def generator_from_state(state: dict) -> np.random.Generator:
    """The ``np.random.Generator`` whose ``bit_generator.state`` is ``state`` (a generator stored as plain
    data in a resume file, so that reading it back runs no code)."""
    name = state.get("bit_generator") if isinstance(state, dict) else None
    if name not in BIT_GENERATORS:
        raise ValueError(f"generator state names bit generator {name!r}; expected one of {BIT_GENERATORS}")
    bit = getattr(np.random, name)()
    bit.state = state
    return np.random.Generator(bit)
