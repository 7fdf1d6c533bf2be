"""The diffusion family of Sec. IV: DP, DQL and DRIP (paper Algs. 1 and 2), seven methods in one package.

Every method is one eps_theta(a^(k), k, h) head (:class:`EpsHead`) on h = f_phi(o) from the reused
encoder (:class:`~drip_lite.nets.ObservationEncoder`), trained by one function, :func:`train`, and used by
one policy, :class:`DiffusionPolicy`. What tells the methods apart is four switches (:data:`METHODS`):

===================  ===============================  ====================  ==============  ============
method               training pair (Alg. 1)           inference (Alg. 2)    Q term          encoder
===================  ===============================  ====================  ==============  ============
``dp``               Eq. (14) (dp loss)               25 steps from N(0,I)  no              from scratch
``dp_rlinit``        Eq. (14) (dp loss)               25 steps from N(0,I)  no              from SAC
``drip_il``          Eq. (22) (new loss) at k*        k* from the prior     no              from SAC
``prior_init_only``  Eq. (14) (dp loss)               k* from the prior     no              from SAC
``dql``              Eq. (14) (dp loss)               25 steps from N(0,I)  Eq. (27) (dql)  from scratch
``dql_rlinit``       Eq. (14) (dp loss)               25 steps from N(0,I)  Eq. (27) (dql)  from SAC
``drip_rl``          Eq. (22) (new loss) at k*        k* from the prior     Eq. (27) (dql)  from SAC
===================  ===============================  ====================  ==============  ============

``prior_init_only`` is DRIP without the alignment (the ablation row), so it shares DRIP's SAC encoder
and differs from ``drip_il`` in the training table only. Any checkpoint can also be *evaluated* from the
prior at any k*/K (``DiffusionPolicy(start_from_prior=True, k_ratio=...)``): a ``dql`` checkpoint started
that way is the ablation's "prior init only" row of the RL paradigm.

Choices where the paper is silent (each one is a field of :class:`DiffusionConfig`):

- **Timestep embedding.** k enters through a sinusoidal embedding followed by a small MLP (DDPM, and
  Diffusion-QL's ``SinusoidalPosEmb``): the noise level is a smooth but strongly non-linear function of k
  (abar_k drops from 1 to 2e-7 over K = 100, fastest at both ends), and multi-frequency sin/cos features of
  the integer k let a plain MLP tell neighbouring steps apart (k = 4 from k = 8, where the loss scale
  changes most) while sharing what it learns across steps; a learned table would train each of the 100
  rows on 1 % of the pairs, and a raw scalar k / K makes the MLP learn the non-linearity from scratch.
- **Loss scale.** L_DP is the mean over batch *and* action dimensions (``F.mse_loss``), as in Diffusion
  Policy and Diffusion-QL, whose lambda = 1 (Table I) is calibrated against that scale.
- **Q normalisation.** The actor's value term is ``-lambda * Q(o, a_hat0).mean() / mean|Q|`` with the
  denominator detached, Q = min of the twin critics (Eq. (27) (dql) allows the min); Diffusion-QL divides
  by the mean |Q| of the other critic, which keeps the term O(lambda) whatever the reward scale.
- **Critics** (offline RL): twin MLP critics (:class:`~drip_lite.nets.TwinCritic`) on their own copy of the
  encoder (initialised like the actor's: from SAC or fresh), trained by TD on the dataset with Polyak-
  averaged target networks (Diffusion-QL: lr 3e-4, tau = 0.005); the next action of the TD target comes
  from the *current* diffusion policy's chain on o' (no gradient), started like inference (N(0, I) for DQL,
  the prior at o' for DRIP-RL), gamma = 0.98 (Table I, "RL discount"). The critic step comes first, then
  the actor step (Diffusion-QL's order).
- **The Q term's chain.** a_hat0 comes from the deterministic DDIM chain (Eqs. (12) (ddim 1), (13)
  (ddim 2)) with gradients through every step: the full 25-step grid from N(0, I) for DQL, the truncated
  grid from the prior N(mu_RL, sigma_RL^2) (the dataset's stored moments) for DRIP-RL (Alg. 1 lines 11-15).
- **Clipping.** Every chain (inference, the Q term's chain and the TD target's) clips the predicted
  a_hat0 of Eq. (12) (ddim 1) to the action box [-1, 1]^2, for all methods alike (Diffusion Policy and
  diffusers' ``clip_sample``); ``clip_sample=False`` is the ablation's unclipped sampler. The action the
  policy returns is clipped to the box either way (the env clips it too, environment.md "Action").
- **Prior starts.** ``prior_start="paper"`` is Alg. 2 line 2, a^(k*) ~ N(mu_RL, sigma_RL^2);
  ``"marginal"`` is the aligned forward marginal N(sqrt(abar_k*) mu_RL, (1 - abar_k*) I) of notebook 02
  (:func:`drip_lite.schedules.aligned_start_moments`). The default is the paper's.
- **k*.** Eq. (17) (k selection) on the mean of the dataset's sigma_RL over the DDIM inference grid
  (ARCHITECTURE.md), unless ``k_ratio`` = k*/K is given. A ratio off the grid (0.1 x 100 = 10 with stride 4)
  starts the chain at exactly k* and continues on the grid below it: [10, 8, 4, 0] (3 network calls).
- **Where the prior lives at inference.** A diffusion checkpoint embeds the SAC encoder + actor state dicts
  it was trained with (``prior`` entry, ~200k weights), so it is self-contained and cannot silently pair
  with a retrained ``sac.pt``. The prior is N(mu_RL, sigma_RL^2) with the moments of the tanh-squashed SAC
  policy (:func:`drip_lite.nets.squashed_moments`, Gauss-Hermite moment matching).
- **Optimiser.** AdamW (Table I) with head lr 1e-4 and encoder lr 1e-5 (Table I) for every method, weight
  decay 1e-6 (Diffusion Policy's; Table I gives none).

Options of issue 22, each a :class:`DiffusionConfig` field, all off by default (and left out of the stored
config while off, :meth:`DiffusionConfig.to_dict`, so every shipped checkpoint and result stays current):

- **Averaged actor** (``ema``): torch's ``AveragedModel`` of f_phi + eps_theta, Diffusion Policy's power
  warm-up (``"power"``, 0.75, cap 0.9999; :func:`diffusion_policy_ema`) or a constant decay
  (``"constant"``), from ``ema_start`` every ``ema_every`` steps; the checkpoint evaluates the average
  (``ema_eval``, Diffusion Policy) or keeps it for the TD target only (``ema_td_target``, Diffusion-QL).
- **Diffusion-QL's recipe** (:func:`diffusion_ql_recipe`, from the authors' ``agents/ql_diffusion.py``): the
  averaged actor at 0.995 from step 1,000 every 5 steps giving the TD target's next actions, the raw actor
  evaluated, ``max_grad_norm`` 1.0 on the actor's and the critics' steps, and ``n_candidates`` = 50 at
  inference: N chains per observation, one drawn by a softmax over min(Q_1, Q_2)
  (:meth:`DiffusionPolicy.select_by_q`; for the critic methods, also on checkpoints trained without it).
- **Gaussian BC** (``bc_gauss``, :data:`BASELINE_METHODS`): the same encoder (from SAC's) and data with a
  clipped-Gaussian head trained by the censored likelihood of the actions (:mod:`.gaussian_bc`).
- **Failed episodes** (a marked rollout file, ``TransitionData.success``): refused by the imitation methods;
  the critic methods learn Q from every pair and L_DP from the successful ones (:mod:`.training`).

Derived in notebooks/02_prior_aligned_diffusion.ipynb (the schedules and the toy); notebooks 04 and 05 (to
come) walk through Algs. 1 and 2 with this package.

The package, one job per module; each imports only modules above it in this list (no cycles), and this
``__init__`` re-exports every name the single ``diffusion.py`` module had (``from drip_lite import diffusion
as D; D.train(...)``):

- :mod:`~drip_lite.diffusion.config`: the seven methods (:class:`MethodSpec`, :data:`METHODS`),
  :class:`DiffusionConfig` (Table I), the profiles (:func:`diffusion_config`), abar_k (:func:`alpha_bars_of`);
- :mod:`~drip_lite.diffusion.chain`: k* (Eq. (17) (k selection)), the inference grid and the torch DDIM chain
  (Eqs. (12) (ddim 1), (13) (ddim 2), Alg. 2);
- :mod:`~drip_lite.diffusion.networks`: :class:`EpsHead`, :class:`ConditionedEps`, :class:`DiffusionModel`,
  :class:`RLPrior` (Eq. (15) (RL distribution)), :class:`Critic`;
- :mod:`~drip_lite.diffusion.data`: :class:`TransitionData`, the dataset interface;
- :mod:`~drip_lite.diffusion.losses`: :func:`dp_loss` (Eqs. (14) (dp loss), (22) (new loss)) and
  :func:`q_value_term` (Eq. (27) (dql)), Alg. 1 lines 7-15;
- :mod:`~drip_lite.diffusion.averaging`: the averaged actor (torch's ``AveragedModel``, Diffusion Policy's
  power-law or a constant EMA decay; issue 22, off by default);
- :mod:`~drip_lite.diffusion.inference`: :class:`DiffusionPolicy` (Alg. 2; N-candidate selection by Q);
- :mod:`~drip_lite.diffusion.gaussian_bc`: the ``bc_gauss`` baseline (the encoder with a clipped-Gaussian
  head, trained by likelihood) and its policy;
- :mod:`~drip_lite.diffusion.checkpoint_io`: save / load a checkpoint, :func:`policy_from_checkpoint`;
- :mod:`~drip_lite.diffusion.training`: :func:`train` (Alg. 1, and ``bc_gauss``), :class:`TrainResult`,
  :func:`untrained`;
- :mod:`~drip_lite.diffusion.pipeline_io`: checkpoint file names, reuse, the dataset file.
"""

