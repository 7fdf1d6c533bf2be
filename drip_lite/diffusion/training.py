"""Training (Alg. 1) for every method: :func:`train` (the pair of Eq. (22) (new loss) or Eq. (14) (dp loss),
L_DP, and for offline RL the critics' TD step :func:`_critic_step` and the value term of Eq. (27) (dql)),
what it returns (:class:`TrainResult`), its helpers (k* of a run, Eq. (17) (k selection), Alg. 1 line 3;
the number of gradient steps; minibatches; the AdamW step, line 19), and :func:`untrained`, the same
initialisation without data (for the benchmarks). The ``bc_gauss`` baseline trains through the same loop
(its step is the likelihood of :func:`~drip_lite.diffusion.gaussian_bc.clipped_gaussian_nll`).

Options of issue 22, each a :class:`DiffusionConfig` field and off by default: the averaged actor
(``ema``: torch's ``AveragedModel``, :mod:`~drip_lite.diffusion.averaging`), the TD target from it
(``ema_td_target``), gradient-norm clipping (``max_grad_norm``), and datasets with failed episodes.

**Failed episodes** (a marked rollout file, ``TransitionData.success``). The paper trains every method on
the prior's successful rollouts only: "Rollouts that reach the target position within a prescribed time
step budget and remain collision-free are retained as successful demonstrations, and other trajectories
are discarded" (Sec. IV-A). It does not say what a critic would do with the others. Here the imitation
methods (DP, DP + RL init, DRIP (IL), prior init only, bc_gauss) refuse such a dataset (their loss would
imitate crashes); the critic methods (DQL, DQL + RL init, DRIP (RL)) accept it, and we chose: every pair
enters the critics' TD step (failures are what teaches Q that a collision costs), the actor's L_DP is the
mean over the batch's successful pairs only (:func:`~drip_lite.diffusion.dp_loss` with a mask), and the
value term of Eq. (27) (dql) is taken at every observation of the batch (improving the action at a state
the prior failed from is what the term is for). Batches are drawn uniformly over all pairs.
"""

from __future__ import annotations

import copy
import hashlib
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.optim.swa_utils import AveragedModel

from drip_lite.checkpoints import (
    generator_from_state,
    load_checkpoint,
    load_state_checked,
    read_resume,
    restore_resume_state,
    save_checkpoint,
)
from drip_lite.diffusion.averaging import averaged_actor, ema_due
from drip_lite.diffusion.chain import ChainStep, chain_start, ddim_chain, k_from_ratio, select_k_star_on_grid
from drip_lite.diffusion.checkpoint_io import save_diffusion_checkpoint
from drip_lite.diffusion.config import ACTION_DIM, PRIOR_STARTS, DiffusionConfig, alpha_bars_of, method_spec
from drip_lite.diffusion.data import TransitionData
from drip_lite.diffusion.gaussian_bc import GaussianBCModel, GaussianBCPolicy, clipped_gaussian_nll
from drip_lite.diffusion.inference import DiffusionPolicy
from drip_lite.diffusion.losses import dp_loss, q_value_term
from drip_lite.diffusion.networks import Critic, DiffusionModel, RLPrior
from drip_lite.nets import EncoderConfig, encoder_config_from_dict


@dataclass
class TrainResult:
    """What :func:`train` returns: the model, the prior it was trained with, the critics (offline RL), the
    per-step loss history and ``info`` (seed, steps, pairs, mean sigma_RL, device, seconds); :meth:`save`
    writes the checkpoint.

    ``model`` holds the weights that are evaluated (the checkpoint's): with ``config.ema`` and ``ema_eval``
    the averaged ones. ``other_weights``: the run's other weight set of the same network, by checkpoint
    entry name: ``raw_weights`` (the trained weights, when the average is evaluated) or ``ema_weights``
    (the average, when it only gave the TD target); empty without ``ema``."""

    model: DiffusionModel | GaussianBCModel
    prior: RLPrior | None
    critic: Critic | None
    history: dict[str, np.ndarray]
    info: dict[str, Any]
    other_weights: dict[str, DiffusionModel | GaussianBCModel] = field(default_factory=dict)

    @property
    def method(self) -> str:
        return self.model.method

    def policy(self, **kwargs) -> DiffusionPolicy | GaussianBCPolicy:
        """The evaluation policy (:class:`DiffusionPolicy`, or :class:`GaussianBCPolicy` for ``bc_gauss``;
        keyword arguments are its options). The critics are handed over for N-candidate selection."""
        if isinstance(self.model, GaussianBCModel):
            return GaussianBCPolicy(self.model, **kwargs)
        if self.critic is not None:
            kwargs.setdefault("critic", self.critic)
        return DiffusionPolicy(self.model, self.prior, **kwargs)

    def save(self, path: str | Path) -> None:
        """Write the checkpoint (kind = method name), atomically."""
        save_diffusion_checkpoint(
            path, self.model, self.prior, self.critic, self.history, self.info, self.other_weights
        )


