"""Diffusion checkpoints: write one (:func:`save_diffusion_checkpoint`: config, encoder config, f_phi,
eps_theta, k*, the embedded SAC prior, the critics, the loss history, ``info``) and read it back as a model
(:func:`model_from_checkpoint`) or an evaluation policy (:func:`policy_from_checkpoint`,
:func:`load_diffusion_policy`), refusing another method or encoder shape with a message naming both.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from drip_lite.checkpoints import load_checkpoint, load_state_checked, require_entries, save_checkpoint
from drip_lite.diffusion.config import METHOD_NAMES, METHODS, DiffusionConfig, method_spec
from drip_lite.diffusion.inference import DiffusionPolicy
from drip_lite.diffusion.networks import Critic, DiffusionModel, RLPrior
from drip_lite.nets import EncoderConfig, encoder_config_dict, encoder_config_from_dict


def save_diffusion_checkpoint(
    path: str | Path,
    model: DiffusionModel,
    prior: RLPrior | None = None,
    critic: Critic | None = None,
    history: Mapping[str, np.ndarray] | None = None,
    info: Mapping[str, Any] | None = None,
) -> None:
    """Write ``path`` (kind = the method name) with the config, the encoder config, f_phi, eps_theta, k*, the
    embedded SAC prior, the critics (offline RL), the loss history and the run's ``info``; atomically."""
    save_checkpoint(
        path,
        model.method,
        {
            "config": asdict(model.config),
            "encoder_config": encoder_config_dict(model.encoder_config),
            "encoder": model.encoder.state_dict(),
            "head": model.head.state_dict(),
            "k_star": int(model.k_star),
            "prior": prior.state() if prior is not None else None,
            "critic": critic.state_dict() if critic is not None else None,
            "history": {k: np.asarray(v) for k, v in (history or {}).items()},
            "info": dict(info or {}),
        },
    )


def model_from_checkpoint(
    ck: Mapping[str, Any], method: str | None = None, encoder_config: EncoderConfig | None = None
) -> tuple[DiffusionModel, RLPrior | None]:
    """The (model, prior) of a diffusion checkpoint dict. ``method`` / ``encoder_config``: what the caller
    expects; a checkpoint of another method or encoder shape is refused with a message naming both."""
    kind = ck.get("kind")
    if kind not in METHODS:
        raise ValueError(
            f"checkpoint holds a {kind!r} model; expected a diffusion method ({', '.join(METHOD_NAMES)})"
        )
    if method is not None:
        method_spec(method)
        if method != kind:
            raise ValueError(f"checkpoint holds a {kind!r} model; expected {method!r}")
    require_entries(ck, ("encoder_config", "config", "k_star", "encoder", "head"), repr(kind))
    enc_cfg = encoder_config_from_dict(dict(ck["encoder_config"]))
    if encoder_config is not None and encoder_config != enc_cfg:
        raise ValueError(f"checkpoint's {kind!r} encoder has shape {enc_cfg}; expected {encoder_config}")
    config = DiffusionConfig.from_dict(ck["config"])
    model = DiffusionModel(kind, config, enc_cfg, int(ck["k_star"]))
    load_state_checked(model.encoder, ck["encoder"], f"{kind!r} encoder")
    load_state_checked(model.head, ck["head"], f"{kind!r} eps_theta head")
    prior = RLPrior.from_state(ck["prior"], f"{kind!r} embedded SAC prior") if ck.get("prior") else None
    return model.eval(), prior


def policy_from_checkpoint(
    ck: Mapping[str, Any],
    method: str | None = None,
    encoder_config: EncoderConfig | None = None,
    **kwargs,
) -> DiffusionPolicy:
    """The :class:`DiffusionPolicy` of a checkpoint dict (``policies.load_checkpoint_policy`` calls this);
    ``kwargs`` are the policy's options (k_ratio, prior_start, clip, start_from_prior, device)."""
    model, prior = model_from_checkpoint(ck, method, encoder_config)
    return DiffusionPolicy(model, prior, **kwargs)


def load_diffusion_policy(
    path: str | Path, method: str | None = None, encoder_config: EncoderConfig | None = None, **kwargs
) -> DiffusionPolicy:
    """Read ``path`` and build its policy (see :func:`policy_from_checkpoint`)."""
    return policy_from_checkpoint(load_checkpoint(path), method, encoder_config, **kwargs)
