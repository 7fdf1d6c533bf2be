"""The paper's figures, drawn from drip_lite objects; every function returns a matplotlib ``Figure``
(made without pyplot, so a notebook shows it once and a script can save it with :func:`save_figure`).

Sections: the pictures of policies on scenes (the case-study and visualisation figures of Sec. V-B;
notebooks 04 and 05), and, later, the results figures.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from matplotlib.figure import Figure

from drip_lite.env import ParkingCore
from drip_lite.evaluate import Policy, action_feasibility, run_episodes
from drip_lite.files import atomic_write
from drip_lite.plots import FAILURE_COLOUR, draw_scene
from drip_lite.scenes import Scene
from drip_lite.vehicle import PAPER_SUV


def save_figure(fig: Figure, path: str | os.PathLike, dpi: int = 110) -> str:
    """Write ``fig`` to ``path`` (format from the suffix) via a uniquely named temporary file, then rename
    (:func:`drip_lite.files.atomic_write`: two writers never share a temporary name); returns the path.
    The folder is created when missing."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1]
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=dpi, bbox_inches="tight"), suffix=f".tmp{ext}")
    return path


# ============================================================================================
# Policies on scenes: the case-study figure (Fig. "case study") and the visualisation figure
# (Fig. "visualization") of Sec. V-B. Derived in notebooks/04_diffusion_policy_il.ipynb (case study)
# and notebooks/05_diffusion_q_learning.ipynb (trajectories).
# ============================================================================================
CASE_STUDY_PANELS: tuple[str, ...] = ("b-1", "b-2", "c-1", "c-2", "d-1", "d-2")
"""the action-space panels of the case-study figure, in drawing order (panel (a) is the scene)"""

VISUALISATION_SCENES: tuple[tuple[str, str], ...] = (
    ("bay", "normal"),
    ("bay", "medium"),
    ("parallel", "hard"),
    ("bay", "hard"),
)
"""(kind, level) of the visualisation figure's columns, as in the paper: a normal bay, a medium bay, a hard
parallel and a hard bay scene"""


def observation_at(scene: Scene, pose: np.ndarray, n: int = 1) -> dict[str, np.ndarray]:
    """The env's observation (bev, lidar, target) with the car at ``pose`` (x [m], y [m], theta [rad]) in
    ``scene``, repeated ``n`` times along the batch axis (to sample n actions of a policy there)."""
    if n < 1:
        raise ValueError(f"n is {n!r}; expected a positive number of copies")
    core = ParkingCore([scene], 1, analytic_expansion=False)
    core.reset(np.array([0]), np.array([0]))
    core.pose[0] = np.asarray(pose, dtype=np.float64)
    obs = core.observe()
    return {k: np.repeat(v, n, axis=0) for k, v in obs.items()}


@dataclass
class CaseStudyPanel:
    """One action-space panel: the actions drawn there and, for each, the remaining one-gear-change
    Reeds-Shepp length after executing it (clipped to the action box, as the env does)."""

    key: str
    """the paper's panel name: "b-1", "b-2", "c-1", "c-2", "d-1", "d-2" """
    label: str
    """what the actions are"""
    actions: np.ndarray
    """(N, 2) (step length, steering), normalised; noise panels may lie outside [-1, 1]^2"""
    remaining: np.ndarray
    """(N,) [m] of :func:`drip_lite.evaluate.action_feasibility`; inf = infeasible"""

    @property
    def infeasible_share(self) -> float:
        """Fraction of the panel's actions after which no free path with one gear change remains."""
        return float(np.mean(~np.isfinite(self.remaining)))


@dataclass
class CaseStudy:
    """The data of the case-study figure at one pose: :func:`case_study` makes it, :func:`draw_case_study`
    draws it."""

    scene: Scene
    pose: np.ndarray
    """(x [m], y [m], theta [rad]) of the rear axle"""
    panels: dict[str, CaseStudyPanel] = field(default_factory=dict)
    k_star: int | None = None
    """DRIP's start step (None when unknown)"""