def _load_sac(sac: str | Path | Mapping[str, Any] | None) -> Mapping[str, Any] | None:
    if sac is None or isinstance(sac, Mapping):
        return sac
    return load_checkpoint(sac, kinds=("sac",))


def _resolve_encoder_config(config: DiffusionConfig, sac: Mapping[str, Any] | None) -> EncoderConfig:
    sac_cfg = encoder_config_from_dict(dict(sac["encoder_config"])) if sac is not None else None
    if config.encoder is None:
        return sac_cfg or EncoderConfig()
    if sac_cfg is not None and config.encoder != sac_cfg:
        raise ValueError(
            f"config.encoder is {config.encoder}, but the SAC checkpoint's encoder is {sac_cfg}; every "
            "method uses the prior's encoder shape (leave config.encoder None)"
        )
    return config.encoder


def resolve_k_star(config: DiffusionConfig, sigma_rl: np.ndarray, alpha_bars: np.ndarray) -> int:
    """k* of a run: from ``config.k_ratio`` when set, else Eq. (17) (k selection) on the dataset's sigma_RL
    over the inference grid (Alg. 1 line 3)."""
    K = len(alpha_bars) - 1
    if config.k_ratio is not None:
        return k_from_ratio(config.k_ratio, K)
    return select_k_star_on_grid(sigma_rl, alpha_bars, config.schedule.inference_steps)


def n_train_steps(config: DiffusionConfig, n_data: int) -> int:
    """Gradient steps of a run: ``epochs`` passes of ceil(N / batch) steps, capped at ``max_steps``."""
    if config.epochs <= 0 or config.batch_size < 1:
        raise ValueError(
            f"epochs = {config.epochs!r}, batch_size = {config.batch_size!r}; expected both positive"
        )
    steps = max(1, math.ceil(config.epochs * math.ceil(n_data / config.batch_size)))
    if config.max_steps is not None:
        if config.max_steps < 1:
            raise ValueError(f"max_steps is {config.max_steps!r}; expected a positive integer or None")
        steps = min(steps, config.max_steps)
    return steps


class _Minibatches:
    """Minibatch indices forever: a fresh permutation each epoch, in consecutive slices. Its state (the
    generator's, the epoch's permutation and the position in it) is plain data, so a resume file can hold
    it and a resumed run draws the batches the uninterrupted one would have drawn."""

    def __init__(self, n: int, batch_size: int, rng: np.random.Generator) -> None:
        self.n, self.batch_size, self.rng = n, batch_size, rng
        self.perm: np.ndarray | None = None
        self.pos = 0

    def __next__(self) -> np.ndarray:
        if self.perm is None or self.pos >= self.n:
            self.perm, self.pos = self.rng.permutation(self.n), 0
        idx = self.perm[self.pos : self.pos + self.batch_size]
        self.pos += self.batch_size
        return idx

    def state(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state, "perm": self.perm, "pos": self.pos}

    def restore(self, state: Mapping[str, Any]) -> None:
        self.rng = generator_from_state(state["rng"])
        perm = state["perm"]
        if perm is not None and (len(perm) != self.n or not isinstance(perm, np.ndarray)):
            raise ValueError(f"the stored permutation has {len(perm)} entries; the dataset {self.n} pairs")
        self.perm, self.pos = perm, int(state["pos"])


def _adamw_step(opt: torch.optim.Optimizer, loss: torch.Tensor, params, max_norm: float | None) -> None:
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if max_norm is not None:
        nn.utils.clip_grad_norm_(params, max_norm)
    opt.step()


