"""A 2-D toy of DRIP's question: when the feasible actions form a narrow curved band and the RL prior is
a Gaussian that only roughly covers it, which diffusion set-up puts most samples inside the band?

Three ways to train and start a tiny noise-prediction MLP eps_theta(a^(k), k) (no observation):

- ``dp``              standard training (Eq. (14) (dp loss)), DDIM from N(0, I) at k = K (25 steps)
- ``prior_init_only`` the same model, DDIM started from the prior N(mu_RL, sigma_RL^2) at k*
- ``drip``            prior-aligned training (Eq. (22) (new loss)), DDIM started from the prior at k* (Alg. 2)
- ``drip_aligned_start`` the DRIP model started from the aligned marginal N(sqrt(abar_k*) mu_RL, 1 - abar_k*)

Every DDIM chain clips its predicted a0_hat to the action box [-1, 1]^2 by default
(``ToyConfig.clip_sample``, as Diffusion Policy / diffusers' ``clip_sample`` do), for all methods alike, so
that DP from noise is run at its best; ``clip_sample=False`` gives the unclipped sampler, whose first step
from k = K divides eps_theta's error by sqrt(abar_K) ~ 5e-4.

Used by notebooks/02_prior_aligned_diffusion.ipynb, section "A toy experiment".
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import inspect
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from drip_lite import schedules as S
from drip_lite.files import REPO_ROOT, atomic_write

METHODS: tuple[str, ...] = ("prior", "dp", "prior_init_only", "drip", "drip_aligned_start")
ACTION_BOX: tuple[float, float] = (-1.0, 1.0)
"""bounds of every action dimension; a0_hat is clipped to them when ``ToyConfig.clip_sample`` is on"""


@dataclass(frozen=True)
class CurvedBand:
    """The target action distribution: uniform on an annular sector (a curved band) in [-1, 1]^2.

    Like the feasible band of the paper's case-study figure (b-1): narrow across, long and bent along.
    """

    centre: tuple[float, float] = (0.9, -0.9)
    """centre of the circle the band bends around"""
    radius: float = 1.3
    """radius of the band's mid-line"""
    half_width: float = 0.05
    """half of the band's radial thickness"""
    angles: tuple[float, float] = (math.radians(100.0), math.radians(170.0))
    """angular extent [rad] of the band, measured at the centre from the +x axis"""

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n points uniform (by area) inside the band, shape (n, 2)."""
        phi = rng.uniform(*self.angles, size=n)
        r_in, r_out = self.radius - self.half_width, self.radius + self.half_width
        r = np.sqrt(rng.uniform(r_in**2, r_out**2, size=n))  # area-uniform radius
        return np.stack([self.centre[0] + r * np.cos(phi), self.centre[1] + r * np.sin(phi)], axis=-1)

    def contains(self, a: np.ndarray) -> np.ndarray:
        """Whether each action (..., 2) lies inside the band (radially and angularly)."""
        a = np.asarray(a, dtype=np.float64)
        d = a - np.asarray(self.centre)
        r = np.hypot(d[..., 0], d[..., 1])
        phi = np.arctan2(d[..., 1], d[..., 0])
        return (
            (np.abs(r - self.radius) <= self.half_width) & (phi >= self.angles[0]) & (phi <= self.angles[1])
        )


@dataclass(frozen=True)
class GaussianPrior:
    """The imperfect "RL prior" N(mu_RL, sigma_RL^2 I): centred off the band, wide across it."""

    mean: tuple[float, float] = (-0.12, 0.12)
    """mu_RL: near the band's middle but off its mid-line (towards the inside of the bend)"""
    std: float = 0.3
    """sigma_RL, isotropic; Eq. (17) (k selection) maps 0.3 to k* = 20 of K = 100 under cosine"""

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return np.asarray(self.mean) + self.std * rng.normal(size=(n, 2))