from drip_lite.diffusion.averaging import averaged_actor, ema_decay, ema_due
from drip_lite.diffusion.chain import (
    ChainStep,
    chain_start,
    chain_steps,
    ddim_chain,
    inference_grid,
    k_from_ratio,
    select_k_star_on_grid,
)
from drip_lite.diffusion.checkpoint_io import (
    compact_checkpoint_history,
    critic_from_checkpoint,
    load_diffusion_policy,
    model_from_checkpoint,
    policy_from_checkpoint,
    save_diffusion_checkpoint,
    stored_history,
)
from drip_lite.diffusion.config import (
    ACTION_DIM,
    BASELINE_METHODS,
    DIFFUSION_PROFILES,
    EMA_KINDS,
    LATER_OPTIONS,
    METHOD_NAMES,
    METHODS,
    PRIOR_STARTS,
    TRAIN_METHOD_NAMES,
    DiffusionConfig,
    MethodSpec,
    PriorStart,
    alpha_bars_of,
    diffusion_config,
    diffusion_policy_ema,
    diffusion_ql_recipe,
    method_spec,
)
from drip_lite.diffusion.data import OBS_KEYS, TransitionData
from drip_lite.diffusion.data import _check_array as _check_array
from drip_lite.diffusion.data import _check_obs as _check_obs
from drip_lite.diffusion.gaussian_bc import (
    GaussianBCHead,
    GaussianBCModel,
    GaussianBCPolicy,
    clipped_gaussian_nll,
)
from drip_lite.diffusion.inference import DiffusionPolicy
from drip_lite.diffusion.losses import dp_loss, q_value_term
from drip_lite.diffusion.networks import (
    ConditionedEps,
    Critic,
    DiffusionModel,
    EpsHead,
    RLPrior,
    SinusoidalEmbedding,
)
from drip_lite.diffusion.pipeline_io import checkpoint_is_current, checkpoint_name, load_transitions
from drip_lite.diffusion.training import (
    ResumeOfAnotherRun,
    TrainResult,
    n_train_steps,
    resolve_k_star,
    train,
    untrained,
)
from drip_lite.diffusion.training import _adamw_step as _adamw_step
from drip_lite.diffusion.training import _critic_step as _critic_step
from drip_lite.diffusion.training import _load_sac as _load_sac
from drip_lite.diffusion.training import _Minibatches as _Minibatches
from drip_lite.diffusion.training import _resolve_encoder_config as _resolve_encoder_config