def train(
    method: str,
    data: TransitionData,
    config: DiffusionConfig | None = None,
    sac: str | Path | Mapping[str, Any] | None = None,
    seed: int = 0,
    device: str | torch.device = "cpu",
    progress: bool = True,
    *,
    snapshots: Sequence[int] = (),
    on_snapshot: Callable[[TrainResult], None] | None = None,
    resume_file: str | Path | None = None,
    resume_every_s: float = 300.0,
) -> TrainResult:
    """Alg. 1 for every method of :data:`METHODS` (IL and offline RL).

    Each step: sample (o, a^(0), mu_RL, sigma_RL) from ``data`` (line 5; the prior's moments are the dataset's
    stored ones, line 6), k ~ U{1..K}, eps ~ N(0, I); the pair (a^(k), eps_target) from the method's table
    (lines 7-8: Eq. (22) (new loss) for DRIP, Eq. (14) (dp loss) otherwise); L_DP (lines 9-10). Offline RL
    adds, first, a TD step of the twin critics towards r + gamma (1 - done) min Q_target(o', a') with a' from
    the current policy's chain at o', then the value term of Eq. (27) (dql) on a_hat0 from the deterministic
    DDIM chain (lines 11-15), truncated at k* from the prior for DRIP-RL.

    ``sac``: the SAC checkpoint (path or dict with ``encoder``, ``encoder_config``, ``actor``); needed by
    every method except ``dp`` and ``dql`` (encoder initialisation, the prior at inference).
    ``device``: "cpu", or "cuda" where a user has one. The same seed gives the same weights (on one device).

    ``method="bc_gauss"``: the Gaussian BC baseline on the same encoder (from SAC's) and data, each step the
    clipped-Gaussian likelihood of the batch's actions. A dataset with failed episodes (``data.success``) is
    refused by the imitation methods and used, marked, by the critic methods (module docstring).
    ``config.ema``: an averaged actor is kept (torch's ``AveragedModel``); see :class:`TrainResult`.

    ``snapshots``: gradient-step counts at which ``on_snapshot`` receives the run's :class:`TrainResult` so
    far (copies of the networks). No learning rate here depends on the run's length, so the snapshot at
    step s holds the weights a run of ``max_steps = s`` with the same seed ends with: one run gives every
    budget of a convergence sweep. ``resume_file``: a resume file written every ``resume_every_s`` seconds
    and at each snapshot, and read back when it exists at the start (a file of another run is refused),
    so an interrupted run continues where it stopped and draws what the uninterrupted one would have; it
    is deleted when the run completes. The file is written before the snapshot is handed over, and a run
    resumed at a snapshot's step hands that snapshot over again, so a callback that failed (a full disk,
    an evaluation that crashed) loses nothing.
    """
    from tqdm import tqdm

    t_start = time.perf_counter()
    spec = method_spec(method)
    config = config or DiffusionConfig()
    if config.prior_start not in PRIOR_STARTS:
        raise ValueError(f"prior_start is {config.prior_start!r}; expected one of {', '.join(PRIOR_STARTS)}")
    if not isinstance(data, TransitionData):
        raise TypeError(f"data is a {type(data).__name__}; expected a TransitionData (see its docstring)")
    if spec.offline_rl and not data.has_transitions:
        raise ValueError(
            f"method {method!r} is offline RL and needs reward, next_obs and done in the dataset"
        )
    if spec.imitation_only and data.failed_pairs:
        raise ValueError(
            f"method {method!r} imitates its dataset's actions, but {data.failed_pairs} of its {len(data)} "
            "pairs come from episodes that failed (success flag False); the imitation methods train on "
            "successful episodes only (Sec. IV-A): pass data.only_successes(), a file collected without "
            "keep_failures, or a critic method (dql, dql_rlinit, drip_rl)"
        )
    if config.ema_td_target and not spec.offline_rl:
        raise ValueError(f"ema_td_target: method {method!r} has no TD target (it is not a critic method)")
    sac_ck = _load_sac(sac)
    if sac_ck is None and (spec.rl_init or spec.prior_start):
        raise ValueError(
            f"method {method!r} needs the SAC checkpoint (encoder initialisation and the prior); got sac=None"
        )
    enc_cfg = _resolve_encoder_config(config, sac_ck)
    device = torch.device(device)
    prior = RLPrior.from_state(sac_ck).to(device) if sac_ck is not None else None
    alpha_bars = alpha_bars_of(config.schedule)
    k_star = resolve_k_star(config, data.sigma_rl, alpha_bars)

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    gen = torch.Generator(device=device).manual_seed(seed)
    if spec.head == "gaussian":
        model = GaussianBCModel(method, config, enc_cfg)
    else:
        model = DiffusionModel(method, config, enc_cfg, k_star)
    if spec.rl_init:
        load_state_checked(model.encoder, sac_ck["encoder"], f"SAC encoder for {method!r}")
    if config.encoder_lr == 0.0:  # frozen f_phi: AdamW at lr 0 leaves it as it is, so skip its backward pass
        model.encoder.requires_grad_(False)
    model.to(device).train()
    opt = torch.optim.AdamW(
        [
            {"params": model.head.parameters(), "lr": config.head_lr},
            {"params": model.encoder.parameters(), "lr": config.encoder_lr},
        ],
        weight_decay=config.weight_decay,
    )
    critic = critic_target = critic_opt = None
    steps_chain: list[ChainStep] = []
    if spec.offline_rl:
        critic = Critic(enc_cfg, config.critic_hidden).to(device)
        critic.encoder.load_state_dict(model.encoder.state_dict())  # same start as the actor's f_phi
        critic_target = copy.deepcopy(critic).requires_grad_(False)
        critic_opt = torch.optim.AdamW(
            critic.parameters(), lr=config.critic_lr, weight_decay=config.weight_decay
        )
        steps_chain = model.train_steps()
        if spec.prior_start and data.next_mu_rl is None and prior is None:
            raise ValueError(f"method {method!r}: the TD target needs the prior at o' (next_mu_rl or SAC)")
    ema = averaged_actor(model, config) if config.ema is not None else None

    n_steps = n_train_steps(config, len(data))
    snapshot_at = _snapshot_steps(snapshots, n_steps)
    keys = ("loss_nll",) if spec.head == "gaussian" else ("loss_dp", "loss_q", "loss_critic", "q_mean")
    hist = {k: np.full(n_steps, np.nan) for k in keys}
    batches = _Minibatches(len(data), config.batch_size, rng)
    run = _Run(model, opt, critic, critic_target, critic_opt, ema, batches, gen, hist)
    key = _run_key(method, config, seed, n_steps, data, sac_ck)
    first, seconds_before = 0, 0.0
    if resume_file is not None and Path(resume_file).exists():
        first, seconds_before = run.load(Path(resume_file), key)
    last_save = time.perf_counter()

    def result(steps: int) -> TrainResult:
        seconds = seconds_before + time.perf_counter() - t_start
        return _result(
            run,
            prior,
            {k: v[:steps] for k, v in hist.items()},
            steps,
            seed,
            data,
            k_star,
            spec,
            config,
            device,
            seconds,
        )

    if first in snapshot_at and on_snapshot is not None:  # resumed at a snapshot: deliver it (again)
        on_snapshot(result(first))
    bar = tqdm(
        range(first, n_steps),
        desc=f"train {method}",
        unit="step",
        disable=not progress,
        initial=first,
        total=n_steps,
    )
    for step in bar:
        b = data.batch(next(batches), device)
        losses = _train_step(
            model,
            opt,
            b,
            gen,
            config,
            alpha_bars,
            critic,
            critic_target,
            critic_opt,
            prior,
            steps_chain,
            ema=ema,
            step=step,
        )
        for name, value in losses.items():
            hist[name][step] = value
        if step % 20 == 0:
            bar.set_postfix({keys[0]: f"{hist[keys[0]][step]:.4f}"})
        done = step + 1
        now = time.perf_counter()
        due = done in snapshot_at or now - last_save >= resume_every_s
        if resume_file is not None and done < n_steps and due:  # first, so a failing callback loses nothing
            run.save(Path(resume_file), key, done, seconds_before + now - t_start)
            last_save = now
        if done in snapshot_at and on_snapshot is not None:
            on_snapshot(result(done))
    bar.close()
    out = result(n_steps)
    if resume_file is not None:
        Path(resume_file).unlink(missing_ok=True)  # the run is complete; what it made is in ``out``
    return out


