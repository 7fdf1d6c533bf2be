"""The "Gaussian BC" baseline row (issue 22): the diffusion methods' encoder f_phi with a Gaussian head in
place of eps_theta, trained on the same data by the likelihood of the dataset's actions.

The head outputs the mean m(h) and log-std log s(h) of x ~ N(m, s^2) per action dimension, and the action
is x clipped to the box [-1, 1]^2 (:class:`GaussianBCModel`). Clipped rather than tanh-squashed, because
that is how the data were made: the prior's rollouts execute clip(mu_RL + sigma_RL z) (Sec. IV-A,
:func:`drip_lite.rollouts.collect_rollouts`), so a share of the stored actions sits exactly on the box's
edge, where a tanh density is zero (atanh(+-1) is infinite). The likelihood of a clipped draw is the
censored (Tobit) one (:func:`clipped_gaussian_nll`): the density N(a; m, s^2) inside the box, the mass
P(x >= 1) = Phi((m - 1) / s) at a = 1 and P(x <= -1) = Phi((-1 - m) / s) at a = -1. Evaluation draws
x ~ N(m, s^2) from the harness's generator and clips it (:class:`GaussianBCPolicy`, ``mode="sample"``,
like the prior's own rollouts), or plays the clipped mean (``mode="mean"``).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from drip_lite.diffusion.config import ACTION_DIM, DiffusionConfig, method_spec
from drip_lite.nets import EncoderConfig, ObservationEncoder, obs_to_tensor
from drip_lite.policy import BasePolicy

LOG_STD_RANGE = (-5.0, 2.0)
"""bounds of log s (SAC's actor uses the same range); s in [0.0067, 7.4] in the normalised space"""
EDGE = 1e-6
"""an action within this of +-1 is a clipped draw (stored as float32, so clipped ones are exactly +-1)"""


class GaussianBCHead(nn.Module):
    """h -> (m, log s), each (B, 2): an MLP (Mish) of the eps_theta head's width and depth."""

    def __init__(self, latent_dim: int, hidden: int = 256, layers: int = 3):
        super().__init__()
        mods: list[nn.Module] = []
        for i in range(layers):
            mods += [nn.Linear(latent_dim if i == 0 else hidden, hidden), nn.Mish()]
        mods.append(nn.Linear(hidden, 2 * ACTION_DIM))
        self.net = nn.Sequential(*mods)

    def forward(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        m, log_s = self.net(h).chunk(2, dim=-1)
        return m, log_s.clamp(*LOG_STD_RANGE)


class GaussianBCModel(nn.Module):
    """f_phi + the Gaussian head of the ``bc_gauss`` row; ``k_star`` / ``K`` are absent (no chain)."""

    def __init__(self, method: str, config: DiffusionConfig, encoder_config: EncoderConfig):
        super().__init__()
        self.method = method
        self.spec = method_spec(method)
        if self.spec.head != "gaussian":
            raise ValueError(f"method {method!r} has a {self.spec.head} head; expected a Gaussian one")
        self.config = config
        self.encoder = ObservationEncoder(encoder_config)
        self.head = GaussianBCHead(encoder_config.latent_dim, config.hidden, config.head_layers)

    @property
    def encoder_config(self) -> EncoderConfig:
        return self.encoder.config

    def forward(self, obs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """(m, s) of N(m, s^2) at the observations ``obs``."""
        m, log_s = self.head(self.encoder(obs))
        return m, log_s.exp()


def clipped_gaussian_nll(m: torch.Tensor, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """Mean over the batch of -log p(a) under a = clip(x, -1, 1), x ~ N(m, s^2) per dimension, summed over
    the dimensions (module docstring): 0.5 ((a - m) / s)^2 + log s + 0.5 log 2 pi inside the box,
    -log Phi((m - 1) / s) at a = 1, -log Phi((-1 - m) / s) at a = -1 (``torch.special.log_ndtr``)."""
    inside = 0.5 * ((a - m) / s) ** 2 + torch.log(s) + 0.5 * math.log(2.0 * math.pi)
    upper = -torch.special.log_ndtr((m - 1.0) / s)
    lower = -torch.special.log_ndtr((-1.0 - m) / s)
    nll = torch.where(a >= 1.0 - EDGE, upper, torch.where(a <= -1.0 + EDGE, lower, inside))
    return nll.sum(-1).mean()


class GaussianBCPolicy(BasePolicy):
    """The ``bc_gauss`` row behind the harness's policy protocol: x ~ N(m(o), s(o)^2) from the harness's
    ``rng`` (``mode="sample"``) or x = m(o) (``"mean"``), clipped to [-1, 1]^2."""

    MODES = ("sample", "mean")

    def __init__(self, model: GaussianBCModel, mode: str = "sample", device: str | torch.device = "cpu"):
        if mode not in self.MODES:
            raise ValueError(f"mode is {mode!r}; expected one of {', '.join(self.MODES)}")
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.mode = mode
        self.method = model.method
        self.name = model.method if mode == "sample" else f"{model.method}@mean"

    @torch.inference_mode()
    def act(self, obs: dict[str, np.ndarray], rng: np.random.Generator) -> np.ndarray:
        """(N, 2) actions in [-1, 1]^2."""
        m, s = self.model(obs_to_tensor(obs, self.device))
        m, s = m.cpu().numpy().astype(np.float64), s.cpu().numpy().astype(np.float64)
        x = m if self.mode == "mean" else m + s * rng.standard_normal(m.shape)
        return np.clip(x, -1.0, 1.0)
