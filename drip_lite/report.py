"""The reproduced tables and results figures, from the result documents of the pipeline (``results/*.json``).

Statistics (how seeds and scenes combine):

- A method's success at a level is the mean over its training seeds of the mean over scenes of each scene's
  success fraction over its trials.
- Its 95% CI is a two-level percentile bootstrap: training seeds are resampled with replacement, and so
  are scenes (the same scene draw for every seed); trials of one scene and runs of one seed are not
  independent, so seeds and scenes are the units. With three seeds the seed level is coarse; it widens
  the interval where seeds disagree, which a scenes-only bootstrap would hide.
- A comparison A vs B is the same bootstrap of the *difference*, paired by scene (both methods see the
  same scenes) with the seeds of A and of B resampled independently. "A > B" only when the interval
  excludes 0; otherwise the table says "no difference".

Paper numbers (Tables II, III and "ablation") are quoted from ``shared/paper/drip.tex`` for the side-by-side.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drip_lite.config import BUDGET_SWEEP_METHODS
from drip_lite.files import REPO_ROOT, atomic_write, atomic_write_text
from drip_lite.scenes import load_scenes

LEVELS = ("normal", "medium", "hard")
ALL_LEVELS = (*LEVELS, "overall")

PAPER_TABLE2 = {  # success [%], Table II (hard, medium, normal, avg) -> stored by our level names
    "HA*": (82.5, 74.3, 6.0, 57.1),
    "PPO": (83.8, 81.6, 28.8, 67.1),
    "SAC": (92.9, 85.5, 43.2, 75.5),
    "DP": (92.7, 85.2, 48.3, 76.8),
    "DP + RL init": (91.4, 88.5, 46.6, 77.4),
    "DRIP (IL)": (96.2, 88.9, 59.1, 82.4),
    "DQL": (91.0, 86.4, 45.0, 75.9),
    "DQL + RL init": (94.4, 89.0, 51.0, 79.7),
    "DRIP (RL)": (96.8, 92.0, 65.9, 85.9),
}
"""(normal, medium, hard, avg) success [%] of the paper's Table II"""

PAPER_ABLATION = {  # (paradigm, method, k*/K): (normal, medium, hard, avg)
    ("IL", "DP", 1.0): (92.7, 85.2, 48.3, 76.8),
    ("IL", "Prior init. only", 0.2): (91.8, 85.8, 46.0, 76.1),
    ("IL", "DRIP", 0.1): (92.8, 86.6, 52.1, 78.5),
    ("IL", "DRIP", 0.2): (96.2, 88.9, 59.1, 82.4),
    ("IL", "DRIP", 0.4): (88.8, 83.4, 46.8, 74.5),
    ("RL", "DQL", 1.0): (91.0, 86.4, 45.0, 75.9),
    ("RL", "Prior init. only", 0.2): (90.5, 83.1, 37.4, 72.1),
    ("RL", "DRIP", 0.1): (96.1, 91.2, 61.3, 84.0),
    ("RL", "DRIP", 0.2): (96.8, 92.0, 65.9, 85.9),
    ("RL", "DRIP", 0.4): (94.6, 91.7, 54.1, 81.8),
}

PAPER_TABLE3 = {  # level: {metric: (RL avg, RL avg-best, DRIP avg, DRIP avg-best)}
    "normal": {
        "path_length": (18.68, 15.34, 16.68, 15.35),
        "steps": (20.45, 15.38, 17.91, 15.58),
        "gear_shifts": (7.03, 3.50, 5.17, 3.69),
    },
    "medium": {
        "path_length": (22.55, 17.98, 19.52, 17.71),
        "steps": (24.90, 18.45, 21.44, 18.29),
        "gear_shifts": (8.52, 3.53, 5.59, 3.65),
    },
    "hard": {
        "path_length": (30.68, 20.90, 25.56, 18.99),
        "steps": (40.29, 30.22, 33.39, 26.02),
        "gear_shifts": (22.82, 12.64, 17.00, 10.51),
    },
    "overall": {
        "path_length": (23.77, 18.06, 20.44, 17.40),
        "steps": (28.02, 20.94, 23.84, 19.72),
        "gear_shifts": (12.18, 6.12, 8.73, 5.62),
    },
}


# --------------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------------
def _matrix(docs: Sequence[Mapping[str, Any]], level: str) -> np.ndarray:
    """(seeds, scenes) success fractions of ``docs`` (one per training seed) at ``level``."""
    if not docs:
        raise ValueError("no result documents to pool")
    levels = np.asarray(docs[0]["levels"])
    for d in docs:
        if list(d["levels"]) != list(levels):
            raise ValueError(
                f"result {d.get('method')!r} was run on other scenes than {docs[0].get('method')!r}"
            )
    sel = np.ones(len(levels), bool) if level == "overall" else levels == level
    return np.asarray([np.asarray(d["per_scene"], dtype=np.float64)[sel] for d in docs])


def pooled_success(
    docs: Sequence[Mapping[str, Any]], level: str = "overall", n_boot: int = 2000, seed: int = 0
) -> tuple[float, float, float]:
    """(mean, lo, hi): success at ``level`` pooled over training seeds, with the two-level bootstrap CI
    (module docstring)."""
    m = _matrix(docs, level)
    if m.shape[1] == 0:
        return (float("nan"),) * 3
    rng = np.random.default_rng(seed)
    si = rng.integers(0, m.shape[0], size=(n_boot, m.shape[0]))
    ci = rng.integers(0, m.shape[1], size=(n_boot, m.shape[1]))
    boots = np.array([m[s][:, c].mean() for s, c in zip(si, ci, strict=True)])
    return float(m.mean()), float(np.quantile(boots, 0.025)), float(np.quantile(boots, 0.975))