def case_study(
    scene: Scene,
    pose: np.ndarray,
    dp_policy,
    drip_policy,
    n_actions: int = 400,
    seed: int = 0,
) -> CaseStudy:
    """The six action panels of the paper's Fig. "case study" at ``pose`` of ``scene``, ``n_actions`` each:

    - (b-1) actions uniform in [-1, 1]^2 (notebook 01's feasibility map; a reference);
    - (b-2) samples of the RL prior N(mu_RL, sigma_RL^2) (Eq. (15) (RL distribution)), clipped to the box,
      from ``drip_policy``'s embedded SAC prior (the one DRIP starts from);
    - (c-1) DP's start a^(K) ~ N(0, I) and (c-2) its denoised a^(0) (the full 25-step chain, Alg. 2 with
      k* = K);
    - (d-1) DRIP's start a^(k*) from the prior (Alg. 2 lines 1-2) and (d-2) its denoised a^(0) (the
      truncated chain, lines 3-6).

    ``dp_policy`` / ``drip_policy``: :class:`drip_lite.diffusion.DiffusionPolicy` objects (anything with
    ``sample(obs, rng) -> (start, a0)``; ``drip_policy`` also needs ``prior.moments``). Each panel's
    actions are scored by :func:`drip_lite.evaluate.action_feasibility` (the same seed gives the same
    numbers)."""
    # start-up time: torch (and nets) only for the panels of learned policies
    import torch

    from drip_lite.nets import obs_to_tensor

    if n_actions < 1:
        raise ValueError(f"n_actions is {n_actions!r}; expected a positive integer")
    if getattr(drip_policy, "prior", None) is None:
        raise ValueError("drip_policy has no RL prior (prior=None); the case study needs one for (b-2)")
    pose = np.asarray(pose, dtype=np.float64)
    obs = observation_at(scene, pose, n_actions)
    rng = np.random.default_rng(seed)
    with torch.no_grad():
        mu, sigma = drip_policy.prior.moments(obs_to_tensor(obs))
    mu, sigma = mu.cpu().numpy().astype(np.float64), sigma.cpu().numpy().astype(np.float64)
    uniform = rng.uniform(-1.0, 1.0, size=(n_actions, 2))
    tau = float(getattr(drip_policy, "sigma_scale", 1.0))  # a widened start (the width study): the same width
    prior = np.clip(mu + tau * sigma * rng.standard_normal((n_actions, 2)), -1.0, 1.0)
    dp_start, dp_a0 = dp_policy.sample(obs, rng)
    drip_start, drip_a0 = drip_policy.sample(obs, rng)
    k_star = getattr(drip_policy, "k_start", None)
    k_txt = f"k* = {k_star}" if k_star is not None else "k*"
    labels = {
        "b-1": ("uniform actions", uniform),
        "b-2": ("RL prior samples" if tau == 1.0 else f"RL prior samples, sigma x {tau:g}", prior),
        "c-1": ("DP noise a^(K) ~ N(0, I)", dp_start),
        "c-2": ("DP denoised a^(0)", dp_a0),
        "d-1": (f"DRIP prior start a^({k_txt})", drip_start),
        "d-2": ("DRIP denoised a^(0)", drip_a0),
    }
    case = CaseStudy(scene, pose, k_star=k_star)
    for key, (label, actions) in labels.items():
        remaining, _ = action_feasibility(scene, pose, actions)
        case.panels[key] = CaseStudyPanel(key, label, np.asarray(actions, dtype=np.float64), remaining)
    return case


def panel_title(panel: CaseStudyPanel) -> str:
    """ "(key) label: NN% infeasible", the share computed from the panel's remaining lengths."""
    return f"({panel.key}) {panel.label}: {panel.infeasible_share:.0%} infeasible"


