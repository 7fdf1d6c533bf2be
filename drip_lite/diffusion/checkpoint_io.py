"""Diffusion checkpoints: write one (:func:`save_diffusion_checkpoint`: config, encoder config, f_phi,
eps_theta, k*, the embedded SAC prior, the critics, the loss history, ``info``) and read it back as a model
(:func:`model_from_checkpoint`) or an evaluation policy (:func:`policy_from_checkpoint`,
:func:`load_diffusion_policy`), refusing another method or encoder shape with a message naming both.

The ``encoder`` and ``head`` entries are always the weights the checkpoint *evaluates*: with
``DiffusionConfig.ema`` on and ``ema_eval`` (Diffusion Policy) the averaged ones, the raw trained weights
kept beside them as ``raw_weights``; with ``ema_eval=False`` (Diffusion-QL) the raw ones, the average kept
as ``ema_weights``. The ``bc_gauss`` baseline's file has the same layout with its Gaussian head and no k*.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from drip_lite.checkpoints import load_checkpoint, load_state_checked, require_entries, save_checkpoint
from drip_lite.diffusion.config import (
    BASELINE_METHODS,
    METHODS,
    TRAIN_METHOD_NAMES,
    DiffusionConfig,
    method_spec,
)
from drip_lite.diffusion.gaussian_bc import GaussianBCModel, GaussianBCPolicy
from drip_lite.diffusion.inference import DiffusionPolicy
from drip_lite.diffusion.networks import Critic, DiffusionModel, RLPrior
from drip_lite.nets import EncoderConfig, encoder_config_dict, encoder_config_from_dict


def save_diffusion_checkpoint(
    path: str | Path,
    model: DiffusionModel | GaussianBCModel,
    prior: RLPrior | None = None,
    critic: Critic | None = None,
    history: Mapping[str, np.ndarray] | None = None,
    info: Mapping[str, Any] | None = None,
    other_weights: Mapping[str, DiffusionModel | GaussianBCModel] | None = None,
) -> None:
    """Write ``path`` (kind = the method name) with the config (:meth:`DiffusionConfig.to_dict`), the encoder
    config, f_phi, eps_theta (or the Gaussian head), k*, the embedded SAC prior, the critics (offline RL),
    the loss history and the run's ``info``; atomically. ``model`` holds the weights the file evaluates;
    ``other_weights`` names further weight sets of the same network (``raw_weights`` / ``ema_weights``),
    stored as their ``encoder`` and ``head`` state dicts."""
    entries = {
        "config": model.config.to_dict(),
        "encoder_config": encoder_config_dict(model.encoder_config),
        "encoder": model.encoder.state_dict(),
        "head": model.head.state_dict(),
        "k_star": int(model.k_star) if isinstance(model, DiffusionModel) else None,
        "prior": prior.state() if prior is not None else None,
        "critic": critic.state_dict() if critic is not None else None,
        "history": stored_history(history or {}),
        "info": dict(info or {}),
    }
    for name, other in (other_weights or {}).items():
        if name in entries:
            raise ValueError(f"weight set {name!r} would overwrite the checkpoint entry of that name")
        entries[name] = {"encoder": other.encoder.state_dict(), "head": other.head.state_dict()}
    save_checkpoint(path, model.method, entries)


def stored_history(history: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The per-step loss history as a checkpoint stores it: float32 (a loss needs no more digits) and without
    the series that are NaN at every step (an imitation run's critic entries), so that a long run stays
    small in git: DP's 282,880 steps take 1.1 MB instead of 9.1 MB."""
    out = {}
    for key, values in history.items():
        values = np.asarray(values, dtype=np.float32)
        if values.size and np.isnan(values).all():
            continue
        out[key] = values
    return out


def compact_checkpoint_history(path: str | Path) -> int:
    """Rewrite a checkpoint written before :func:`stored_history` with its history stored that way (weights,
    config and ``info`` untouched, so it stays current for the pipeline); returns the bytes saved."""
    path = Path(path)
    before = path.stat().st_size
    ck = load_checkpoint(path)
    kind = ck.pop("kind")
    ck.pop("format", None)
    ck["history"] = stored_history(ck.get("history") or {})
    save_checkpoint(path, kind, ck)
    return before - path.stat().st_size