# the private helpers above are re-exported too (tests and notebook 05 call D._critic_step)
__all__ = [
    "ACTION_DIM",
    "BASELINE_METHODS",
    "DIFFUSION_PROFILES",
    "EMA_KINDS",
    "LATER_OPTIONS",
    "METHODS",
    "METHOD_NAMES",
    "PRIOR_STARTS",
    "TRAIN_METHOD_NAMES",
    "DiffusionConfig",
    "MethodSpec",
    "PriorStart",
    "alpha_bars_of",
    "diffusion_config",
    "diffusion_policy_ema",
    "diffusion_ql_recipe",
    "method_spec",
    "averaged_actor",
    "ema_decay",
    "ema_due",
    "GaussianBCHead",
    "GaussianBCModel",
    "GaussianBCPolicy",
    "clipped_gaussian_nll",
    "compact_checkpoint_history",
    "critic_from_checkpoint",
    "ChainStep",
    "chain_start",
    "chain_steps",
    "ddim_chain",
    "inference_grid",
    "k_from_ratio",
    "select_k_star_on_grid",
    "ConditionedEps",
    "Critic",
    "DiffusionModel",
    "EpsHead",
    "RLPrior",
    "SinusoidalEmbedding",
    "OBS_KEYS",
    "TransitionData",
    "dp_loss",
    "q_value_term",
    "DiffusionPolicy",
    "load_diffusion_policy",
    "model_from_checkpoint",
    "policy_from_checkpoint",
    "save_diffusion_checkpoint",
    "stored_history",
    "TrainResult",
    "n_train_steps",
    "ResumeOfAnotherRun",
    "resolve_k_star",
    "train",
    "untrained",
    "checkpoint_is_current",
    "checkpoint_name",
    "load_transitions",
]