def draw_case_study(case: CaseStudy, cmap: str = "summer") -> Figure:
    """The case-study figure of :func:`case_study`'s data: (a) the scene with the car at the pose, then the
    six action panels (x = steering a[1], y = step length a[0], as in notebook 01), each action coloured by
    the remaining one-gear-change Reeds-Shepp length after it (green short -> yellow long, one colour scale
    for all panels; red = infeasible), each titled with its share of infeasible actions. Noise panels
    show the unclipped draws with the action box outlined; their feasibility is that of the clipped
    action (what the env would execute)."""
    import matplotlib

    missing = [k for k in CASE_STUDY_PANELS if k not in case.panels]
    if missing:
        raise ValueError(f"case study lacks panels {missing}; expected {list(CASE_STUDY_PANELS)}")
    colours = matplotlib.colormaps[cmap]
    finite = np.concatenate([p.remaining[np.isfinite(p.remaining)] for p in case.panels.values()])
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    norm = matplotlib.colors.Normalize(lo, max(hi, lo + 1e-9))

    fig = Figure(figsize=(20, 10), layout="constrained")
    axes = fig.subplots(2, 4)
    draw_scene(case.scene, ax=axes[0, 0], show_start=False, title="(a) the scene and the pose")
    foot = PAPER_SUV.footprint(case.pose)
    axes[0, 0].fill(foot[:, 0], foot[:, 1], color="#1f77b4", alpha=0.6)
    slots = {"b-1": axes[0, 1], "b-2": axes[0, 2], "c-1": axes[1, 0], "c-2": axes[1, 1]}
    slots |= {"d-1": axes[1, 2], "d-2": axes[1, 3]}
    for key, ax in slots.items():
        p = case.panels[key]
        col = [colours(norm(r)) if np.isfinite(r) else FAILURE_COLOUR for r in p.remaining]
        ax.scatter(p.actions[:, 1], p.actions[:, 0], c=col, s=10)
        ax.plot([-1, 1, 1, -1, -1], [-1, -1, 1, 1, -1], color="black", lw=0.8)
        reach = max(1.05, float(np.abs(p.actions).max()) + 0.05)
        ax.set_xlim(-reach, reach)
        ax.set_ylim(-reach, reach)
        ax.set_aspect("equal")
        ax.set_xlabel("steering a[1] (left +)")
        ax.set_ylabel("step length a[0] (forward +)")
        ax.set_title(panel_title(p), fontsize=10)
    axes[0, 3].axis("off")
    bar = fig.colorbar(
        matplotlib.cm.ScalarMappable(norm=norm, cmap=colours), ax=axes[0, 3], fraction=0.5, shrink=0.8
    )
    bar.set_label("remaining RS length, one gear change [m] (red: none free)")
    x, y, th = case.pose
    fig.suptitle(
        f"case study: {case.scene.kind} / {case.scene.level}, pose ({x:.2f} m, {y:.2f} m, "
        f"{np.degrees(th):.0f} deg), {len(case.panels['b-1'].actions)} actions per panel"
    )
    return fig


def case_study_figure(
    scene: Scene, pose: np.ndarray, dp_policy, drip_policy, n_actions: int = 400, seed: int = 0
) -> Figure:
    """:func:`case_study` then :func:`draw_case_study` (the paper's Fig. "case study")."""
    return draw_case_study(case_study(scene, pose, dp_policy, drip_policy, n_actions, seed))


def visualisation_scenes(scenes: Sequence[Scene]) -> list[Scene]:
    """The visualisation figure's scenes by a fixed rule: the first scene of each (kind, level) of
    :data:`VISUALISATION_SCENES` in file order (notebook 03 uses the same rule)."""
    out = []
    for kind, level in VISUALISATION_SCENES:
        pick = next((s for s in scenes if s.kind == kind and s.level == level), None)
        if pick is None:
            raise ValueError(f"no {level} {kind} scene among the {len(scenes)} given; expected at least one")
        out.append(pick)
    return out


def visualisation_trials(
    policies: Mapping[str, Policy], scenes: Sequence[Scene], trials: int = 10, seed: int = 0
) -> dict[str, dict[str, np.ndarray]]:
    """``trials`` episodes of each policy on each scene (:func:`drip_lite.evaluate.run_episodes` with the
    trajectories kept; the same seed for every policy). Returns label -> per-episode results."""
    if not policies:
        raise ValueError("policies is empty; expected a mapping of row label -> policy")
    return {
        label: run_episodes(policy, scenes, trials=trials, seed=seed, keep_trajectories=True)
        for label, policy in policies.items()
    }