def _snapshot_steps(snapshots: Sequence[int], n_steps: int) -> frozenset[int]:
    """The snapshot steps, checked: positive integers no larger than the run's ``n_steps``."""
    bad = [s for s in snapshots if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 1]
    if bad:
        raise ValueError(f"snapshots {bad} are not gradient-step counts; expected integers >= 1")
    late = [int(s) for s in snapshots if s > n_steps]
    if late:
        raise ValueError(f"snapshots {late} lie past the run's {n_steps} steps (raise epochs or max_steps)")
    return frozenset(int(s) for s in snapshots)


def _run_key(
    method: str,
    config: DiffusionConfig,
    seed: int,
    n_steps: int,
    data: TransitionData,
    sac: Mapping[str, Any] | None,
) -> dict[str, Any]:
    """What a resume file must match to continue a run: method, config, seed, length, and the data and
    prior by content (a digest of the actions and prior moments, and of the SAC actor's weights)."""
    digest = hashlib.sha256()
    for arr in (data.action, data.mu_rl, data.sigma_rl):
        digest.update(np.ascontiguousarray(arr).tobytes())
    prior = hashlib.sha256()
    if sac is not None:
        for name, t in sorted(sac["actor"].items()):
            prior.update(name.encode())
            prior.update(t.detach().cpu().numpy().tobytes())
    return {
        "method": method,
        "config": config.to_dict(),
        "seed": int(seed),
        "steps": int(n_steps),
        "data": f"{len(data)}:{digest.hexdigest()}",
        "sac_actor": prior.hexdigest() if sac is not None else None,
    }


