"""The networks: eps_theta(a^(k), k, h) (:class:`EpsHead`, its sinusoidal time embedding and the inference
fast path :class:`ConditionedEps`), the model of one method (:class:`DiffusionModel`: f_phi + eps_theta +
the training table of Eq. (16) (modified forward) / Eq. (8) (diffusion forward)), the frozen SAC prior
N(mu_RL, sigma_RL^2) of Eq. (15) (RL distribution) (:class:`RLPrior`) and the twin critics of Eq. (27) (dql)
(:class:`Critic`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from drip_lite import schedules as S
from drip_lite.checkpoints import load_state_checked
from drip_lite.diffusion.chain import ChainStep, chain_steps, inference_grid
from drip_lite.diffusion.config import ACTION_DIM, DiffusionConfig, alpha_bars_of, method_spec
from drip_lite.nets import (
    EncoderConfig,
    GaussianActorHead,
    ObservationEncoder,
    TwinCritic,
    encoder_config_dict,
    encoder_config_from_dict,
    squashed_moments,
)


class SinusoidalEmbedding(nn.Module):
    """[sin(k w_i), cos(k w_i)] with w_i = 10000^(-i / (dim/2 - 1)) (Transformer / DDPM positional code) of
    the integer step k."""

    def __init__(self, dim: int):
        super().__init__()
        if dim < 4 or dim % 2:
            raise ValueError(f"time embedding dim is {dim!r}; expected an even integer >= 4")
        half = dim // 2
        self.register_buffer("freqs", torch.exp(-math.log(10000.0) * torch.arange(half) / (half - 1)))

    def forward(self, k: torch.Tensor) -> torch.Tensor:
        x = k.to(self.freqs.dtype)[:, None] * self.freqs[None, :]
        return torch.cat([torch.sin(x), torch.cos(x)], dim=-1)


class EpsHead(nn.Module):
    """eps_theta(a^(k), k, h): an MLP (Mish) over [a^(k), MLP(sinusoidal(k)), h] (Diffusion-QL's head with the
    observation replaced by h = f_phi(o), Sec. IV-A)."""

    def __init__(
        self,
        latent_dim: int,
        action_dim: int = ACTION_DIM,
        hidden: int = 256,
        layers: int = 3,
        t_dim: int = 32,
    ):
        super().__init__()
        self.time = nn.Sequential(
            SinusoidalEmbedding(t_dim), nn.Linear(t_dim, 2 * t_dim), nn.Mish(), nn.Linear(2 * t_dim, t_dim)
        )
        mods: list[nn.Module] = []
        for i in range(layers):
            mods += [nn.Linear(action_dim + t_dim + latent_dim if i == 0 else hidden, hidden), nn.Mish()]
        mods.append(nn.Linear(hidden, action_dim))
        self.net = nn.Sequential(*mods)

    def embed(self, k: torch.Tensor) -> torch.Tensor:
        """The time features of steps ``k`` (B,) (cacheable at inference: they depend on k only)."""
        return self.time(k)

    def forward(self, a_k: torch.Tensor, t_emb: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([a_k, t_emb.expand(a_k.shape[0], -1), h], dim=-1))


class ConditionedEps:
    """eps_theta for inference chains, the same function as :meth:`EpsHead.forward` (a test compares them)
    with the work that does not change along a chain done once: the first layer's input is [a^(k), t_k, h],
    so its h term W_h h + b is computed once per observation (:meth:`bind`) and its k term W_t t_k once per
    grid step (here), and each step runs plain ``F.linear`` / ``F.mish`` calls (half the time of the module
    call at batch 1 on a CPU). Inference only: the weights are read when this object is made."""

    def __init__(self, head: EpsHead, ks: Sequence[int]):
        first = head.net[0]
        t_dim = head.time[-1].out_features
        self.w_a = first.weight[:, :ACTION_DIM].detach()
        self.w_h = first.weight[:, ACTION_DIM + t_dim :].detach()
        self.b = first.bias.detach()
        self.layers = [(m.weight.detach(), m.bias.detach()) for m in head.net[2::2]]
        with torch.inference_mode():
            kt = torch.as_tensor(np.asarray(ks), dtype=torch.long, device=first.weight.device)
            t_terms = F.linear(head.embed(kt), first.weight[:, ACTION_DIM : ACTION_DIM + t_dim])
        self.t_terms = {int(k): t_terms[i : i + 1].clone() for i, k in enumerate(ks)}

    def bind(self, h: torch.Tensor) -> torch.Tensor:
        """W_h h + b: the first layer's observation term for a batch of latents h (B, latent)."""
        return F.linear(h, self.w_h, self.b)

    def __call__(self, a_k: torch.Tensor, k: int, base: torch.Tensor) -> torch.Tensor:
        """eps_theta(a^(k), k, h) with ``base`` = :meth:`bind` (h); ``k`` one of the grid's steps."""
        x = F.mish(F.linear(a_k, self.w_a) + base + self.t_terms[k])
        for w, b in self.layers[:-1]:
            x = F.mish(F.linear(x, w, b))
        return F.linear(x, *self.layers[-1])


