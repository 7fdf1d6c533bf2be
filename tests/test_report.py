"""Tests of the reproduced tables' statistics and of the report writer (drip_lite/report.py)."""

from __future__ import annotations

import numpy as np
import pytest

from drip_lite import report as R
from drip_lite.pipeline import BUDGETS


def _doc(per_scene, levels=None, group="headline", **extra):
    per_scene = [float(x) for x in per_scene]
    levels = levels or ["normal", "medium", "hard"] * (len(per_scene) // 3)
    metrics = {"avg": 10.0, "avg_best": 8.0}
    return {
        "per_scene": per_scene,
        "levels": levels,
        "group": group,
        "ms_per_step": 1.0,
        "network_evals": 5,
        "path_length": metrics,
        "steps": metrics,
        "gear_shifts": metrics,
        "by_level": {
            lvl: {"path_length": metrics, "steps": metrics, "gear_shifts": metrics} for lvl in R.LEVELS
        },
        "train_info": {"steps": 100, "k_star": 12},
        **extra,
    }


def test_pooled_success_is_the_mean_over_seeds_and_scenes_with_a_ci_around_it():
    rng = np.random.default_rng(0)
    docs = [_doc(rng.uniform(0, 1, 30)) for _ in range(3)]
    m, lo, hi = R.pooled_success(docs)
    assert m == pytest.approx(np.mean([d["per_scene"] for d in docs]))
    assert lo < m < hi
    hard = R.pooled_success(docs, "hard")[0]
    assert hard == pytest.approx(np.mean([np.asarray(d["per_scene"])[2::3] for d in docs]))


def test_seed_disagreement_widens_the_interval():
    scenes = np.linspace(0.2, 0.8, 30)
    same = [_doc(scenes) for _ in range(3)]
    spread = [_doc(np.clip(scenes + off, 0, 1)) for off in (-0.2, 0.0, 0.2)]
    w_same = np.subtract(*R.pooled_success(same)[2:0:-1])
    w_spread = np.subtract(*R.pooled_success(spread)[2:0:-1])
    assert w_spread > 1.5 * w_same


def test_paired_difference_sees_a_consistent_gain_and_calls_noise_no_difference():
    rng = np.random.default_rng(1)
    base = rng.uniform(0.1, 0.7, 60)
    better = [_doc(base + 0.2) for _ in range(3)]
    worse = [_doc(base) for _ in range(3)]
    assert R.verdict(R.paired_difference(better, worse)) == ">"
    assert R.verdict(R.paired_difference(worse, better)) == "<"
    noisy = [_doc(np.clip(base + rng.normal(0, 0.05, 60), 0, 1)) for _ in range(3)]
    d = R.paired_difference(noisy, worse)
    assert R.verdict(d) == "no difference", d


def test_documents_of_other_scene_sets_are_refused():
    a = [_doc(np.ones(6))]
    b = [_doc(np.ones(9))]
    with pytest.raises(ValueError, match="other scenes|different scene sets"):
        R.paired_difference(a, b)


@pytest.mark.parametrize(
    "name, stem, suffix",
    [
        ("drip_il", "drip_il", ""),
        ("drip_il_s2", "drip_il", ""),
        ("drip_il_k0.4_s1", "drip_il_k0.4", ""),
        ("dp_s1_noclip", "dp", "_noclip"),
        ("dql_s2_prior_at0.2", "dql", "_prior_at0.2"),
        ("prior_init_only_at0.2", "prior_init_only", "_at0.2"),
        ("dp_steps300_s1_val", "dp_steps300", "_val"),
        ("dp_enclr0.0001_s2", "dp_enclr0.0001", ""),
    ],
)
def test_result_names_split_into_run_stem_and_evaluation_suffix(name, stem, suffix):
    assert R._split_name(name) == (stem, suffix)


def test_report_writes_the_tables_and_figures_and_marks_missing_rows_pending(tmp_path):
    rng = np.random.default_rng(2)
    docs = {}
    for m in R.LABELS:
        for s in range(2):
            name = m if s == 0 else f"{m}_s{s}"
            docs[name] = _doc(rng.uniform(0, 1, 12))
    refs = {"sac": _doc(rng.uniform(0, 1, 12))}
    out = R.write_report(tmp_path, docs, refs, BUDGETS["ci"])
    text = out.read_text()
    assert "## Table II" in text and "| DRIP (IL) | 2 |" in text
    assert "| HA* | – | pending" in text and "| PPO | – | pending" in text
    assert "DRIP (IL) > DP" in text
    assert (tmp_path / "figures" / "success_vs_time.png").stat().st_size > 1000


def test_in_order_puts_the_named_documents_first_and_keeps_the_rest():
    docs = {"b": {"x": 1}, "a": {"x": 2}, "c": {"x": 3}}
    assert list(R.in_order(docs, ["c", "missing", "a"])) == ["c", "a", "b"]
    assert R.in_order(docs, [])["a"] is docs["a"]


def test_the_bootstrap_depends_on_document_order_and_in_order_restores_it():
    rng = np.random.default_rng(5)
    docs = {f"dp{'' if s == 0 else f'_s{s}'}": _doc(rng.uniform(0, 1, 30)) for s in range(3)}
    plan = ["dp_s2", "dp", "dp_s1"]
    as_planned = R.pooled_success(list(R.in_order(docs, plan).values()))
    by_name = R.pooled_success(list(docs.values()))
    assert as_planned[0] == pytest.approx(by_name[0])  # the mean does not depend on the order
    assert as_planned[1:] != by_name[1:]  # the seed draw does: the reason in_order exists
    shuffled = {n: docs[n] for n in ("dp_s1", "dp_s2", "dp")}
    assert R.pooled_success(list(R.in_order(shuffled, plan).values())) == as_planned


def test_spread_labels_keeps_order_and_gap():
    y = R._spread_labels([50.0, 50.5, 10.0, 51.0], 4.0)
    assert np.all(np.diff(y[[2, 0, 1, 3]]) >= 4.0 - 1e-9)
    assert y.mean() == pytest.approx(np.mean([50.0, 50.5, 10.0, 51.0]))


def test_success_vs_calls_figure_puts_each_method_at_its_network_calls_with_separate_labels():
    import matplotlib

    matplotlib.use("Agg")
    rng = np.random.default_rng(3)
    pts = {
        "A": ([_doc(rng.uniform(0, 1, 12), network_evals=2)], "red"),
        "B": ([_doc(rng.uniform(0, 1, 12), network_evals=2)], "blue"),
        "C": ([_doc(rng.uniform(0, 1, 12), network_evals=25)], "green"),
    }
    fig = R.success_vs_calls_figure(pts, min_gap=5.0)
    ax = fig.axes[0]
    xs = sorted(float(line.get_xdata()[0]) for line in ax.lines if line.get_marker() == "o")
    assert xs == [2.0, 2.0, 25.0]
    texts = {t.get_text().split(" (")[0]: t.get_position()[1] for t in ax.texts}
    assert abs(texts["A"] - texts["B"]) >= 5.0 - 1e-9
    assert [t.get_text() for t in ax.get_xticklabels()] == ["2", "25"]


def test_claims_forest_figure_draws_one_row_per_claim_coloured_by_verdict():
    import matplotlib

    matplotlib.use("Agg")
    hi, lo = [_doc(np.ones(12))], [_doc(np.zeros(12))]
    fig = R.claims_forest_figure(
        [("A > B", hi, lo, "overall"), ("B > A", lo, hi, "overall"), ("skip", [], hi, "hard")]
    )
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["B > A (overall)", "A > B (overall)"]
    points = [line for line in ax.lines if line.get_marker() == "o"]
    assert [p.get_xdata()[0] for p in points] == [100.0, -100.0]


def test_per_scene_scatter_counts_scenes_above_and_below_the_diagonal():
    import matplotlib

    matplotlib.use("Agg")
    method = [_doc([1.0, 0.5, 0.0, 1.0, 1.0, 0.0])]
    prior = [_doc([1.0, 0.0, 0.5, 1.0, 0.5, 0.0])]
    fig = R.per_scene_scatter_figure({"m vs prior": (method, prior)})
    assert "above the diagonal 2, below 1, on it 3" in fig.axes[0].get_title()


def test_table3_figure_bars_are_drip_minus_rl_and_the_papers_delta():
    import matplotlib

    matplotlib.use("Agg")
    rl, drip = [_doc(np.ones(6))], [_doc(np.ones(6))]
    for lvl in R.LEVELS:
        drip[0]["by_level"][lvl]["steps"] = {"avg": 10.0, "avg_best": 6.5}
    drip[0]["steps"] = {"avg": 10.0, "avg_best": 6.5}
    fig = R.table3_figure(rl, {"DRIP": drip})
    ours = [p.get_height() for p in fig.axes[1].patches[: len(R.ALL_LEVELS)]]
    assert ours == pytest.approx([-1.5] * len(R.ALL_LEVELS))
    paper = [p.get_height() for p in fig.axes[1].patches[len(R.ALL_LEVELS) :]]
    assert paper == pytest.approx(
        [R.PAPER_TABLE3[lvl]["steps"][3] - R.PAPER_TABLE3[lvl]["steps"][1] for lvl in R.ALL_LEVELS]
    )