class ResumeOfAnotherRun(ValueError):
    """A resume file written by another run (method, config, seed, length, data or prior) than the one
    asked for: refused, never restored (:meth:`_Run.load`)."""


@dataclass
class _Run:
    """The live state of one :func:`train` run: what a resume file holds and restores."""

    model: DiffusionModel | GaussianBCModel
    opt: torch.optim.Optimizer
    critic: Critic | None
    critic_target: Critic | None
    critic_opt: torch.optim.Optimizer | None
    ema: AveragedModel | None
    batches: _Minibatches
    gen: torch.Generator
    hist: dict[str, np.ndarray]

    def _parts(self) -> dict[str, Any]:
        return {
            name: part
            for name, part in (
                ("model", self.model),
                ("opt", self.opt),
                ("critic", self.critic),
                ("critic_target", self.critic_target),
                ("critic_opt", self.critic_opt),
                ("ema", self.ema),
            )
            if part is not None
        }

    def save(self, path: Path, key: dict[str, Any], steps: int, seconds: float) -> None:
        """Write the resume file (atomically): every network and optimiser, the EMA, the RNGs, the batch
        order and the loss history so far, as tensors, arrays and plain data."""
        state = {
            "steps": int(steps),
            "seconds": float(seconds),
            "parts": {name: part.state_dict() for name, part in self._parts().items()},
            "batches": self.batches.state(),
            "gen": self.gen.get_state(),
            "torch_rng": torch.get_rng_state(),
            "hist": {k: v[:steps].copy() for k, v in self.hist.items()},
        }
        save_checkpoint(path, "diffusion_resume", {"config": key, "state": state})

    def load(self, path: Path, key: dict[str, Any]) -> tuple[int, float]:
        """Restore from the resume file ``path``; returns (steps done, seconds spent). A file of another run
        (method, config, seed, length, data or prior) is refused; an unreadable one raises
        :class:`~drip_lite.checkpoints.UnreadableResume`."""
        ck = read_resume(path, "diffusion_resume")
        stored = ck["config"]
        if stored != key:
            differ = sorted(k for k in set(stored) | set(key) if stored.get(k) != key.get(k))
            raise ResumeOfAnotherRun(
                f"resume file {str(path)!r} belongs to another run (it differs in {', '.join(differ)}); "
                "delete it to start this one over"
            )
        out: list[tuple[int, float]] = []

        def restore() -> None:
            s = ck["state"]
            parts = self._parts()
            if set(s["parts"]) != set(parts):
                raise ValueError(f"the file holds {sorted(s['parts'])}; this run has {sorted(parts)}")
            for name, part in parts.items():
                part.load_state_dict(s["parts"][name])
            self.batches.restore(s["batches"])
            self.gen.set_state(s["gen"])
            torch.set_rng_state(s["torch_rng"])
            steps = int(s["steps"])
            if not 0 < steps <= key["steps"]:
                raise ValueError(f"the file says {steps} steps were done; the run has {key['steps']}")
            for k, v in s["hist"].items():
                self.hist[k][:steps] = v
            out.append((steps, float(s["seconds"])))

        restore_resume_state(path, restore)
        return out[0]