def draw_trajectories(scenes: Sequence[Scene], results: Mapping[str, Mapping[str, np.ndarray]]) -> Figure:
    """The visualisation figure: one row per policy (``results``' labels, in order), one column per scene,
    every trial's trajectory drawn by :func:`drip_lite.plots.draw_scene` (yellow parked, red not), titled
    with the number of trials that parked."""
    labels = list(results)
    fig = Figure(figsize=(5 * len(scenes), 4.2 * len(labels)))
    axes = np.atleast_2d(fig.subplots(len(labels), len(scenes), squeeze=False))
    for r, label in enumerate(labels):
        res = results[label]
        for c, scene in enumerate(scenes):
            sel = np.flatnonzero(np.asarray(res["scene"]) == c)
            ok = np.asarray(res["success"])[sel]
            draw_scene(
                scene,
                [res["trajectories"][e] for e in sel],
                [bool(s) for s in ok],
                ax=axes[r, c],
                title=f"{label}: {scene.level} {scene.kind}, {int(ok.sum())}/{len(sel)} parked",
            )
    return fig


def trajectories_figure(
    policies: Mapping[str, Policy], scenes: Sequence[Scene], trials: int = 10, seed: int = 0
) -> Figure:
    """:func:`visualisation_trials` then :func:`draw_trajectories` (the paper's Fig. "visualization": pass
    the scene set; the four scenes are picked by :func:`visualisation_scenes`)."""
    picks = visualisation_scenes(scenes)
    return draw_trajectories(picks, visualisation_trials(policies, picks, trials, seed))


METHOD_LABELS = {
    "dp": "DP (scratch)",
    "dp_rlinit": "DP + RL init, from noise",
    "prior_init_only": "DP + RL init, from the prior",
    "drip_il": "DRIP (IL)",
    "drip_rl": "DRIP (RL)",
    "bc_gauss": "Gaussian BC",
    "dql": "DQL",
    "dql_rlinit": "DQL + RL init",
}
"""legend names of the methods in the convergence figure"""


def draw_convergence(
    curves: Mapping[tuple[str, str], Mapping[str, np.ndarray]],
    prior: tuple[float, float, float] | None = None,
    title: str = "",
) -> Figure:
    """Validation success [%] against gradient steps (log axis), one line per (method, recipe) with its
    95 % CI as error bars (``drip_lite.convergence.curves``), the prior's success and CI as a band
    (``prior`` = (mean, lo, hi), fractions). Table I's budget (53,040 steps) is marked."""
    fig = Figure(figsize=(7.5, 4.2))
    ax = fig.subplots()
    if prior is not None:
        mean, lo, hi = prior
        ax.axhspan(100 * lo, 100 * hi, color="0.85", zorder=0, label="SAC prior (95 % CI)")
        ax.axhline(100 * mean, color="0.5", lw=1, zorder=1)
    for (method, recipe), c in curves.items():
        label = METHOD_LABELS.get(method, method) + ("" if recipe == "table1" else f" + {recipe}")
        seeds = int(c["seeds"].min()) if len(c["seeds"]) else 0
        label += f" ({seeds} seed{'s' if seeds != 1 else ''})"
        err = 100 * np.vstack([c["mean"] - c["lo"], c["hi"] - c["mean"]])
        ax.errorbar(c["step"], 100 * c["mean"], yerr=err, marker="o", ms=4, capsize=3, label=label,
                    ls="--" if recipe != "table1" else "-")  # fmt: skip
    ax.axvline(53_040, color="0.6", ls=":", lw=1)
    ax.annotate("Table I (60 epochs)", (53_040, 0.02), xycoords=("data", "axes fraction"), fontsize=8,
                rotation=90, ha="right", va="bottom", color="0.4")  # fmt: skip
    ax.set_xscale("log")
    ax.set_xlabel("gradient steps (batch 64)")
    ax.set_ylabel("validation success [%]")
    ax.set_title(title or "Convergence sweep (validation scenes)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    return fig