class DiffusionModel(nn.Module):
    """f_phi + eps_theta of one method, with its schedule, k* and the training table of Alg. 1.

    ``train_table`` is :func:`drip_lite.schedules.forward_coefficients` with k* for the aligned methods
    (Eq. (16) (modified forward), Eq. (22) (new loss)) and without it for the standard ones (Eq. (8)
    (diffusion forward), Eq. (14) (dp loss)); :func:`dp_loss` reads it.
    """

    def __init__(self, method: str, config: DiffusionConfig, encoder_config: EncoderConfig, k_star: int):
        super().__init__()
        self.method = method
        self.spec = method_spec(method)
        self.config = config
        self.alpha_bars = alpha_bars_of(config.schedule)
        self.K = len(self.alpha_bars) - 1
        if isinstance(k_star, bool) or not isinstance(k_star, (int, np.integer)) or not 1 <= k_star <= self.K:
            raise ValueError(f"k* is {k_star!r}; expected an integer step in 1..K = 1..{self.K}")
        self.k_star = int(k_star)
        self.encoder = ObservationEncoder(encoder_config)
        self.head = EpsHead(
            encoder_config.latent_dim,
            ACTION_DIM,
            config.hidden,
            config.head_layers,
            config.time_embedding_dim,
        )
        table = S.forward_coefficients(self.alpha_bars, self.k_star if self.spec.aligned else None)
        self.register_buffer("train_table", torch.as_tensor(table, dtype=torch.float32), persistent=False)

    @property
    def encoder_config(self) -> EncoderConfig:
        return self.encoder.config

    def eps(self, a_k: torch.Tensor, k: torch.Tensor | int, h: torch.Tensor) -> torch.Tensor:
        """eps_theta(a^(k), k, h) for a batch; ``k`` a LongTensor (B,) or one int for the whole batch."""
        if isinstance(k, int):
            k = torch.full((1,), k, dtype=torch.long, device=a_k.device)
        return self.head(a_k, self.head.embed(k), h)

    def train_steps(self, from_prior: bool | None = None, k_start: int | None = None) -> list[ChainStep]:
        """The DDIM steps of a chain: truncated at k* (or ``k_start``) when it starts from the prior, else
        the full grid from K (Alg. 2; Alg. 1 lines 11-15 use the same chain)."""
        from_prior = self.spec.prior_start if from_prior is None else from_prior
        start = (self.k_star if k_start is None else k_start) if from_prior else None
        grid = inference_grid(self.K, self.config.schedule.inference_steps, start)
        return chain_steps(grid, self.alpha_bars)


class RLPrior(nn.Module):
    """The frozen SAC prior: o -> (mu_RL, sigma_RL) of N(mu_RL, sigma_RL^2) in the normalised action space
    (Eq. (15) (RL distribution)), the moments of the tanh-squashed Gaussian
    (:func:`drip_lite.nets.squashed_moments`)."""

    def __init__(self, encoder_config: EncoderConfig, hidden: int = 256):
        super().__init__()
        self.encoder = ObservationEncoder(encoder_config)
        self.actor = GaussianActorHead(encoder_config.latent_dim, ACTION_DIM, hidden)
        self.requires_grad_(False)
        self.eval()

    @classmethod
    def from_state(cls, state: Mapping[str, Any], what: str = "SAC prior") -> RLPrior:
        """From a SAC checkpoint dict (or the ``prior`` entry of a diffusion checkpoint): ``encoder_config``
        (dict), ``encoder`` and ``actor`` state dicts."""
        missing = [k for k in ("encoder_config", "encoder", "actor") if k not in state]
        if missing:
            raise ValueError(f"{what}: entries {missing} missing; expected encoder_config, encoder and actor")
        cfg = encoder_config_from_dict(dict(state["encoder_config"]))
        hidden = int(state["actor"]["net.0.weight"].shape[0])
        prior = cls(cfg, hidden)
        load_state_checked(prior.encoder, state["encoder"], f"{what} encoder")
        load_state_checked(prior.actor, state["actor"], f"{what} actor")
        return prior

    def state(self) -> dict[str, Any]:
        """What a diffusion checkpoint embeds (``prior`` entry)."""
        return {
            "encoder_config": encoder_config_dict(self.encoder.config),
            "encoder": self.encoder.state_dict(),
            "actor": self.actor.state_dict(),
        }

    @torch.no_grad()
    def moments(self, obs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """(mu_RL, sigma_RL), each (B, 2), at observations ``obs`` (Alg. 2 line 1)."""
        m, log_s = self.actor(self.encoder(obs))
        return squashed_moments(m, log_s)


class Critic(nn.Module):
    """Q_1, Q_2 (Eq. (27) (dql)'s Q-tilde = their min) on their own encoder: Q(o, a) = TwinCritic(f(o), a)."""

    def __init__(self, encoder_config: EncoderConfig, hidden: int = 256):
        super().__init__()
        self.encoder = ObservationEncoder(encoder_config)
        self.q = TwinCritic(encoder_config.latent_dim, ACTION_DIM, hidden)

    def forward(self, obs: dict[str, torch.Tensor], a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.q(self.encoder(obs), a)
