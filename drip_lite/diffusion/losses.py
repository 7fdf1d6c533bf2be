"""The losses of Alg. 1: L_DP on the standard pair of Eq. (14) (dp loss) or the prior-aligned pair of
Eq. (22) (new loss) (:func:`dp_loss`, lines 7-10), and the value term of Eq. (27) (dql) through the DDIM
chain (:func:`q_value_term`, lines 11-15).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F

from drip_lite import schedules as S
from drip_lite.diffusion.chain import ChainStep, ddim_chain
from drip_lite.diffusion.networks import Critic, DiffusionModel


def dp_loss(
    model: DiffusionModel,
    h: torch.Tensor,
    a0: torch.Tensor,
    mu_rl: torch.Tensor,
    k: torch.Tensor,
    eps: torch.Tensor,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """L_DP: mean || eps_target - eps_theta(a^(k), k, h) ||^2 (Alg. 1 lines 7-10).

    With the aligned table (DRIP) a^(k) = sqrt(abar_k) mu(k) + sqrt(1 - abar_k) eps (Eq. (16)
    (modified forward), mu(k) of Eq. (26) (mu final)) and eps_target = eps + sqrt(abar_k / (1 - abar_k))
    (mu(k) - a0) (Eq. (22) (new loss)); with the standard table a^(k) = sqrt(abar_k) a0 +
    sqrt(1 - abar_k) eps and eps_target = eps (Eq. (14) (dp loss)).

    ``mask`` (B,) of 1 / 0: the mean over the rows where it is 1 only (a marked dataset's successful
    episodes; 0 when the batch holds none); None: every row.
    """
    a_k, eps_target = S.prior_aligned_sample_torch(a0, mu_rl, k, model.train_table, eps)
    if mask is None:
        return F.mse_loss(model.eps(a_k, k, h), eps_target)
    per_row = (model.eps(a_k, k, h) - eps_target).pow(2).mean(-1)
    return (per_row * mask).sum() / mask.sum().clamp_min(1.0)


def q_value_term(
    model: DiffusionModel,
    critic: Critic,
    h_critic: torch.Tensor,
    h: torch.Tensor,
    a_start: torch.Tensor,
    steps: Sequence[ChainStep],
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """-lambda Q-tilde(o, a_hat0) / mean |Q-tilde| with a_hat0 from the deterministic DDIM chain from
    ``a_start`` over ``steps``, gradients through every step (Eq. (27) (dql), Alg. 1 lines 11-15).
    Q-tilde = min(Q_1, Q_2); the normalisation (detached) is Diffusion-QL's. ``h_critic`` = the critics'
    encoding of o (no gradient is needed there: only eps_theta and f_phi learn from this term). Returns
    (term, a_hat0)."""
    a0_hat = ddim_chain(lambda a, k: model.eps(a, k, h), a_start, steps, clip=model.config.clip_sample)
    critic.q.requires_grad_(False)  # the gradient flows into a_hat0 only, not into the critics' weights
    try:
        q1, q2 = critic.q(h_critic, a0_hat)
    finally:
        critic.q.requires_grad_(True)
    q = torch.min(q1, q2)
    return -lam * q.mean() / q.abs().mean().detach().clamp_min(1e-8), a0_hat