def _result(
    run: _Run,
    prior: RLPrior | None,
    hist: dict[str, np.ndarray],
    steps: int,
    seed: int,
    data: TransitionData,
    k_star: int,
    spec: Any,
    config: DiffusionConfig,
    device: torch.device,
    seconds: float,
) -> TrainResult:
    """The :class:`TrainResult` of ``run`` after ``steps`` steps: copies of the networks in eval mode (the
    run goes on training its own), the loss history so far and ``info``."""
    model = copy.deepcopy(run.model).eval()
    critic = copy.deepcopy(run.critic).eval() if run.critic is not None else None
    other: dict[str, DiffusionModel | GaussianBCModel] = {}
    if run.ema is not None:
        averaged = copy.deepcopy(run.ema.module).eval()
        if config.ema_eval:
            model, other = averaged, {"raw_weights": model}
        else:
            other = {"ema_weights": averaged}
    info = {
        "seed": int(seed),
        "steps": int(steps),
        "n_pairs": len(data),
        "sigma_rl_mean": float(data.sigma_rl.mean()),
        "k_star": int(k_star),
        "device": str(device),
        "seconds": round(seconds, 2),
    }
    if data.failed_pairs:  # a marked dataset: say so in the checkpoint
        info["failed_pairs"] = data.failed_pairs
    if run.ema is not None:
        info["ema_updates"] = int(run.ema.n_averaged)
    if spec.head == "gaussian":
        info.pop("k_star")
    return TrainResult(model, prior, critic, hist, info, other)


def _train_step(
    model: DiffusionModel,
    opt: torch.optim.Optimizer,
    b: dict[str, Any],
    gen: torch.Generator,
    config: DiffusionConfig,
    alpha_bars: np.ndarray,
    critic: Critic | None = None,
    critic_target: Critic | None = None,
    critic_opt: torch.optim.Optimizer | None = None,
    prior: RLPrior | None = None,
    steps_chain: Sequence[ChainStep] = (),
    *,
    ema: AveragedModel | None = None,
    step: int = 0,
) -> dict[str, float]:
    """One gradient step of Alg. 1 on the batch ``b`` (:meth:`TransitionData.batch`): for the offline-RL
    methods the critics' TD step first, then L_DP (lines 5-10) plus the value term (lines 11-15), one AdamW
    step (line 19), then the averaged actor's update when ``ema`` is given and step ``step`` is due
    (:func:`~drip_lite.diffusion.averaging.ema_due`). Returns the step's losses by name (the entries of
    ``TrainResult.history``). Everything :func:`train` does per step besides drawing the batch and logging;
    ``benchmarks/diffusion_train.py`` times it alone as the bare step. ``bc_gauss``: the clipped-Gaussian
    likelihood of the batch's actions, one AdamW step."""
    spec = method_spec(model.method)
    if spec.head == "gaussian":
        m, s = model(b["obs"])
        loss = clipped_gaussian_nll(m, s, b["action"])
        _adamw_step(opt, loss, model.parameters(), config.max_grad_norm)
        if ema is not None and ema_due(config, step):
            ema.update_parameters(model)
        return {"loss_nll": loss.item()}
    a0, mu, sigma = b["action"], b["mu_rl"], b["sigma_rl"]
    B, K, device = a0.shape[0], model.K, a0.device
    out: dict[str, float] = {}
    if spec.offline_rl:
        td_actor = ema.module if ema is not None and config.ema_td_target else model
        out["loss_critic"], out["q_mean"] = _critic_step(
            model, critic, critic_target, critic_opt, prior, b, steps_chain, gen, config, td_actor
        )
    h = model.encoder(b["obs"])
    k = torch.randint(1, K + 1, (B,), generator=gen, device=device)  # Alg. 1 line 5
    eps = torch.randn(B, ACTION_DIM, generator=gen, device=device)
    # lines 7-10; a marked dataset's failed pairs are left out of the imitation term (module docstring)
    loss = l_dp = dp_loss(model, h, a0, mu, k, eps, b.get("success"))
    if spec.offline_rl:
        z = torch.randn(B, ACTION_DIM, generator=gen, device=device)
        start = chain_start(z, spec.prior_start, mu, sigma, steps_chain[0].k, alpha_bars, config.prior_start)
        with torch.no_grad():
            h_critic = critic.encoder(b["obs"])
        l_q, _ = q_value_term(model, critic, h_critic, h, start, steps_chain, config.lam)  # lines 11-15
        loss = l_dp + l_q
        out["loss_q"] = l_q.item()
    _adamw_step(opt, loss, model.parameters(), config.max_grad_norm)  # line 19
    if ema is not None and ema_due(config, step):
        ema.update_parameters(model)
    out["loss_dp"] = l_dp.item()
    return out