def paired_difference(
    docs_a: Sequence[Mapping[str, Any]],
    docs_b: Sequence[Mapping[str, Any]],
    level: str = "overall",
    n_boot: int = 2000,
    seed: int = 0,
) -> tuple[float, float, float]:
    """(mean, lo, hi) of success(A) - success(B) at ``level``: scenes resampled jointly (paired), each
    method's seeds independently (module docstring)."""
    a, b = _matrix(docs_a, level), _matrix(docs_b, level)
    if a.shape[1] != b.shape[1]:
        raise ValueError("the two methods were evaluated on different scene sets")
    rng = np.random.default_rng(seed)
    n = a.shape[1]
    out = np.empty(n_boot)
    for i in range(n_boot):
        c = rng.integers(0, n, n)
        sa = rng.integers(0, a.shape[0], a.shape[0])
        sb = rng.integers(0, b.shape[0], b.shape[0])
        out[i] = a[sa][:, c].mean() - b[sb][:, c].mean()
    return float(a.mean() - b.mean()), float(np.quantile(out, 0.025)), float(np.quantile(out, 0.975))


def verdict(diff: tuple[float, float, float]) -> str:
    """ ">" / "<" when the CI of the difference excludes 0, else "no difference"."""
    _, lo, hi = diff
    if lo > 0:
        return ">"
    if hi < 0:
        return "<"
    return "no difference"


def pooled_metric(docs: Sequence[Mapping[str, Any]], level: str, metric: str, kind: str) -> float:
    """Table III entry (``kind`` "avg" | "avg_best") averaged over seeds."""
    vals = []
    for d in docs:
        src = d if level == "overall" else d.get("by_level", {}).get(level)
        if src is not None and metric in src:
            vals.append(src[metric][kind])
    vals = [v for v in vals if v == v]  # nan: nothing succeeded at this level in that run
    return float(np.mean(vals)) if vals else float("nan")


# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------
def _pct(x: float) -> str:
    return "–" if x != x else f"{100 * x:.1f}"


def _cell(docs: Sequence[Mapping[str, Any]], level: str) -> str:
    m, lo, hi = pooled_success(docs, level)
    return f"{_pct(m)} [{_pct(lo)}, {_pct(hi)}]"


def success_row(label: str, docs: Sequence[Mapping[str, Any]], paper: str | None = None) -> str:
    cells = " | ".join(_cell(docs, lvl) for lvl in ALL_LEVELS)
    ref = PAPER_TABLE2.get(paper or label)
    ref_s = " / ".join(f"{x:.1f}" for x in ref) if ref else "–"
    return f"| {label} | {len(docs)} | {cells} | {ref_s} |"


SUCCESS_HEADER = (
    "| method | seeds | normal | medium | hard | overall | paper (normal / medium / hard / avg) |\n"
    "|---|---|---|---|---|---|---|"
)


def table2(groups: Mapping[str, Sequence[Mapping[str, Any]]], pending: Sequence[str] = ()) -> str:
    """Table II in markdown: one row per method (label -> its seeds' documents), CIs per level."""
    rows = [SUCCESS_HEADER]
    for label, docs in groups.items():
        rows.append(success_row(label, docs) if docs else f"| {label} | – | pending | | | | – |")
    rows += [f"| {label} | – | pending | | | | – |" for label in pending]
    return "\n".join(rows)


HOPE_STYLE_CELLS: tuple[tuple[str, str, str], ...] = (
    ("bay", "normal", "normal bay"),
    ("bay", "medium", "complex bay"),
    ("parallel", "normal", "normal parallel"),
    ("parallel", "medium", "complex parallel"),
    ("parallel", "hard", "extreme parallel"),
)
"""the held-out hope-style test's cells in HOPE's names (scenes.HOPE_CELLS; our normal / medium / hard are
HOPE's Normal / Complex / Extrem)"""


def cell_documents(
    docs: Sequence[Mapping[str, Any]], kinds: Sequence[str], kind: str, level: str
) -> list[dict[str, Any]]:
    """``docs`` restricted to the scenes of one (kind, level) cell, ``kinds`` the scene file's kinds in
    order: documents :func:`pooled_success` pools at ``level`` (a result document stores each scene's
    level, not its kind)."""
    out = []
    for d in docs:
        if len(d["levels"]) != len(kinds):
            raise ValueError(
                f"result {d.get('method')!r} has {len(d['levels'])} scenes; "
                f"the kinds given are for {len(kinds)}"
            )
        idx = [
            i for i, (k, lvl) in enumerate(zip(kinds, d["levels"], strict=True)) if k == kind and lvl == level
        ]
        out.append(
            {
                "method": d.get("method"),
                "levels": [level] * len(idx),
                "per_scene": [d["per_scene"][i] for i in idx],
            }
        )
    return out


def hope_style_table(groups: Mapping[str, Sequence[Mapping[str, Any]]], kinds: Sequence[str]) -> str:
    """The held-out hope-style test (scenes by HOPE's generation rules, never trained on): one row per
    method (label -> its seeds' documents), success with the two-level CI per HOPE cell and overall;
    ``kinds`` are the scene file's kinds in order."""
    head = "| method | seeds | " + " | ".join(c[2] for c in HOPE_STYLE_CELLS) + " | overall |"
    rows = [head, "|---" * (len(HOPE_STYLE_CELLS) + 3) + "|"]
    for label, docs in groups.items():
        if not docs:
            rows.append(f"| {label} | – | pending |" + " |" * len(HOPE_STYLE_CELLS))
            continue
        cells = [_cell(cell_documents(docs, kinds, k, lvl), lvl) for k, lvl, _ in HOPE_STYLE_CELLS]
        rows.append(f"| {label} | {len(docs)} | " + " | ".join([*cells, _cell(docs, "overall")]) + " |")
    return "\n".join(rows)


