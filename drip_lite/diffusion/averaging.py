"""Weight averaging of the actor (issue 22): an exponential moving average of f_phi + eps_theta kept by
torch's ``swa_utils.AveragedModel`` (:func:`averaged_actor`), with Diffusion Policy's power-law warm-up or a
constant decay (:func:`ema_decay`), updated on a step schedule (:func:`ema_due`). Off unless
``DiffusionConfig.ema`` is set; the paper's Table I gives no averaging.
"""

from __future__ import annotations

from torch import nn
from torch.optim.swa_utils import AveragedModel

from drip_lite.diffusion.config import EMA_KINDS, DiffusionConfig


def ema_decay(kind: str, n: int, decay: float, power: float = 0.75) -> float:
    """The decay of the n-th update of the average (n = 0, 1, ...; the new average is d * average +
    (1 - d) * weights). ``"power"``: d = min(decay, 1 - (1 + n)^-power), Diffusion Policy's warm-up
    (diffusers' ``EMAModel.get_decay`` with inv_gamma = 1: d = 0 at n = 0, a copy; 0.41 at n = 1; 0.99 by
    n ~ 460 at power 0.75); ``"constant"``: d = decay for n >= 1 (Diffusion-QL's ``EMA``), the copy at n = 0
    as ``AveragedModel`` makes it."""
    if n < 0:
        raise ValueError(f"n is {n!r}; expected the number of earlier updates, >= 0")
    if kind == "power":
        return min(decay, 1.0 - (1.0 + n) ** -power)
    if kind == "constant":
        return decay if n > 0 else 0.0
    raise ValueError(f"ema kind is {kind!r}; expected one of {', '.join(EMA_KINDS)}")


def averaged_actor(model: nn.Module, config: DiffusionConfig) -> AveragedModel:
    """``AveragedModel`` of ``model`` (a deep copy: the initial weights until the first update) whose update
    is the EMA of ``config`` (:func:`ema_decay` at the average's ``n_averaged``). Parameters are averaged,
    buffers copied (the model has no running statistics)."""
    if config.ema is None:
        raise ValueError("config.ema is None; the averaged actor needs 'power' or 'constant'")
    kind, decay, power = config.ema, config.ema_decay, config.ema_power

    def update(averaged: list, current: list, num_averaged) -> None:
        d = ema_decay(kind, int(num_averaged), decay, power)
        for a, p in zip(averaged, current, strict=True):
            a.lerp_(p.detach(), 1.0 - d)

    return AveragedModel(model, multi_avg_fn=update)


def ema_due(config: DiffusionConfig, step: int) -> bool:
    """Whether the average is updated after gradient step ``step`` (0-indexed): from ``ema_start`` on, every
    ``ema_every`` steps (Diffusion-QL: ``step % 5 == 0`` and ``step >= 1000``)."""
    return config.ema is not None and step >= config.ema_start and step % config.ema_every == 0
