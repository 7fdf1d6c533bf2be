"""Inference (Alg. 2) as an evaluation policy: :class:`DiffusionPolicy` (h = f_phi(o), the start at K from
N(0, I) or at k* from the RL prior, the deterministic DDIM chain of Eqs. (12) (ddim 1), (13) (ddim 2), the
action clipped to the box).
"""

from __future__ import annotations

import numpy as np
import torch

from drip_lite.diffusion.chain import chain_start, chain_steps, ddim_chain, inference_grid, k_from_ratio
from drip_lite.diffusion.config import ACTION_DIM, PRIOR_STARTS, PriorStart
from drip_lite.diffusion.networks import ConditionedEps, Critic, DiffusionModel, RLPrior
from drip_lite.nets import obs_to_tensor
from drip_lite.policy import BasePolicy, checked_sigma_scale


class DiffusionPolicy(BasePolicy):
    """Alg. 2 behind the evaluation harness's :class:`~drip_lite.evaluate.Policy` protocol.

    ``act(obs, rng)``: h = f_phi(o); the start a^(k_start) from standard normal draws of the harness's numpy
    ``rng`` (so the same seed gives the same actions): N(0, I) at k = K for DP / DQL, the prior at k* for
    DRIP and prior init only (Alg. 2 lines 1-2); the deterministic DDIM chain (lines 3-6) with a_hat0 clipped
    to [-1, 1]^2 (``clip``); the final action, clipped to the box.

    Options (None = the checkpoint's setting): ``k_ratio`` (k*/K, overrides the trained k*; needs a prior
    start), ``prior_start`` ("paper" | "marginal"), ``clip`` (bool), ``start_from_prior`` (override the
    method's start: True on a DP / DQL model is the "prior init only" ablation at any k*/K),
    ``n_candidates`` (N >= 2: N chains per observation, one kept by a softmax over Q; needs ``critic``, so
    the critic methods only; :meth:`select_by_q`), ``sigma_scale`` (tau > 0: the prior start's sigma_RL
    scaled by tau, a prior too wide or too narrow by that factor; issue 22's width study, which passes the
    k* Eq. (17) picks for tau sigma_RL as ``k_ratio``; needs a prior start).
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
        critic: Critic | None = None,
        n_candidates: int | None = None,
        sigma_scale: float = 1.0,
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
        sigma_scale = checked_sigma_scale(sigma_scale)
        if sigma_scale != 1.0 and not self.start_from_prior:
            raise ValueError(
                f"sigma_scale = {sigma_scale!r} widens the prior start; {self.method!r} starts from N(0, I) "
                "(pass start_from_prior=True)"
            )
        if sigma_scale != 1.0 and self.prior_start != "paper":
            raise ValueError(
                f"sigma_scale widens N(mu_RL, sigma_RL^2), the paper's start; the {self.prior_start!r} start "
                "does not read sigma_RL"
            )
        self.sigma_scale = sigma_scale
        if self.start_from_prior:
            self.k_start = model.k_star if k_ratio is None else k_from_ratio(k_ratio, model.K)
        else:
            self.k_start = model.K
        self.timesteps = inference_grid(
            model.K, model.config.schedule.inference_steps, self.k_start if self.start_from_prior else None
        )
        self.steps = chain_steps(self.timesteps, model.alpha_bars)
        self.name = self.method if k_ratio is None else f"{self.method}@{k_ratio:g}"
        self.name += "" if self.sigma_scale == 1.0 else f"x{self.sigma_scale:g}sigma"
        self.eps = ConditionedEps(model.head, self.timesteps[:-1])
        n_cand = model.config.n_candidates if n_candidates is None else n_candidates
        n_cand = 1 if n_cand is None else n_cand
        if isinstance(n_cand, bool) or not isinstance(n_cand, (int, np.integer)) or n_cand < 1:
            raise ValueError(f"n_candidates is {n_cand!r}; expected an integer >= 1 (1 = one chain)")
        self.n_candidates = int(n_cand)
        self.critic = None
        if self.n_candidates > 1:
            if critic is None:
                raise ValueError(
                    f"n_candidates = {self.n_candidates} picks actions by Q, which needs the critics; "
                    f"{self.method!r} has none (the critic methods are dql, dql_rlinit and drip_rl)"
                )
            self.critic = critic.to(self.device).eval()
            self.name += f"+q{self.n_candidates}"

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
        (first = start, last = final action before the box clip) for the denoising pictures. With
        ``n_candidates`` > 1: (the chosen candidate's start, the chosen action), :meth:`select_by_q`."""
        o = obs_to_tensor(obs, self.device)
        if self.n_candidates > 1:
            if return_chain:
                raise ValueError("return_chain shows one chain; it is not offered with n_candidates > 1")
            return self.select_by_q(o, rng)
        n = o["target"].shape[0]
        z = torch.as_tensor(rng.standard_normal((n, ACTION_DIM)), dtype=torch.float32, device=self.device)
        mu = sigma = None
        if self.start_from_prior:
            mu, sigma = self.prior.moments(o)
            sigma = sigma * self.sigma_scale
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

    def select_by_q(
        self, o: dict[str, torch.Tensor], rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """N-candidate selection (Diffusion-QL's ``sample_action``): N = ``n_candidates`` chains per
        observation, each final action clipped to the box, then one index per observation drawn from
        softmax_j(Q-tilde(o, a_j)) with Q-tilde = min(Q_1, Q_2) (the authors draw by ``torch.multinomial``
        over the softmax of their target critics' min; the checkpoint keeps the critics, not their Polyak
        targets, so these are the critics). All draws (starts, then one uniform per observation for the
        pick) come from the harness's ``rng``. Returns (the chosen chains' starts, the chosen actions)."""
        n, N = o["target"].shape[0], self.n_candidates
        z = torch.as_tensor(rng.standard_normal((n * N, ACTION_DIM)), dtype=torch.float32, device=self.device)
        mu = sigma = None
        if self.start_from_prior:
            mu, sigma = (x.repeat_interleave(N, dim=0) for x in self.prior.moments(o))
            sigma = sigma * self.sigma_scale
        start = chain_start(
            z, self.start_from_prior, mu, sigma, self.k_start, self.model.alpha_bars, self.prior_start
        )
        base = self.eps.bind(self.model.encoder(o)).repeat_interleave(N, dim=0)
        final = ddim_chain(lambda a, k: self.eps(a, k, base), start, self.steps, self.clip).clamp(-1.0, 1.0)
        q1, q2 = self.critic.q(self.critic.encoder(o).repeat_interleave(N, dim=0), final)
        probs = torch.softmax(torch.min(q1, q2).reshape(n, N).double(), dim=1).cpu().numpy()
        u = rng.random((n, 1))
        pick = np.minimum((probs.cumsum(axis=1) < u).sum(axis=1), N - 1)
        rows = np.arange(n) * N + pick
        return (
            start[rows].cpu().numpy().astype(np.float64),
            final[rows].cpu().numpy().astype(np.float64),
        )