def model_from_checkpoint(
    ck: Mapping[str, Any],
    method: str | None = None,
    encoder_config: EncoderConfig | None = None,
    weights: str | None = None,
) -> tuple[DiffusionModel | GaussianBCModel, RLPrior | None]:
    """The (model, prior) of a diffusion (or ``bc_gauss``) checkpoint dict. ``method`` / ``encoder_config``:
    what the caller expects; a checkpoint of another method or encoder shape is refused with a message
    naming both. ``weights``: None = the evaluated weights (``encoder`` / ``head``), or the name of another
    stored set (``raw_weights``, ``ema_weights``)."""
    kind = ck.get("kind")
    if kind not in METHODS and kind not in BASELINE_METHODS:
        raise ValueError(
            f"checkpoint holds a {kind!r} model; expected a diffusion method "
            f"({', '.join(TRAIN_METHOD_NAMES)})"
        )
    if method is not None:
        method_spec(method)
        if method != kind:
            raise ValueError(f"checkpoint holds a {kind!r} model; expected {method!r}")
    gaussian = kind in BASELINE_METHODS
    need = ("encoder_config", "config", "encoder", "head") + (() if gaussian else ("k_star",))
    require_entries(ck, need, repr(kind))
    enc_cfg = encoder_config_from_dict(dict(ck["encoder_config"]))
    if encoder_config is not None and encoder_config != enc_cfg:
        raise ValueError(f"checkpoint's {kind!r} encoder has shape {enc_cfg}; expected {encoder_config}")
    config = DiffusionConfig.from_dict(ck["config"])
    if gaussian:
        model = GaussianBCModel(kind, config, enc_cfg)
    else:
        model = DiffusionModel(kind, config, enc_cfg, int(ck["k_star"]))
    state = ck
    if weights is not None:
        if not isinstance(ck.get(weights), Mapping):
            stored = [k for k in ("raw_weights", "ema_weights") if isinstance(ck.get(k), Mapping)]
            raise ValueError(
                f"checkpoint {kind!r} has no weight set {weights!r}; it stores {stored or 'none'}"
            )
        state = ck[weights]
    load_state_checked(model.encoder, state["encoder"], f"{kind!r} encoder")
    load_state_checked(model.head, state["head"], f"{kind!r} {'Gaussian' if gaussian else 'eps_theta'} head")
    prior = RLPrior.from_state(ck["prior"], f"{kind!r} embedded SAC prior") if ck.get("prior") else None
    return model.eval(), prior


def critic_from_checkpoint(ck: Mapping[str, Any]) -> Critic:
    """The critics Q_1, Q_2 stored in a critic method's checkpoint (N-candidate selection needs them)."""
    kind = ck.get("kind")
    if ck.get("critic") is None:
        raise ValueError(
            f"checkpoint {kind!r} stores no critics; N-candidate selection by Q needs a critic method's "
            "checkpoint (dql, dql_rlinit, drip_rl)"
        )
    config = DiffusionConfig.from_dict(ck["config"])
    critic = Critic(encoder_config_from_dict(dict(ck["encoder_config"])), config.critic_hidden)
    load_state_checked(critic, ck["critic"], f"{kind!r} critics")
    return critic.eval()


def policy_from_checkpoint(
    ck: Mapping[str, Any],
    method: str | None = None,
    encoder_config: EncoderConfig | None = None,
    **kwargs,
) -> DiffusionPolicy | GaussianBCPolicy:
    """The evaluation policy of a checkpoint dict (``policies.load_checkpoint_policy`` calls this): a
    :class:`DiffusionPolicy`, ``kwargs`` its options (k_ratio, prior_start, clip, start_from_prior,
    n_candidates, device; the critics are read from the file when N-candidate selection is on), or for
    ``bc_gauss`` a :class:`GaussianBCPolicy` (options mode, device)."""
    model, prior = model_from_checkpoint(ck, method, encoder_config)
    if isinstance(model, GaussianBCModel):
        other = sorted(set(kwargs) - {"mode", "device"})
        if other:  # a diffusion chain's options (k_ratio, sigma_scale, ...): say so instead of a TypeError
            raise ValueError(
                f"a bc_gauss checkpoint is a Gaussian head, not a chain; it takes mode and device, not "
                f"{', '.join(other)}"
            )
        return GaussianBCPolicy(model, **kwargs)
    n_cand = kwargs.get("n_candidates")
    n_cand = model.config.n_candidates if n_cand is None else n_cand
    if n_cand is not None and not isinstance(n_cand, bool) and isinstance(n_cand, int) and n_cand > 1:
        kwargs["critic"] = critic_from_checkpoint(ck)
    return DiffusionPolicy(model, prior, **kwargs)


def load_diffusion_policy(
    path: str | Path, method: str | None = None, encoder_config: EncoderConfig | None = None, **kwargs
) -> DiffusionPolicy:
    """Read ``path`` and build its policy (see :func:`policy_from_checkpoint`)."""
    return policy_from_checkpoint(load_checkpoint(path), method, encoder_config, **kwargs)
