"""Inference (Alg. 2) as an evaluation policy: :class:`DiffusionPolicy` (h = f_phi(o), the start at K from
N(0, I) or at k* from the RL prior, the deterministic DDIM chain of Eqs. (12) (ddim 1), (13) (ddim 2), the
action clipped to the box).
"""

from __future__ import annotations

import numpy as np
import torch

from drip_lite.diffusion.chain import chain_start, chain_steps, ddim_chain, inference_grid, k_from_ratio
from drip_lite.diffusion.config import ACTION_DIM, PRIOR_STARTS, PriorStart
from drip_lite.diffusion.networks import ConditionedEps, DiffusionModel, RLPrior
from drip_lite.nets import obs_to_tensor
from drip_lite.policy import BasePolicy


class DiffusionPolicy(BasePolicy):
    """Alg. 2 behind the evaluation harness's :class:`~drip_lite.evaluate.Policy` protocol.

    ``act(obs, rng)``: h = f_phi(o); the start a^(k_start) from standard normal draws of the harness's numpy
    ``rng`` (so the same seed gives the same actions): N(0, I) at k = K for DP / DQL, the prior at k* for
    DRIP and prior init only (Alg. 2 lines 1-2); the deterministic DDIM chain (lines 3-6) with a_hat0 clipped
    to [-1, 1]^2 (``clip``); the final action, clipped to the box.

    Options (None = the checkpoint's setting): ``k_ratio`` (k*/K, overrides the trained k*; needs a prior
    start), ``prior_start`` ("paper" | "marginal"), ``clip`` (bool), ``start_from_prior`` (override the
    method's start: True on a DP / DQL model is the "prior init only" ablation at any k*/K).
    """

    def __init__(
        self,
        model: DiffusionModel,
        prior: RLPrior | None = None,
        k_ratio: float | None = None,
        prior_start: PriorStart | None = None,
        clip: bool | None = None,
        start_from_prior: bool | None = None,
        device: str | torch.device = "cpu",
    ):
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.prior = prior.to(self.device) if prior is not None else None
        self.method = model.method
        self.start_from_prior = model.spec.prior_start if start_from_prior is None else bool(start_from_prior)
        self.prior_start = model.config.prior_start if prior_start is None else prior_start
        if self.prior_start not in PRIOR_STARTS:
            raise ValueError(
                f"prior_start is {self.prior_start!r}; expected one of {', '.join(PRIOR_STARTS)}"
            )
        self.clip = model.config.clip_sample if clip is None else bool(clip)
        if self.start_from_prior and self.prior is None:
            raise ValueError(f"{self.method!r} starts from the RL prior but no prior (SAC weights) was given")
        if not self.start_from_prior and k_ratio not in (None, 1.0):
            raise ValueError(
                f"k_ratio = {k_ratio!r} < 1 starts the chain at k* < K, which needs a prior start; "
                f"{self.method!r} starts from N(0, I) at K (pass start_from_prior=True for the "
                "prior-init-only ablation)"
            )
        if self.start_from_prior:
            self.k_start = model.k_star if k_ratio is None else k_from_ratio(k_ratio, model.K)
        else:
            self.k_start = model.K
        self.timesteps = inference_grid(
            model.K, model.config.schedule.inference_steps, self.k_start if self.start_from_prior else None
        )
        self.steps = chain_steps(self.timesteps, model.alpha_bars)
        self.name = self.method if k_ratio is None else f"{self.method}@{k_ratio:g}"
        self.eps = ConditionedEps(model.head, self.timesteps[:-1])

    @property
    def n_network_evals(self) -> int:
        """Calls of eps_theta per planning step (the chain's length; Alg. 2 lines 3-6)."""
        return len(self.steps)

    @property
    def n_encoder_evals(self) -> int:
        """Encoder passes per planning step: f_phi, plus the SAC prior's encoder for a prior start."""
        return 1 + int(self.start_from_prior)

    @torch.inference_mode()
    def sample(
        self, obs: dict[str, np.ndarray], rng: np.random.Generator, return_chain: bool = False
    ) -> tuple[np.ndarray, np.ndarray] | tuple[np.ndarray, list[np.ndarray]]:
        """(a^(k_start), a^(0)) for the batched observation ``obs``, or (start, chain) with the whole chain
        (first = start, last = final action before the box clip) for the denoising pictures."""
        o = obs_to_tensor(obs, self.device)
        n = o["target"].shape[0]
        z = torch.as_tensor(rng.standard_normal((n, ACTION_DIM)), dtype=torch.float32, device=self.device)
        mu = sigma = None
        if self.start_from_prior:
            mu, sigma = self.prior.moments(o)
        start = chain_start(
            z, self.start_from_prior, mu, sigma, self.k_start, self.model.alpha_bars, self.prior_start
        )
        base = self.eps.bind(self.model.encoder(o))
        final, chain = ddim_chain(
            lambda a, k: self.eps(a, k, base), start, self.steps, self.clip, return_chain=True
        )
        if return_chain:
            return start.cpu().numpy().astype(np.float64), [c.cpu().numpy().astype(np.float64) for c in chain]
        return start.cpu().numpy().astype(np.float64), final.cpu().numpy().astype(np.float64)

    def act(self, obs: dict[str, np.ndarray], rng: np.random.Generator) -> np.ndarray:
        """(N, 2) actions in [-1, 1]^2 (Alg. 2 line 7)."""
        return np.clip(self.sample(obs, rng)[1], -1.0, 1.0)
