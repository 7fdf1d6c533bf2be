"""Plumbing for the pipeline: a method's checkpoint file name (:func:`checkpoint_name`), whether a file on
disk is current for a config and seed (:func:`checkpoint_is_current`), and the rollout dataset file
(:func:`load_transitions`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drip_lite.checkpoints import load_checkpoint
from drip_lite.diffusion.config import DiffusionConfig, method_spec
from drip_lite.diffusion.data import TransitionData


def checkpoint_name(method: str, k_ratio: float | None = None, seed: int = 0) -> str:
    """File name of a method's checkpoint under ``data/checkpoints/``: ``drip_il.pt``; a k*/K sweep run that
    retrains (``k_ratio`` set) ``drip_il_k0.1.pt``; training seeds beyond 0 ``drip_il_s1.pt``."""
    method_spec(method)
    name = method if k_ratio is None else f"{method}_k{k_ratio:g}"
    return f"{name}.pt" if seed == 0 else f"{name}_s{seed}.pt"


def checkpoint_is_current(
    path: str | Path, method: str, config: DiffusionConfig, seed: int = 0, n_pairs: int | None = None
) -> bool:
    """Whether ``path`` holds ``method`` trained with exactly ``config`` and ``seed`` (and, if given, on a
    dataset of ``n_pairs`` pairs): the pipeline reuses such a file and retrains when anything changed.
    Configs compare as :meth:`DiffusionConfig.to_dict` (the later options at their default left out, so
    files written before them stay current)."""
    path = Path(path)
    if not path.is_file():
        return False
    try:
        ck = load_checkpoint(path)
    except ValueError:
        return False
    info = ck.get("info", {})
    return (
        ck["kind"] == method
        and ck.get("config") == config.to_dict()
        and info.get("seed") == seed
        and (n_pairs is None or info.get("n_pairs") == n_pairs)
    )


def load_transitions(path: str | Path) -> TransitionData:
    """The rollout dataset from an ``.npz`` with the flat keys of :meth:`TransitionData.from_arrays`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"dataset {str(path)!r} does not exist")
    with np.load(path) as f:
        return TransitionData.from_arrays({k: f[k] for k in f.files})