@dataclass
class ToyConfig:
    """Budgets of the toy experiment; profiles shrink ``budgets``, ``seeds`` and ``n_eval``."""

    K: int = 100
    """diffusion train steps (Table I)"""
    inference_steps: int = 25
    """DDIM inference steps (Table I)"""
    budgets: tuple[int, ...] = (100, 300, 1000, 3000, 8000)
    """training iterations at which every method is evaluated (one run per seed, snapshots taken)"""
    seeds: tuple[int, ...] = (0, 1, 2)
    """independent training seeds"""
    batch_size: int = 256
    """actions per gradient step"""
    lr: float = 1e-3
    """Adam learning rate"""
    hidden: int = 128
    """width of the MLP's hidden layers"""
    n_eval: int = 4000
    """samples drawn per method to measure the in-band fraction"""
    clip_sample: bool = True
    """clip a0_hat to ``ACTION_BOX`` in every DDIM step of every method (Diffusion Policy's sampler);
    False = the unclipped sampler of Eqs. (12) (ddim 1), (13) (ddim 2) as written"""
    band: CurvedBand = field(default_factory=CurvedBand)
    prior: GaussianPrior = field(default_factory=GaussianPrior)


def toy_config(profile: str) -> ToyConfig:
    """The toy's budgets per profile (``ci`` runs in under a minute on one core; ``quick`` = ``full``)."""
    if profile == "ci":
        return ToyConfig(budgets=(100, 1500), seeds=(0, 1), n_eval=2000)
    if profile in ("quick", "full"):
        # quick too: the toy is not part of the pipeline that quick reruns from scratch, and notebook 02
        # reads full's shipped result (data/results/toy/) in a second instead of training for minutes
        return ToyConfig()
    raise ValueError(f"profile is {profile!r}; expected ci, quick or full")