def table3(rl: Sequence[Mapping[str, Any]], drip: Mapping[str, Sequence[Mapping[str, Any]]]) -> str:
    """Table III: path length [m], interaction steps, gear shifts, Avg and Avg-Best, RL prior vs each DRIP
    variant with the delta (DRIP - RL), next to the paper's DRIP - RL delta."""
    head = (
        "| level | method | path length avg [m] | avg-best | steps avg | avg-best | gear shifts avg "
        "| avg-best |\n"
        "|---|---|---|---|---|---|---|---|"
    )
    rows = [head]
    metrics = ("path_length", "steps", "gear_shifts")
    for lvl in ALL_LEVELS:
        base = {(m, k): pooled_metric(rl, lvl, m, k) for m in metrics for k in ("avg", "avg_best")}
        rows.append(
            f"| {lvl} | RL (SAC) | "
            + " | ".join(f"{base[m, k]:.2f}" for m in metrics for k in ("avg", "avg_best"))
            + " |"
        )
        for label, docs in drip.items():
            cells = []
            for m in metrics:
                for j, k in enumerate(("avg", "avg_best")):
                    v = pooled_metric(docs, lvl, m, k)
                    p = PAPER_TABLE3[lvl][m]
                    cells.append(f"{v:.2f} ({v - base[m, k]:+.2f}; paper {p[2 + j] - p[j]:+.2f})")
            rows.append(f"| {lvl} | {label} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def claims(checks: Sequence[tuple[str, Sequence[Mapping], Sequence[Mapping], str]]) -> str:
    """The paper's claims as measured: (claim, docs A, docs B, level) -> A - B with its CI and the verdict."""
    rows = ["| claim | level | A − B [points] | 95% CI | measured |", "|---|---|---|---|---|"]
    for text, a, b, lvl in checks:
        if not a or not b:
            rows.append(f"| {text} | {lvl} | – | – | pending |")
            continue
        d = paired_difference(a, b, lvl)
        v = verdict(d)
        word = {">": "holds (A > B)", "<": "reversed (A < B)", "no difference": "no difference"}[v]
        rows.append(
            f"| {text} | {lvl} | {100 * d[0]:+.1f} | [{100 * d[1]:+.1f}, {100 * d[2]:+.1f}] | {word} |"
        )
    return "\n".join(rows)


# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------
def success_vs_time_figure(points: Mapping[str, tuple[Sequence[Mapping[str, Any]], str]]):
    """Success (overall, pooled, 95% CI) against inference time per planning step (CPU, batch 1, median
    over seeds) for each method: ``points`` = label -> (documents, colour)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for label, (docs, colour) in points.items():
        if not docs:
            continue
        m, lo, hi = pooled_success(docs)
        ms = float(np.median([d["ms_per_step"] for d in docs]))
        ax.errorbar(ms, 100 * m, yerr=[[100 * (m - lo)], [100 * (hi - m)]], fmt="o", color=colour, capsize=3)
        evals = docs[0].get("network_evals")
        ax.annotate(
            f"{label}" + (f" ({evals} ε calls)" if evals else ""),
            (ms, 100 * m),
            textcoords="offset points",
            xytext=(6, 4),
            fontsize=8,
        )
    ax.set_xscale("log")
    ax.set_xlabel("inference time per planning step [ms] (CPU, batch 1, log)")
    ax.set_ylabel("success, all test scenes [%]")
    ax.grid(alpha=0.3)
    ax.set_title("Success against inference time")
    fig.tight_layout()
    return fig


def budget_sweep_figure(curves: Mapping[str, tuple[Sequence[int], Sequence[Sequence[Mapping]], str]]):
    """Val success against gradient steps: ``curves`` = label -> (steps, documents per budget, colour)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for label, (steps, per_budget, colour) in curves.items():
        have = [(n, docs) for n, docs in zip(steps, per_budget, strict=True) if docs]
        if not have:
            continue
        x = [n for n, _ in have]
        stats = np.array([pooled_success(docs) for _, docs in have])
        ax.plot(x, 100 * stats[:, 0], "o-", color=colour, label=label)
        ax.fill_between(x, 100 * stats[:, 1], 100 * stats[:, 2], color=colour, alpha=0.15)
    ax.set_xscale("log")
    ax.set_xlabel("gradient steps (batch 64; log)")
    ax.set_ylabel("success, val scenes [%]")
    if ax.get_legend_handles_labels()[0]:
        ax.legend()
    ax.grid(alpha=0.3)
    ax.set_title("Training-budget sweep (3 seeds, 95% CI)")
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------------------------
LABELS = {
    "dp": "DP",
    "dp_rlinit": "DP + RL init",
    "drip_il": "DRIP (IL)",
    "prior_init_only": "Prior init. only (IL)",
    "dql": "DQL",
    "dql_rlinit": "DQL + RL init",
    "drip_rl": "DRIP (RL)",
}
COLOURS = {
    "dp": "tab:blue",
    "dp_rlinit": "tab:cyan",
    "drip_il": "tab:red",
    "prior_init_only": "tab:purple",
    "dql": "tab:green",
    "dql_rlinit": "tab:olive",
    "drip_rl": "tab:orange",
}


def by_run(docs: Mapping[str, Mapping[str, Any]], group: str, stem: str) -> list[Mapping[str, Any]]:
    """The documents of one run name over its seeds: ``stem``, ``stem_s1``, ``stem_s2`` ... of ``group``
    (a seed suffix sits before the evaluation suffix: ``drip_il_s1_noclip``)."""
    out = []
    for name, d in docs.items():
        if d.get("group") != group:
            continue
        base, suffix = _split_name(name)
        if base == stem_base(stem) and suffix == stem_suffix(stem):
            out.append(d)
    return out


def _split_name(name: str) -> tuple[str, str]:
    """("drip_il_k0.4", "_noclip") from "drip_il_k0.4_s1_noclip": the run stem without its seed, and the
    evaluation suffix."""
    import re

    m = re.match(r"^(.*?)(?:_s\d+)?((?:_noclip|_marginal|_at0\.2|_prior_at0\.2|_val|_hope)?)$", name)
    return (m.group(1), m.group(2)) if m else (name, "")


def stem_base(stem: str) -> str:
    return _split_name(stem)[0]


def stem_suffix(stem: str) -> str:
    return _split_name(stem)[1]


@dataclass
class Report:
    """The reproduced tables (markdown, by section name) and results figures (by file stem)."""

    sections: dict[str, str]
    figures: dict[str, Any]
    head: dict[str, list]

    def markdown(self) -> str:
        return "\n".join(self.sections.values())


def reference_rows(refs: Mapping[str, Mapping]) -> dict[str, list]:
    """Table II's reference rows (label -> [document]) from the reference result documents that carry
    per-scene success (result version >= 2)."""
    out = {}
    for key, label in (
        ("random", "random + expansion"),
        ("expansion_only", "expansion only"),
        ("search", "search planner"),
        ("hybrid_astar_paper", "HA*"),
        ("hybrid_astar_generous", "HA* (generous budget)"),
        ("ppo", "PPO"),
        ("sac", "SAC"),
    ):
        d = refs.get(key)
        if d is not None and "per_scene" in d:
            out[label] = [d]
    return out


def load_results(results_dir: str | Path) -> tuple[dict[str, dict], dict[str, dict]]:
    """(pipeline documents by name, reference documents by name) of a results folder."""
    from drip_lite.files import read_result_json

    docs, refs = {}, {}
    for f in sorted(Path(results_dir).glob("*.json")):
        d = read_result_json(f)
        if not isinstance(d, dict):
            continue
        (docs if "group" in d and "spec" in d else refs)[f.stem] = d
    return docs, refs


def write_report(
    results_dir: Path, docs: Mapping[str, Mapping[str, Any]], refs: Mapping[str, Mapping], budget
) -> Path:
    """``tables.md`` and the results figures (``figures/success_vs_time.png``, ``budget_sweep.png``)."""
    import matplotlib.pyplot as plt

    results_dir = Path(results_dir)
    figdir = results_dir / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    rep = build_report(docs, refs, budget)
    for stem, fig in rep.figures.items():  # each whole or not at all, as tables.md
        atomic_write(
            figdir / f"{stem}.png", lambda tmp, fig=fig: fig.savefig(tmp, dpi=110), suffix=".tmp.png"
        )
        plt.close(fig)
    out = results_dir / "tables.md"
    atomic_write_text(out, rep.markdown() + "\n")
    return out


def build_report(docs: Mapping[str, Mapping[str, Any]], refs: Mapping[str, Mapping], budget) -> Report:
    """Every table and results figure from the documents (see :func:`load_results`)."""
    head = {m: by_run(docs, "headline", m) for m in LABELS}
    ref_rows = reference_rows(refs)
    pending = [x for x in ("HA*", "PPO") if x not in ref_rows]
    t2 = table2({**ref_rows, **{LABELS[m]: head[m] for m in LABELS}}, pending)
    sac = ref_rows.get("SAC", [])
    drips = {label: head[m] for label, m in (("DRIP (IL)", "drip_il"), ("DRIP (RL)", "drip_rl")) if head[m]}
    t3 = table3(sac, drips) if sac else "pending"  # a DRIP variant not yet trained: no row
    figures = {}

    def ab(group, stem):
        return by_run(docs, group, stem)

    abl_rows = [SUCCESS_HEADER.replace("| method |", "| method (k*/K) |")]
    k_star = next((d["train_info"]["k_star"] for d in head["drip_il"] if d.get("train_info")), None)
    kq = f"{k_star / 100:g}" if k_star else "Eq. 17"
    for par, base_m, drip_m, pio in (
        ("IL", "dp", "drip_il", ("prior_init_only", "_at0.2")),
        ("RL", "dql", "drip_rl", ("dql", "_prior_at0.2")),
    ):
        abl_rows.append(f"| **Diffusion ({par})** | | | | | | |")
        entries = [
            (f"{LABELS[base_m]} (1.0)", head[base_m], ("", base_m, 1.0)),
            (f"{LABELS[base_m]} (1.0), unclipped sampler", ab("ablation", f"{base_m}_noclip"), None),
            ("Prior init. only (0.2)", ab("ablation", pio[0] + pio[1]), (par, "Prior init. only", 0.2)),
        ]
        if par == "IL":
            entries.append((f"Prior init. only ({kq}, Eq. 17)", head["prior_init_only"], None))
        for kr in budget.k_sweep:
            entries.append(
                (f"DRIP ({kr:g}, retrained)", ab("k_sweep", f"{drip_m}_k{kr:g}"), (par, "DRIP", kr))
            )
        entries += [
            (f"DRIP ({kq}, Eq. 17), paper start N(μ, σ²)", head[drip_m], None),
            (f"DRIP ({kq}), marginal start", ab("ablation", f"{drip_m}_marginal"), None),
            (f"DRIP ({kq}), unclipped sampler", ab("ablation", f"{drip_m}_noclip"), None),
        ]
        for label, ds, paper_key in entries:
            if not ds:
                abl_rows.append(f"| {label} | – | pending | | | | – |")  # every profile plans them
                continue
            row = success_row(label, ds)
            ref = PAPER_ABLATION.get(paper_key) if paper_key and paper_key[0] else None
            if paper_key and not paper_key[0]:
                ref = PAPER_ABLATION.get((par, LABELS[base_m], 1.0))
            ref_s = " / ".join(f"{x:.1f}" for x in ref) if ref else "–"
            abl_rows.append(row.rsplit("|", 2)[0] + f"| {ref_s} |")
    dp_best = ab("dp_best", "dp_enclr0.0001")

    checks = [
        ("DRIP (IL) > DP", head["drip_il"], head["dp"], "overall"),
        ("DRIP (IL) > DP", head["drip_il"], head["dp"], "hard"),
        ("DRIP (IL) > DP, encoder lr 1e-4 (DP's best shot)", head["drip_il"], dp_best, "overall"),
        ("DRIP (IL) > DP + RL init", head["drip_il"], head["dp_rlinit"], "overall"),
        ("DRIP (RL) > DQL", head["drip_rl"], head["dql"], "overall"),
        ("DRIP (RL) > DQL", head["drip_rl"], head["dql"], "hard"),
        ("DRIP (RL) > DQL + RL init", head["drip_rl"], head["dql_rlinit"], "overall"),
        ("DRIP (IL) > SAC prior", head["drip_il"], sac, "overall"),
        ("DRIP (RL) > SAC prior", head["drip_rl"], sac, "overall"),
        *[("DRIP (IL) > SAC prior", head["drip_il"], sac, lvl) for lvl in LEVELS],
        *[("DRIP (RL) > SAC prior", head["drip_rl"], sac, lvl) for lvl in LEVELS],
        ("DRIP (IL) > prior init only (Eq. 17 k*)", head["drip_il"], head["prior_init_only"], "overall"),
        (
            "DRIP (RL) > DQL started from the prior (0.2)",
            head["drip_rl"],
            ab("ablation", "dql_prior_at0.2"),
            "overall",
        ),
    ]
    for kr in budget.k_sweep:
        if kr != 0.2:
            checks.append(
                (
                    f"DRIP (IL) at 0.2 > at {kr:g}",
                    ab("k_sweep", "drip_il_k0.2"),
                    ab("k_sweep", f"drip_il_k{kr:g}"),
                    "overall",
                )
            )
            checks.append(
                (
                    f"DRIP (RL) at 0.2 > at {kr:g}",
                    ab("k_sweep", "drip_rl_k0.2"),
                    ab("k_sweep", f"drip_rl_k{kr:g}"),
                    "overall",
                )
            )
    checks = [c for c in checks if c[1] or c[2]]
    claims_md = claims(checks)

    pts = {LABELS[m]: (head[m], COLOURS[m]) for m in LABELS}
    pts["SAC prior"] = (sac, "black")
    figures["success_vs_time"] = success_vs_time_figure(pts)

    budget_md = "not run in this profile"
    if budget.budget_steps:
        curves = {}
        lines = ["| method | " + " | ".join(f"{n} steps" for n in _budget_steps(docs)) + " |"]
        lines.append("|---|" + "---|" * len(_budget_steps(docs)))
        for m in BUDGET_SWEEP_METHODS:
            steps = _budget_steps(docs)
            per = [_budget_docs(docs, m, n) for n in steps]
            curves[LABELS[m]] = (steps, per, COLOURS[m])
            lines.append(
                f"| {LABELS[m]} | " + " | ".join(_cell(p, "overall") if p else "–" for p in per) + " |"
            )
        figures["budget_sweep"] = budget_sweep_figure(curves)
        budget_md = "\n".join(lines)

    wit = refs.get("witnesses")
    first = next((ds[0] for ds in head.values() if ds), None)
    n_test = len(first["per_scene"]) if first is not None else "–"
    sec = {
        "intro": "# Reproduced tables\n\n"
        "Written by `python -m drip_lite reproduce` (drip_lite/pipeline.py, drip_lite/report.py) from the "
        "result documents in this folder. Success in % with 95% CIs; diffusion rows pool their training "
        "seeds (two-level bootstrap over seeds and scenes, see drip_lite/report.py). Paper numbers are "
        "Table II / ablation of the paper for its 7,000-scene HOPE setup; ours is the reduced-scale "
        "reproduction.\n\n"
        f"Test scenes: {n_test}, trials per scene: {budget.test_trials}.\n",
        "table2": "## Table II: success by level\n\n" + t2 + "\n",
        "claims": "## The paper's claims, measured (paired by scene)\n\n" + claims_md + "\n",
        "table3": "## Table III: trajectory quality, DRIP vs the RL prior (successful runs; "
        "delta = DRIP − RL)\n\n" + t3 + "\n",
        "ablation": "## Ablation: prior-aligned training, k*/K, prior start, clipping\n\n"
        + "\n".join(abl_rows)
        + "\n",
        "dp_best": "## DP's best shot: encoder learning rate\n\n"
        + "\n".join(
            [
                SUCCESS_HEADER,
                success_row("DP, encoder lr 1e-5 (Table I)", head["dp"], "DP")
                if head["dp"]
                else "| DP, encoder lr 1e-5 (Table I) | – | pending |",
                success_row("DP, encoder lr 1e-4", dp_best, "DP")
                if dp_best
                else "| DP, encoder lr 1e-4 | – | pending |",
            ]
        )
        + "\n",
        "budget": "## Training-budget sweep (val scenes)\n\n" + budget_md + "\n",
        "figures": "Figures: `figures/success_vs_time.png`, `figures/budget_sweep.png`.\n",
    }
    budgets = training_budgets_section(head, budget)
    if budgets:  # right after Table II, whose rows it sizes
        ordered = {}
        for key, text in sec.items():
            ordered[key] = text
            if key == "table2":
                ordered["training_budgets"] = budgets
        sec = ordered
    for name, extra in (
        ("doubling", doubling_section(docs, budget)),
        ("encoder", encoder_readings_section(docs, head)),
        ("recipe", recipe_section(docs, head, budget)),
    ):
        if extra:
            sec[name] = extra
    hope = hope_style_section(docs, refs, budget.scene_style)
    if hope:
        sec["hope_style"] = hope
    if wit is not None and wit.get("per_level"):
        counts = ", ".join(f"{lvl} {v['witnesses']} / {v['scenes']}" for lvl, v in wit["per_level"].items())
        done = "" if wit.get("complete", True) else " (incomplete: the scenes searched so far)"
        sec["witnesses"] = (
            "Solvability witnesses (test scenes where Hybrid A* with a generous budget or a wide beam search "
            f"found a collision-free parking within 50 steps, `witnesses.json` in this folder){done}: "
            f"{counts}.\n"
        )
    return Report(sec, figures, head)


HOPE_STYLE_REFS = (
    ("random_hope", "random + expansion"),
    ("search_hope", "search planner"),
    ("hybrid_astar_paper_hope", "HA*"),
    ("sac_hope", "SAC"),
)
"""the reference rows of the hope-style table: result stem -> label"""


def hope_style_section(
    docs: Mapping[str, Mapping[str, Any]], refs: Mapping[str, Mapping], trained_on: str = "classic"
) -> str | None:
    """tables.md's section on the held-out hope-style test, or None when nothing was evaluated on it;
    ``trained_on``: the scene style of the profile's training split ("classic": the shipped splits)."""
    groups: dict[str, list] = {}
    for key, label in HOPE_STYLE_REFS:
        if refs.get(key) is not None and "per_scene" in refs[key]:
            groups[label] = [refs[key]]
    for method in ("drip_il", "drip_rl"):
        run = by_run(docs, "hope", f"{method}_hope")
        if run:
            groups[LABELS[method]] = run
    if not groups:
        return None
    first = next(iter(groups.values()))[0]
    kinds = [sc.kind for sc in load_scenes(REPO_ROOT / first["scenes_file"])]
    return (
        "## The held-out hope-style test (scenes by HOPE's rules, never trained or tuned on)\n\n"
        f"`{first['scenes_file']}`: {len(kinds)} scenes by our implementation of HOPE's generation rules "
        '(`python -m drip_lite scenes --style hope`, environment.md "Scene styles"), 40 per cell; '
        f"{first['trials']} trials per scene; every policy as trained on the "
        f"{'shipped (classic)' if trained_on == 'classic' else trained_on} splits.\n\n"
        + hope_style_table(groups, kinds)
        + "\n"
    )


ENCODER_READINGS: tuple[tuple[str, str], ...] = (
    ("dp", 'DP: f_φ from scratch (Table II\'s DP, "trained from scratch")'),
    ("dp_rlinit", "DP + RL init: f_φ from SAC's, fine-tuned at 1e-5"),
    ("dp_rlinit_enclr0", "DP on SAC's encoder, frozen"),
    ("prior_init_only", "Prior init. only: f_φ from SAC's, fine-tuned"),
    ("prior_init_only_enclr0", "Prior init. only on SAC's encoder, frozen"),
    ("drip_il", "DRIP (IL): f_φ from SAC's, fine-tuned (the paper's DRIP)"),
    ("drip_il_enclr0", "DRIP (IL) on SAC's encoder, frozen"),
    ("dql", "DQL: f_φ from scratch (Table II's DQL)"),
    ("dql_rlinit", "DQL + RL init: f_φ from SAC's, fine-tuned"),
    ("dql_rlinit_enclr0", "DQL on SAC's encoder, frozen (its critics' copy trains)"),
    ("drip_rl", "DRIP (RL): f_φ from SAC's, fine-tuned"),
    ("drip_rl_enclr0", "DRIP (RL) on SAC's encoder, frozen"),
)
"""the rows of the encoder section: run stem (a headline method, or a ``frozen`` run) -> the reading it is"""


def encoder_readings_section(docs: Mapping[str, Mapping[str, Any]], head: Mapping[str, list]) -> str | None:
    """tables.md's section on the paper's two readings of the encoder (issue 22, item 4): every method as
    Table II names it next to the same method on SAC's encoder frozen; None when no frozen run exists."""
    frozen = {stem: by_run(docs, "frozen", stem) for stem, _ in ENCODER_READINGS if stem.endswith("_enclr0")}
    if not any(frozen.values()):
        return None
    rows = [SUCCESS_HEADER.replace("| method |", "| method: its encoder |")]
    for stem, label in ENCODER_READINGS:
        ds = frozen.get(stem) if stem in frozen else head.get(stem, [])
        rows.append(success_row(label, ds) if ds else f"| {label} | – | pending | | | | – |")
    return (
        "## The encoder, both readings\n\n"
        'The paper says both "all learning-based baselines and our approach share the same observation '
        'encoder, a pretrained transformer-based module" and that DP is "trained from scratch". Each row '
        "says which reading it is; the frozen rows train with encoder lr 0 (f_φ stays SAC's).\n\n"
        + "\n".join(rows)
        + "\n"
    )


def training_budgets_section(head: Mapping[str, list], budget) -> str | None:
    """tables.md's table of each method's training budget (issue 22, item 3): gradient steps, the epochs
    of the rollout pairs they make, and how the budget was set (``Budget.budget_notes``); None for a
    profile whose epochs decide for every method."""
    if not budget.method_steps:
        return None
    notes = dict(budget.budget_notes)
    rows = ["| method | gradient steps | epochs (batch 64) | how the budget was set |", "|---|---|---|---|"]
    for method, planned in budget.method_steps:
        infos = [d.get("train_info") or {} for d in head.get(method, [])]
        done = [i for i in infos if i.get("steps") is not None]
        if not done:
            state = "not trained yet" if not infos else "trained; steps not recorded"
            rows.append(f"| {LABELS[method]} | {planned:,} ({state}) | – | {notes.get(method, '')} |")
            continue
        steps = sorted({int(i["steps"]) for i in done})
        per_epoch = {int(i["steps"]): math.ceil(int(i["n_pairs"]) / 64) for i in done if i.get("n_pairs")}
        epochs = sorted({round(s / n, 1) for s, n in per_epoch.items()})
        rows.append(
            f"| {LABELS[method]} | {', '.join(f'{s:,}' for s in steps)} | "
            f"{', '.join(f'{e:g}' for e in epochs) or '–'} | {notes.get(method, '')} |"
        )
    return (
        "## Training budgets\n\n"
        "Each method's gradient steps, used by every run of that method here. Where the last column says "
        '"the rule", the budget was chosen on val by the convergence sweep\'s rule, written before any test '
        "read (`drip_lite/convergence.py`: half the first step after which a doubling moves val success by "
        "less than 2 points; issue 22), on the classic prior's sweep (`sweep --tag classic_prior`); the "
        "other rows say why they differ.\n\n" + "\n".join(rows) + "\n"
    )


RECIPE_LABELS = {"dql_authors": "Diffusion-QL's recipe"}
"""``Budget.recipes`` -> the label of its rows"""


def recipe_section(docs: Mapping[str, Mapping[str, Any]], head: Mapping[str, list], budget) -> str | None:
    """tables.md's section on the critic methods' training recipes (issue 22, item 3): DQL and DRIP (RL)
    with Table I's recipe and with each of ``Budget.recipes``, and the paired difference on test."""
    if not budget.recipes:
        return None
    rows = [SUCCESS_HEADER.replace("| method |", "| method, recipe |")]
    diffs = ["| recipe − Table I's | Δ overall [95% CI] | verdict |", "|---|---|---|"]
    for recipe in budget.recipes:
        tag, label = recipe.replace("_", ""), RECIPE_LABELS.get(recipe, recipe)
        for method in ("dql", "drip_rl"):
            other = by_run(docs, "recipe", f"{method}_{tag}")
            for name, ds in (
                (f"{LABELS[method]}, Table I", head.get(method, [])),
                (f"{LABELS[method]}, {label}", other),
            ):
                rows.append(success_row(name, ds) if ds else f"| {name} | – | not run yet | | | | – |")
            if other and head.get(method) and len(other[0]["per_scene"]) == len(head[method][0]["per_scene"]):
                d = paired_difference(other, head[method])
                diffs.append(
                    f"| {LABELS[method]}, {label} | {d[0]:+.1%} [{d[1]:+.1%}, {d[2]:+.1%}] | {verdict(d)} |"
                )
    return (
        "## The critic methods' recipe\n\n"
        "Diffusion-QL's own code (`agents/ql_diffusion.py`): an averaged actor (0.995 every 5 steps from "
        "step 1,000) that gives the TD target's next actions, gradient-norm clipping at 1.0, and 50 "
        "candidate actions chosen by a softmax over Q at inference; the same budget as the Table I rows.\n\n"
        + "\n".join(rows)
        + "\n\n"
        + "\n".join(diffs)
        + "\n"
    )


def doubling_section(docs: Mapping[str, Mapping[str, Any]], budget) -> str | None:
    """tables.md's check of the budget goal (issue 22): each method of ``Budget.doubling`` on val at its
    chosen budget and at twice it, paired by scene; "flat" when the mean moves by less than 2 points."""
    rows = [
        "| method (val) | at its budget | at twice it | Δ [95% CI] | within 2 points |",
        "|---|---|---|---|---|",
    ]
    for method in budget.doubling:
        chosen = dict(budget.method_steps)[method]
        at, twice = (
            by_run(docs, "budget", f"{method}_val"),
            by_run(docs, "budget", f"{method}_steps{2 * chosen}_val"),
        )
        if not (at and twice):
            rows.append(f"| {LABELS[method]} | {chosen:,} steps | {2 * chosen:,} steps | not run yet | – |")
            continue
        d = paired_difference(twice, at)
        rows.append(
            f"| {LABELS[method]} ({chosen:,} / {2 * chosen:,} steps) | {_cell(at, 'overall')} | "
            f"{_cell(twice, 'overall')} | {d[0]:+.1%} [{d[1]:+.1%}, {d[2]:+.1%}] | "
            f"{'yes' if abs(d[0]) < 0.02 else 'no'} |"
        )
    if len(rows) == 2:
        return None
    return "## The budget at twice its length (val)\n\n" + "\n".join(rows) + "\n"


def _budget_steps(docs: Mapping[str, Mapping[str, Any]]) -> list[int]:
    return sorted({int(d["train_info"]["steps"]) for d in docs.values() if d.get("group") == "budget"})


def _budget_docs(docs: Mapping[str, Mapping[str, Any]], method: str, steps: int) -> list[Mapping[str, Any]]:
    return [
        d
        for name, d in docs.items()
        if d.get("group") == "budget"
        and _split_name(name)[0].split("_steps")[0] == method
        and int(d["train_info"]["steps"]) == steps
    ]


# --------------------------------------------------------------------------------------------
# Reading aids for the notebooks: the pipeline's document order and figures that replace tables
# --------------------------------------------------------------------------------------------
def in_order(docs: Mapping[str, Mapping[str, Any]], names: Sequence[str]) -> dict[str, Mapping[str, Any]]:
    """``docs`` reordered as ``names`` (documents not named follow in their own order).

    The bootstrap draws training seeds by position, so a pooled CI depends on the order of a method's
    documents. ``tables.md`` is written from the pipeline's plan order; a report rebuilt from
    :func:`load_results` (file-name order) with the documents put back in that order
    (``in_order(docs, [ev.name for ev in experiment_plan(profile)])``) has the same intervals, digit
    for digit.
    """
    out = {n: docs[n] for n in names if n in docs}
    out.update({n: d for n, d in docs.items() if n not in out})
    return out


def _spread_labels(ys: Sequence[float], min_gap: float) -> np.ndarray:
    """Label heights near ``ys`` with at least ``min_gap`` between neighbours (order kept, mean kept)."""
    ys = np.asarray(ys, dtype=np.float64)
    order = np.argsort(ys)
    placed = ys[order].copy()
    for i in range(1, placed.size):
        placed[i] = max(placed[i], placed[i - 1] + min_gap)
    placed += (ys[order] - placed).mean()  # centre the stack on the points it labels
    out = np.empty_like(placed)
    out[order] = placed
    return out


def success_vs_calls_figure(
    points: Mapping[str, tuple[Sequence[Mapping[str, Any]], str]], min_gap: float = 5.0
):
    """Success (overall, pooled, 95% CI) against the network calls per planning step (ε_θ evaluations;
    the SAC prior's one actor pass is drawn at 1): ``points`` = label -> (documents, colour). Labels of
    points that share an x are stacked at least ``min_gap`` points of success apart, with a leader line."""
    import matplotlib.pyplot as plt

    rows = []
    for label, (docs, colour) in points.items():
        if not docs:
            continue
        m, lo, hi = pooled_success(docs)
        calls = docs[0].get("network_evals") or 1
        rows.append((label, colour, int(calls), 100 * m, 100 * lo, 100 * hi))
    fig, ax = plt.subplots(figsize=(8, 5))
    xs = sorted({r[2] for r in rows})
    for x in xs:
        here = [r for r in rows if r[2] == x]
        label_y = _spread_labels([r[3] for r in here], min_gap)
        left = x == xs[0] and len(xs) > 2  # the leftmost column's labels go left, clear of its neighbour's
        for (label, colour, _, m, lo, hi), ly in zip(here, label_y, strict=True):
            ax.errorbar(x, m, yerr=[[m - lo], [hi - m]], fmt="o", color=colour, capsize=3)
            ax.annotate(
                f"{label} ({m:.1f} %)",
                (x, m),
                xytext=(x / 1.3 if left else x * 1.3, ly),
                textcoords="data",
                fontsize=8,
                va="center",
                ha="right" if left else "left",
                color=colour,
                arrowprops=dict(arrowstyle="-", color=colour, lw=0.6, alpha=0.7),
            )
    ax.set_xscale("log", base=2)
    ax.set_xticks(xs, [str(x) for x in xs])
    ax.minorticks_off()
    ax.set_xlim(min(xs) / (6 if len(xs) > 2 else 1.5), max(xs) * 6)
    ax.set_ylim(0, 100)
    ax.set_xlabel("network calls per planning step (ε_θ evaluations; SAC: its actor, 1; log scale)")
    ax.set_ylabel("success, all test scenes [%]")
    ax.grid(alpha=0.3)
    ax.set_title("Success against inference cost")
    fig.tight_layout()
    return fig


def claims_forest_figure(checks: Sequence[tuple[str, Sequence[Mapping], Sequence[Mapping], str]]):
    """A forest plot of paired claims: one row per (claim, docs A, docs B, level), the difference A − B in
    points with its paired 95% CI (:func:`paired_difference`), coloured by :func:`verdict`."""
    import matplotlib.pyplot as plt

    rows = [(text, lvl, paired_difference(a, b, lvl)) for text, a, b, lvl in checks if a and b]
    colour = {">": "tab:green", "<": "tab:red", "no difference": "tab:grey"}
    fig, ax = plt.subplots(figsize=(8, 0.38 * len(rows) + 1.2))
    for i, (_, _, d) in enumerate(rows):
        y = len(rows) - 1 - i
        c = colour[verdict(d)]
        ax.plot([100 * d[1], 100 * d[2]], [y, y], color=c, lw=2)
        ax.plot(100 * d[0], y, "o", color=c)
    ax.axvline(0, color="black", lw=0.8)
    ax.set_yticks(range(len(rows)), [f"{t} ({lvl})" for t, lvl, _ in rows][::-1], fontsize=8)
    ax.set_xlabel(
        "A − B [points of success], paired 95% CI (green: holds, grey: no difference, red: reversed)"
    )
    ax.grid(axis="x", alpha=0.3)
    ax.set_title("The paper's claims, measured")
    fig.tight_layout()
    return fig


def per_scene_scatter_figure(pairs: Mapping[str, tuple[Sequence[Mapping], Sequence[Mapping]]]):
    """Per test scene, a method's success (mean over its seeds) against its prior's: ``pairs`` = title ->
    (method documents, prior documents), one panel each. Points are coloured by level and sized by how
    many scenes share the position; the diagonal is "no change"."""
    import matplotlib.pyplot as plt

    level_colour = {"normal": "#1b9e77", "medium": "#d95f02", "hard": "#7570b3"}
    fig, axes = plt.subplots(1, len(pairs), figsize=(5.2 * len(pairs), 5), squeeze=False)
    for ax, (title, (docs, prior)) in zip(axes[0], pairs.items(), strict=True):
        a, b = _matrix(docs, "overall").mean(0), _matrix(prior, "overall").mean(0)
        levels = np.asarray(docs[0]["levels"])
        for lvl, c in level_colour.items():
            sel = levels == lvl
            xy, n = np.unique(np.round(np.stack([b[sel], a[sel]], 1), 3), axis=0, return_counts=True)
            ax.scatter(xy[:, 0], xy[:, 1], s=12 + 14 * n, color=c, alpha=0.6, label=lvl, edgecolors="none")
        ax.plot([0, 1], [0, 1], color="black", lw=0.8)
        above, below = int(np.sum(a > b + 1e-9)), int(np.sum(a < b - 1e-9))
        ax.set_title(f"{title}\nabove the diagonal {above}, below {below}, on it {a.size - above - below}")
        ax.set_xlabel("prior's success on the scene")
        ax.set_ylabel("method's success (mean of its seeds)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    return fig


def table3_figure(rl: Sequence[Mapping[str, Any]], drip: Mapping[str, Sequence[Mapping[str, Any]]]):
    """Table III as bars: per metric (path length, steps, gear shifts) and level, DRIP − RL of the Avg-Best
    entry for each DRIP variant, next to the paper's DRIP − RL (black ticks); below 0 = DRIP's runs are
    shorter."""
    import matplotlib.pyplot as plt

    metrics = {"path_length": "path length [m]", "steps": "interaction steps", "gear_shifts": "gear shifts"}
    fig, axes = plt.subplots(1, 3, figsize=(15, 4), sharey=False)
    x = np.arange(len(ALL_LEVELS))
    width = 0.8 / (len(drip) + 1)
    for ax, (m, name) in zip(axes, metrics.items(), strict=True):
        for j, (label, docs) in enumerate(drip.items()):
            d = [
                pooled_metric(docs, lvl, m, "avg_best") - pooled_metric(rl, lvl, m, "avg_best")
                for lvl in ALL_LEVELS
            ]
            ax.bar(x + j * width, d, width, label=f"{label} − RL (ours)")
        paper = [PAPER_TABLE3[lvl][m][3] - PAPER_TABLE3[lvl][m][1] for lvl in ALL_LEVELS]
        ax.bar(
            x + len(drip) * width,
            paper,
            width,
            color="lightgrey",
            edgecolor="black",
            label="DRIP − RL (paper)",
        )
        ax.axhline(0, color="black", lw=0.8)
        ax.set_xticks(x + width * len(drip) / 2, ALL_LEVELS)
        ax.set_title(f"{name}, Avg-Best")
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("DRIP − RL prior (negative: DRIP shorter)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    return fig