def _critic_step(
    model: DiffusionModel,
    critic: Critic,
    critic_target: Critic,
    opt: torch.optim.Optimizer,
    prior: RLPrior | None,
    b: dict[str, Any],
    steps_chain: Sequence[ChainStep],
    gen: torch.Generator,
    config: DiffusionConfig,
    td_actor: DiffusionModel | None = None,
) -> tuple[float, float]:
    """One TD step of the twin critics with target networks (Diffusion-QL): y = r + gamma (1 - done)
    min(Q'_1, Q'_2)(o', a'), a' = the chain at o' of ``td_actor`` (no gradient): the current diffusion
    policy ``model`` by default, the averaged actor with ``ema_td_target`` (Diffusion-QL's ``ema_model``);
    then Polyak. Returns (TD loss, mean Q on the batch)."""
    spec = model.spec
    actor = model if td_actor is None else td_actor
    with torch.no_grad():
        o2 = b["next_obs"]
        h2 = actor.encoder(o2)
        mu2 = sigma2 = None
        if spec.prior_start:
            if "next_mu_rl" in b:
                mu2, sigma2 = b["next_mu_rl"], b["next_sigma_rl"]
            else:
                mu2, sigma2 = prior.moments(o2)
        z = torch.randn(h2.shape[0], ACTION_DIM, generator=gen, device=h2.device)
        start = chain_start(
            z, spec.prior_start, mu2, sigma2, steps_chain[0].k, model.alpha_bars, config.prior_start
        )
        a2 = ddim_chain(lambda a, k: actor.eps(a, k, h2), start, steps_chain, clip=config.clip_sample)
        q1t, q2t = critic_target(o2, a2)
        y = b["reward"] + config.gamma * (1.0 - b["done"]) * torch.min(q1t, q2t)
    q1, q2 = critic(b["obs"], b["action"])
    loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
    _adamw_step(opt, loss, critic.parameters(), config.max_grad_norm)
    with torch.no_grad():
        for p, pt in zip(critic.parameters(), critic_target.parameters(), strict=True):
            pt.lerp_(p, config.tau)
    return loss.item(), 0.5 * (q1 + q2).mean().item()


def untrained(
    method: str,
    sac: Mapping[str, Any] | None = None,
    config: DiffusionConfig | None = None,
    k_star: int | None = None,
    seed: int = 0,
) -> tuple[DiffusionModel, RLPrior | None]:
    """A freshly initialised (model, prior) of ``method`` without data (benchmarks time these; k* defaults to
    the Table I ratio 0.2)."""
    config = config or DiffusionConfig()
    torch.manual_seed(seed)
    enc_cfg = _resolve_encoder_config(config, sac)
    K = config.schedule.K
    model = DiffusionModel(method, config, enc_cfg, k_from_ratio(0.2, K) if k_star is None else k_star)
    if sac is not None and method_spec(method).rl_init:
        load_state_checked(model.encoder, sac["encoder"], "SAC encoder")
    prior = RLPrior.from_state(sac) if sac is not None else None
    return model.eval(), prior