class EpsMLP(nn.Module):
    """eps_theta(a^(k), k): an MLP on the noisy action and a sinusoidal embedding of k / K."""

    def __init__(self, K: int, hidden: int = 128, emb_dim: int = 32):
        super().__init__()
        self.K = K
        freqs = torch.exp(torch.linspace(0.0, math.log(1000.0), emb_dim // 2))
        self.register_buffer("freqs", freqs)
        self.net = nn.Sequential(
            nn.Linear(2 + emb_dim, hidden),
            nn.SiLU(),
            nn.Linear(hidden, hidden),
            nn.SiLU(),
            nn.Linear(hidden, hidden),
            nn.SiLU(),
            nn.Linear(hidden, 2),
        )

    def forward(self, a_k: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        x = (k.to(a_k.dtype) / self.K)[:, None] * self.freqs[None, :]
        return self.net(torch.cat([a_k, torch.sin(x), torch.cos(x)], dim=-1))


def train_snapshots(
    cfg: ToyConfig, aligned: bool, seed: int, k_star: int, losses: list[float] | None = None
) -> dict[int, EpsMLP]:
    """Train one eps_theta and return a copy of it at every budget in ``cfg.budgets``.

    ``aligned`` picks DRIP's prior-aligned forward process (Alg. 1, Eq. (22) (new loss)) over standard
    diffusion (Eq. (14) (dp loss)); both use the same coefficient table code, and the same seed gives the
    same data, noise and initial weights to both. ``losses``, if given, receives the batch loss of
    every iteration (the two losses have different targets, so their values are not comparable).
    """
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    alpha_bars = S.cosine_alpha_bars(cfg.K)
    table = torch.as_tensor(
        S.forward_coefficients(alpha_bars, k_star if aligned else None), dtype=torch.float32
    )
    model = EpsMLP(cfg.K, cfg.hidden)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    mu_rl = torch.as_tensor(cfg.prior.mean, dtype=torch.float32).expand(cfg.batch_size, 2)
    snapshots: dict[int, EpsMLP] = {}
    budgets = sorted(set(cfg.budgets))
    for it in range(1, budgets[-1] + 1):
        a0 = torch.as_tensor(cfg.band.sample(cfg.batch_size, rng), dtype=torch.float32)  # Alg. 1 line 5
        k = torch.randint(1, cfg.K + 1, (cfg.batch_size,))
        eps = torch.randn_like(a0)
        a_k, eps_target = S.prior_aligned_sample_torch(a0, mu_rl, k, table, eps)  # lines 7-8
        loss = ((eps_target - model(a_k, k)) ** 2).sum(-1).mean()  # lines 9-10
        opt.zero_grad()
        loss.backward()
        opt.step()
        if losses is not None:
            losses.append(float(loss.detach()))
        if it in budgets:
            snapshots[it] = copy.deepcopy(model).eval()
    return snapshots


@torch.no_grad()
def denoise(
    model: EpsMLP,
    a_start: np.ndarray,
    timesteps: np.ndarray,
    alpha_bars: np.ndarray,
    clip: tuple[float, float] | None = None,
    return_chain: bool = False,
) -> np.ndarray | tuple[np.ndarray, list[np.ndarray]]:
    """DDIM (Eqs. (12) (ddim 1), (13) (ddim 2)) from a_start = a^(timesteps[0]) down to k = 0; ``clip`` bounds
    a0_hat in every step (None = off). With ``return_chain`` also the list of a^(k) along the grid."""

    def eps_model(a: torch.Tensor, k: int) -> torch.Tensor:
        return model(a, torch.full((a.shape[0],), k))

    start = torch.as_tensor(a_start, dtype=torch.float32)
    a, chain = S.ddim_sample(eps_model, start, timesteps, alpha_bars, clip=clip, return_chain=True)
    final = a.numpy().astype(np.float64)
    if return_chain:
        return final, [c.numpy().astype(np.float64) for c in chain]
    return final


def start_samples(method: str, cfg: ToyConfig, k_star: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """a^(k_start) for ``method``: N(0, I) for DP, the prior for prior-started methods (Alg. 2 line 2),
    or the aligned marginal N(sqrt(abar_k*) mu_RL, 1 - abar_k*) for ``drip_aligned_start``."""
    if method == "dp":
        return rng.normal(size=(n, 2))
    if method in ("prior", "prior_init_only", "drip"):
        return cfg.prior.sample(n, rng)
    if method == "drip_aligned_start":
        mean, std = S.aligned_start_moments(np.asarray(cfg.prior.mean), k_star, S.cosine_alpha_bars(cfg.K))
        return mean + std * rng.normal(size=(n, 2))
    raise ValueError(f"method is {method!r}; expected one of {', '.join(METHODS)}")


def sample_method(
    method: str,
    models: dict[str, EpsMLP],
    cfg: ToyConfig,
    k_star: int,
    n: int,
    rng: np.random.Generator,
    inference_steps: int | None = None,
    clip_sample: bool | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(start, final) samples of ``method``; ``models`` maps 'standard' / 'aligned' to eps_theta.

    ``inference_steps`` overrides ``cfg.inference_steps`` (the DDIM grid) at sampling time; k* stays
    the one the aligned model was trained with, so it must lie on the finer grid too.
    ``clip_sample`` overrides ``cfg.clip_sample`` (clip a0_hat to ``ACTION_BOX`` in every step).
    """
    alpha_bars = S.cosine_alpha_bars(cfg.K)
    steps = cfg.inference_steps if inference_steps is None else inference_steps
    clip = ACTION_BOX if (cfg.clip_sample if clip_sample is None else clip_sample) else None
    start = start_samples(method, cfg, k_star, n, rng)
    if method == "prior":
        return start, start
    if method == "dp":
        grid = S.ddim_timesteps(cfg.K, steps)
        return start, denoise(models["standard"], start, grid, alpha_bars, clip=clip)
    grid = S.ddim_timesteps(cfg.K, steps, start=k_star)
    model = models["standard"] if method == "prior_init_only" else models["aligned"]
    return start, denoise(model, start, grid, alpha_bars, clip=clip)


def toy_k_star(cfg: ToyConfig) -> int:
    """k* of Eq. (17) (k selection) for the toy prior, on the DDIM inference grid."""
    grid = S.ddim_timesteps(cfg.K, cfg.inference_steps)[:-1]
    return S.select_k_star(cfg.prior.std, S.cosine_alpha_bars(cfg.K), candidates=grid)


def run_toy_experiment(
    cfg: ToyConfig, progress: bool = True, k_star: int | None = None, compare_clip: bool = False
) -> dict:
    """In-band fraction of every method at every budget and seed.

    Returns ``{"k_star": int, "budgets": [...], "seeds": [...], "in_band": {method: array (seeds, budgets)},
    "samples": {method: (start, final)}, "models": {"standard": eps_theta, "aligned": eps_theta}}``
    where ``samples`` and ``models`` belong to the largest budget of the first seed, and ``"losses"``:
    ``{"standard": array (seeds, iterations), "aligned": ...}`` the training loss curves. The sampler clips
    a0_hat as ``cfg.clip_sample`` says. ``k_star`` overrides :func:`toy_k_star` (a k* sweep; it must lie
    on the DDIM grid). With ``compare_clip`` the same snapshots and the same start samples are also
    denoised with the clip switched the other way, in ``"in_band_other_clip"`` (same layout).
    """
    from tqdm import tqdm

    torch.set_num_threads(1)  # a 128-wide MLP trains faster on one thread than split across cores
    k_star = toy_k_star(cfg) if k_star is None else k_star
    S.ddim_timesteps(cfg.K, cfg.inference_steps, start=k_star)  # refuse a k* off the grid before training
    budgets = sorted(set(cfg.budgets))
    in_band = {m: np.zeros((len(cfg.seeds), len(budgets))) for m in METHODS}
    other = {m: np.zeros((len(cfg.seeds), len(budgets))) for m in METHODS}
    losses: dict[str, list[list[float]]] = {"standard": [], "aligned": []}
    samples: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    final_models: dict[str, EpsMLP] = {}
    for i, seed in enumerate(tqdm(cfg.seeds, desc="toy seeds", disable=not progress)):
        losses["standard"].append([])
        losses["aligned"].append([])
        standard = train_snapshots(
            cfg, aligned=False, seed=seed, k_star=k_star, losses=losses["standard"][-1]
        )
        aligned = train_snapshots(cfg, aligned=True, seed=seed, k_star=k_star, losses=losses["aligned"][-1])
        for j, b in enumerate(budgets):
            models = {"standard": standard[b], "aligned": aligned[b]}
            if i == 0 and b == budgets[-1]:
                final_models = models
            for m in METHODS:
                rng = np.random.default_rng([seed, b, METHODS.index(m)])
                start, final = sample_method(m, models, cfg, k_star, cfg.n_eval, rng)
                in_band[m][i, j] = cfg.band.contains(final).mean()
                if compare_clip:
                    rng = np.random.default_rng([seed, b, METHODS.index(m)])  # the same starts
                    _, alt = sample_method(
                        m, models, cfg, k_star, cfg.n_eval, rng, clip_sample=not cfg.clip_sample
                    )
                    other[m][i, j] = cfg.band.contains(alt).mean()
                if i == 0 and b == budgets[-1]:
                    samples[m] = (start, final)
    out = {
        "k_star": k_star,
        "budgets": budgets,
        "seeds": list(cfg.seeds),
        "clip_sample": cfg.clip_sample,
        "in_band": in_band,
        "samples": samples,
        "models": final_models,
        "losses": {kind: np.asarray(v) for kind, v in losses.items()},
    }
    if compare_clip:
        out["in_band_other_clip"] = other
    return out


SHIPPED_TOY_DIR = REPO_ROOT / "data" / "results" / "toy"
"""where notebook 02 keeps the results of full's toy config, read under full and quick"""
TOY_CACHE_FORMAT = 1
"""bumped when the layout of a cache file changes"""


def toy_cache_args(cfg: ToyConfig, k_star: int | None = None, compare_clip: bool = False) -> str:
    """The arguments of one toy run as text (stored in its cache file, so that the key can be re-derived)."""
    return repr((TOY_CACHE_FORMAT, dataclasses.asdict(cfg), k_star, compare_clip))


def _computing_code() -> list:
    # what computes a toy result (its key covers their source): not the profile table or the cache code
    return [
        CurvedBand,
        GaussianPrior,
        ToyConfig,
        EpsMLP,
        train_snapshots,
        denoise,
        start_samples,
        sample_method,
        toy_k_star,
        run_toy_experiment,
    ]


def toy_cache_key(args: str) -> str:
    """What a cached toy result depends on: its arguments (:func:`toy_cache_args`), the source of the code
    that computes it (the classes and functions of this module that train, sample and score, with
    ``METHODS`` and ``ACTION_BOX``) and all of ``schedules``. A change to any of them makes a cached file
    stale; editing ``toy_config`` or the cache code does not."""
    h = hashlib.sha256(args.encode())
    h.update(repr((METHODS, ACTION_BOX)).encode())
    for obj in _computing_code():
        h.update(inspect.getsource(obj).encode())
    h.update(Path(S.__file__).read_bytes())
    return h.hexdigest()


def _to_tensors(x):
    # numpy leaves become tensors so that the file loads with torch.load(weights_only=True)
    if isinstance(x, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(x))
    if isinstance(x, dict):
        return {k: _to_tensors(v) for k, v in x.items()}
    if isinstance(x, tuple):
        return tuple(_to_tensors(v) for v in x)
    return x


def _to_arrays(x):
    if isinstance(x, torch.Tensor):
        return x.numpy()
    if isinstance(x, dict):
        return {k: _to_arrays(v) for k, v in x.items()}
    if isinstance(x, tuple):
        return tuple(_to_arrays(v) for v in x)
    return x


def save_toy_result(path: str | os.PathLike, result: dict, args: str) -> None:
    """Write ``result`` of :func:`run_toy_experiment` with its arguments ``args`` (:func:`toy_cache_args`)
    and their key (models as state dicts)."""
    doc = {k: v for k, v in result.items() if k != "models"}
    doc = _to_tensors(doc)
    doc["models"] = {name: m.state_dict() for name, m in result["models"].items()}
    doc["model_shape"] = {
        name: {"K": m.K, "hidden": m.net[0].out_features, "emb_dim": int(m.freqs.numel()) * 2}
        for name, m in result["models"].items()
    }
    doc["args"], doc["key"] = args, toy_cache_key(args)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda tmp: torch.save(doc, tmp))


def load_toy_result(path: str | os.PathLike) -> tuple[dict, str, str]:
    """``(result, args, key)`` from a file written by :func:`save_toy_result`; ``key`` is the one stored
    when it was written (compare it with ``toy_cache_key(args)`` to see whether the source has changed)."""
    doc = torch.load(path, weights_only=True)
    key, args = doc.pop("key"), doc.pop("args")
    shapes = doc.pop("model_shape")
    states = doc.pop("models")
    result = _to_arrays(doc)
    result["models"] = {}
    for name, state in states.items():
        model = EpsMLP(**shapes[name])
        model.load_state_dict(state)
        result["models"][name] = model.eval()
    return result, args, key


def cached_toy_experiment(
    path: str | os.PathLike | None,
    cfg: ToyConfig,
    k_star: int | None = None,
    compare_clip: bool = False,
    progress: bool = True,
    rerun: bool = False,
) -> dict:
    """:func:`run_toy_experiment` through a cache file, as ``load_or_train`` does for checkpoints.

    A file at ``path`` whose key (:func:`toy_cache_key`: config, arguments, source) matches is read back;
    otherwise, or with ``rerun``, the experiment runs and the file is (over)written. ``path=None`` always
    runs and writes nothing (the ci profile, whose small config must not touch the shipped file).
    """
    args = toy_cache_args(cfg, k_star, compare_clip)
    key = toy_cache_key(args)
    if path is not None and not rerun and Path(path).exists():
        result, _, stored = load_toy_result(path)
        if stored == key:
            if progress:
                print(f"toy result read from {Path(path).name} (its key matches; rerun=True retrains)")
            return result
        if progress:
            print(f"{Path(path).name} is stale (config or source changed): running the toy again")
    result = run_toy_experiment(cfg, progress=progress, k_star=k_star, compare_clip=compare_clip)
    if path is not None:
        save_toy_result(path, result, args)
    return result
