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
    with pytest.raises(ValueError, match="^the two methods were evaluated on different scene sets$"):
        R.paired_difference(a, b)
    x = _doc(np.ones(3), ["normal", "medium", "hard"], method="dp")
    y = _doc(np.ones(3), ["hard", "medium", "normal"], method="drip_il")
    with pytest.raises(ValueError, match="^result 'drip_il' was run on other scenes than 'dp'$"):
        R.pooled_success([x, y])
    with pytest.raises(ValueError, match="^no result documents to pool$"):
        R.pooled_success([])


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
    assert "## Table II" in text
    # the DRIP (IL) row pools its two seeds: each level's cell starts with the mean of the seeds' per-scene
    # successes there, computed here from the documents
    row = next(line for line in text.splitlines() if line.startswith("| DRIP (IL) | 2 |"))
    cells = [c.strip() for c in row.strip("|").split("|")][2:6]
    runs = [docs["drip_il"], docs["drip_il_s1"]]
    for cell, level in zip(cells, R.ALL_LEVELS, strict=True):
        values = [
            x
            for d in runs
            for x, lvl in zip(d["per_scene"], d["levels"], strict=True)
            if level in (lvl, "overall")
        ]
        assert float(cell.split()[0]) == pytest.approx(100 * np.mean(values), abs=0.051), level
    assert "| HA* | – | pending" in text and "| PPO | – | pending" in text
    # rows of a planned run not yet evaluated say so everywhere, as a partial report lists them (no ablation
    # or dp_best document was given)
    assert "| DP (1.0), unclipped sampler | – | pending" in text
    assert "| DP, encoder lr 1e-4 | – | pending |" in text
    assert "not run" not in text.split("## Training-budget")[0]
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


# ---------------------------------------------------------------- the two-level bootstrap by brute force
def _seeded_docs(n_seeds, n_scenes, seed):
    rng = np.random.default_rng(seed)
    levels = ["normal", "medium", "hard"] * (n_scenes // 3)
    return [_doc(rng.integers(0, 11, n_scenes) / 10, levels) for _ in range(n_seeds)]


def _brute_pooled(docs, level, n_boot, seed):
    """Seeds with replacement, then scenes with replacement (the same scene draw for every drawn seed): the
    draws in pooled_success's order (all seed draws, then all scene draws, from default_rng(seed))."""
    members = [i for i, lvl in enumerate(docs[0]["levels"]) if level == "overall" or lvl == level]
    rng = np.random.default_rng(seed)
    seed_draws = rng.integers(0, len(docs), size=(n_boot, len(docs)))
    scene_draws = rng.integers(0, len(members), size=(n_boot, len(members)))
    boots = []
    for s_draw, c_draw in zip(seed_draws, scene_draws, strict=True):
        total = sum(docs[s]["per_scene"][members[c]] for s in s_draw for c in c_draw)
        boots.append(total / (len(s_draw) * len(c_draw)))
    mean = sum(docs[s]["per_scene"][i] for s in range(len(docs)) for i in members) / (
        len(docs) * len(members)
    )
    return mean, np.quantile(boots, 0.025), np.quantile(boots, 0.975)


@pytest.mark.parametrize("level", ["overall", "hard"])
def test_pooled_success_matches_a_brute_force_two_level_bootstrap(level):
    docs = _seeded_docs(3, 12, seed=2)
    got = R.pooled_success(docs, level, n_boot=300, seed=5)
    np.testing.assert_allclose(got, _brute_pooled(docs, level, 300, 5), rtol=0, atol=1e-12)


def test_paired_difference_matches_a_brute_force_paired_bootstrap():
    """Per replicate: one scene draw shared by both methods (paired), then A's seeds, then B's, each from
    default_rng(seed) in paired_difference's order; the interval is the 2.5 / 97.5 % quantiles of
    mean(A) - mean(B)."""
    a, b = _seeded_docs(3, 9, seed=3), _seeded_docs(2, 9, seed=4)
    for level in ("overall", "medium"):
        members = [i for i, lvl in enumerate(a[0]["levels"]) if level == "overall" or lvl == level]
        rng = np.random.default_rng(7)
        diffs = []
        for _ in range(250):
            c = rng.integers(0, len(members), len(members))
            sa = rng.integers(0, len(a), len(a))
            sb = rng.integers(0, len(b), len(b))

            def mean(docs, seeds, c=c, members=members):
                return np.mean([[docs[s]["per_scene"][members[j]] for j in c] for s in seeds])

            diffs.append(mean(a, sa) - mean(b, sb))
        full = np.mean([[d["per_scene"][i] for i in members] for d in a]) - np.mean(
            [[d["per_scene"][i] for i in members] for d in b]
        )
        expect = (full, np.quantile(diffs, 0.025), np.quantile(diffs, 0.975))
        np.testing.assert_allclose(R.paired_difference(a, b, level, n_boot=250, seed=7), expect, atol=1e-12)


def test_paired_difference_of_a_constant_gain_is_that_gain_with_a_zero_width_interval():
    """B = A - 0.1 on every scene and seed: every replicate's difference is 0.1 when scenes are paired (an
    unpaired bootstrap would spread it by the scenes' spread)."""
    base = np.linspace(0.2, 0.9, 15)
    a = [_doc(base) for _ in range(3)]
    b = [_doc(base - 0.1) for _ in range(3)]
    np.testing.assert_allclose(R.paired_difference(a, b), (0.1, 0.1, 0.1), atol=1e-12)
    assert R.verdict((0.1, 0.1, 0.1)) == ">" and R.verdict((-0.1, -0.2, -0.05)) == "<"
    assert R.verdict((0.0, 0.0, 0.0)) == "no difference" and R.verdict((0.05, -0.01, 0.1)) == "no difference"


def test_pooled_success_of_an_empty_level_is_nan():
    docs = [_doc([0.5, 1.0, 0.0], ["normal", "normal", "medium"])]
    empty = R.pooled_success(docs, "hard")
    assert len(empty) == 3 and all(np.isnan(empty))
    assert R.pooled_success(docs, "normal")[0] == pytest.approx(0.75)
    assert R.pooled_success(docs, "medium") == (0.0, 0.0, 0.0)  # one scene: a level all the same


def test_the_tables_bootstraps_draw_2000_replicates_from_seed_0_by_default():
    """The tables call pooled_success / paired_difference with their defaults: the brute force at 2000 draws
    from seed 0 is what they print."""
    rng = np.random.default_rng(9)
    docs = [_doc(rng.uniform(0, 1, 9)) for _ in range(2)]  # continuous values: every quantile moves
    np.testing.assert_allclose(R.pooled_success(docs), _brute_pooled(docs, "overall", 2000, 0), atol=1e-12)
    a, b = [_doc(rng.uniform(0, 1, 9)) for _ in range(2)], [_doc(rng.uniform(0, 1, 9)) for _ in range(2)]
    default = R.paired_difference(a, b)
    assert default == R.paired_difference(a, b, "overall", 2000, 0)
    assert default != R.paired_difference(a, b, "overall", 2000, 1)
    assert default != R.paired_difference(a, b, "overall", 2001, 0)


# ---------------------------------------------------------------- Table III on hand-made documents
def _t3_doc(overall, by_level):
    """A result document with Table III metrics (``overall``, ``by_level``: metric -> (avg, avg_best))."""

    def entry(m):
        return {k: {"avg": v[0], "avg_best": v[1]} for k, v in m.items()}

    return {**entry(overall), "by_level": {lvl: entry(m) for lvl, m in by_level.items()}}


def test_pooled_metric_averages_seeds_and_skips_runs_with_nothing_parked():
    nan = float("nan")
    docs = [
        _t3_doc({"steps": (20.0, 15.0)}, {"hard": {"steps": (40.0, 30.0)}}),
        _t3_doc({"steps": (24.0, 17.0)}, {"hard": {"steps": (nan, nan)}}),
        _t3_doc({"steps": (22.0, 16.0)}, {}),  # no hard scene parked: the level is absent
    ]
    assert R.pooled_metric(docs, "overall", "steps", "avg") == pytest.approx(22.0)
    assert R.pooled_metric(docs, "overall", "steps", "avg_best") == pytest.approx(16.0)
    assert R.pooled_metric(docs, "hard", "steps", "avg") == pytest.approx(40.0)
    assert np.isnan(R.pooled_metric(docs, "normal", "steps", "avg"))
    assert np.isnan(R.pooled_metric(docs, "overall", "path_length", "avg"))
    no_levels = {k: v for k, v in docs[0].items() if k != "by_level"}  # a document of before by_level
    assert R.pooled_metric([no_levels, docs[0]], "hard", "steps", "avg") == pytest.approx(40.0)


def test_table3_rows_hold_the_pooled_metrics_and_the_delta_to_the_rl_prior():
    import re

    metrics = ("path_length", "steps", "gear_shifts")

    def doc(scale):
        m = {k: (scale * (i + 1) * 10.0, scale * (i + 1) * 8.0) for i, k in enumerate(metrics)}
        return _t3_doc(
            m, {lvl: {k: (v[0] + j, v[1] + j) for k, v in m.items()} for j, lvl in enumerate(R.LEVELS)}
        )

    rl = [doc(1.0), doc(1.2)]  # pooled: 1.1 x
    drip = {"DRIP (RL)": [doc(0.9)]}
    lines = R.table3(rl, drip).splitlines()
    assert len(lines) == 2 + 2 * 4  # header, separator, (RL + DRIP) per level
    head = "| level | method | path length avg [m] | avg-best | steps avg | avg-best | gear shifts avg "
    assert lines[0] == head + "| avg-best |"
    assert lines[1] == "|---|---|---|---|---|---|---|---|"
    rows = {tuple(c.strip() for c in line.strip("|").split("|")[:2]): line for line in lines[2:]}
    for j, lvl in enumerate((*R.LEVELS, "overall")):
        add = 0.0 if lvl == "overall" else j
        rl_cells = [float(x) for x in rows[(lvl, "RL (SAC)")].strip("|").split("|")[2:]]
        expect_rl = [1.1 * (i + 1) * f + add for i in range(3) for f in (10.0, 8.0)]
        np.testing.assert_allclose(rl_cells, expect_rl, atol=0.006)
        cells = rows[(lvl, "DRIP (RL)")].strip("|").split("|")[2:]
        for c, base, (i, f, kind) in zip(
            cells, expect_rl, [(i, f, k) for i in range(3) for f, k in ((10.0, 0), (8.0, 1))], strict=True
        ):
            value, delta, paper = map(float, re.match(r"\s*(\S+) \((\S+); paper (\S+)\)", c).groups())
            assert value == pytest.approx(0.9 * (i + 1) * f + add, abs=0.006)
            assert delta == pytest.approx(value - base, abs=0.011)
            p = R.PAPER_TABLE3[lvl][metrics[i]]
            assert paper == pytest.approx(p[2 + kind] - p[kind], abs=0.006)


def test_table2_rows_hold_the_pooled_cells_and_the_papers_numbers():
    a = [_doc([1.0, 0.5, 0.0, 1.0, 0.5, 0.0]), _doc([0.0, 0.5, 1.0, 0.0, 0.5, 1.0])]
    text = R.table2({"DRIP (IL)": a, "HA*": []}, pending=["PPO"])
    lines = text.splitlines()
    assert lines[:2] == R.SUCCESS_HEADER.splitlines()
    cells = [c.strip() for c in lines[2].strip("|").split("|")]
    assert cells[:2] == ["DRIP (IL)", "2"]
    for cell, level in zip(cells[2:6], R.ALL_LEVELS, strict=True):
        m, lo, hi = R.pooled_success(a, level)
        assert cell == f"{100 * m:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"
    assert float(cells[2].split()[0]) == 50.0  # normal: (1 + 1 + 0 + 0) / 4
    assert cells[6] == "96.2 / 88.9 / 59.1 / 82.4"  # the paper's DRIP (IL) row, Table II
    assert lines[3] == "| HA* | – | pending | | | | – |" and lines[4] == "| PPO | – | pending | | | | – |"
    assert R._pct(float("nan")) == "–" and R._pct(0.1234) == "12.3"
    assert R.success_row("mine", a).endswith("| – |")  # no paper row of that name


def test_claims_rows_hold_the_paired_difference_and_the_verdict():
    rng = np.random.default_rng(4)
    base = rng.uniform(0.1, 0.6, 12)
    better, worse = (
        [_doc(base + rng.uniform(0.1, 0.35, 12))],
        [_doc(base)],
    )  # an uneven gain: mean != lo != hi
    checks = [
        ("none yet", [], worse, "medium"),
        ("B beats A", better, worse, "overall"),
        ("A beats B", worse, better, "hard"),
        ("same", worse, worse, "overall"),
    ]
    lines = R.claims(checks).splitlines()
    assert lines[:2] == ["| claim | level | A − B [points] | 95% CI | measured |", "|---|---|---|---|---|"]
    rows = lines[2:]
    assert rows[0] == "| none yet | medium | – | – | pending |" and len(rows) == 4
    for row, (text, a, b, lvl) in zip(rows[1:3], checks[1:3], strict=True):
        d = R.paired_difference(a, b, lvl)
        assert len({round(100 * x, 1) for x in d}) == 3
        word = "holds (A > B)" if d[1] > 0 else "reversed (A < B)"
        ci = f"[{100 * d[1]:+.1f}, {100 * d[2]:+.1f}]"
        assert row == f"| {text} | {lvl} | {100 * d[0]:+.1f} | {ci} | {word} |"
    assert R.paired_difference(better, worse, "hard") != R.paired_difference(better, worse, "overall")
    assert rows[3].endswith("| no difference |")


def test_hope_style_table_pools_each_cell_of_the_scenes_it_names():
    # 10 scenes: kinds and levels as a hope-style file deals them (bay normal, bay medium, parallel n / m / h)
    kinds = ["bay", "bay", "parallel", "parallel", "parallel"] * 2
    levels = ["normal", "medium", "normal", "medium", "hard"] * 2
    a = _doc([1.0, 0.5, 0.2, 0.0, 0.0, 0.8, 0.5, 0.4, 0.1, 0.0], levels=levels)
    b = _doc([1.0, 0.7, 0.4, 0.2, 0.0, 1.0, 0.3, 0.6, 0.1, 0.0], levels=levels)
    cell = R.cell_documents([a, b], kinds, "parallel", "normal")
    assert [d["per_scene"] for d in cell] == [[0.2, 0.4], [0.4, 0.6]] and cell[0]["levels"] == ["normal"] * 2
    table = R.hope_style_table({"two seeds": [a, b], "missing": []}, kinds)
    header, rule, row, pending = table.splitlines()
    assert header.split(" | ")[2:7] == [c[2] for c in R.HOPE_STYLE_CELLS]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[:2] == ["two seeds", "2"]
    means = [float(c.split(" [")[0]) for c in cells[2:]]
    # by hand: bay normal (1 + .8 + 1 + 1) / 4, bay medium, parallel normal / medium / hard, overall
    assert means == pytest.approx([95.0, 50.0, 40.0, 10.0, 0.0, 39.0], abs=0.051)
    assert "pending" in pending
    with pytest.raises(ValueError, match="kinds given are for 9"):
        R.cell_documents([a], kinds[:9], "bay", "normal")


def test_the_encoder_section_sets_each_method_as_named_beside_it_on_the_frozen_sac_encoder(tmp_path):
    rng = np.random.default_rng(3)
    docs = {m: _doc(rng.uniform(0, 1, 12)) for m in R.LABELS}
    assert R.encoder_readings_section(docs, {m: [d] for m, d in docs.items()}) is None  # no frozen run
    docs["dp_rlinit_enclr0"] = _doc(rng.uniform(0, 1, 12), group="frozen")
    text = R.write_report(tmp_path, docs, {}, BUDGETS["ci"]).read_text()
    section = text.split("## The encoder, both readings")[1].split("\n## ")[0]
    frozen = next(line for line in section.splitlines() if line.startswith("| DP on SAC's encoder, frozen |"))
    assert frozen.startswith("| DP on SAC's encoder, frozen | 1 |")
    assert "| DRIP (IL) on SAC's encoder, frozen | – | pending" in section  # planned, not yet evaluated
    assert section.count("| DP: f_φ from scratch") == 1


def test_the_full_profiles_sections_state_each_budget_the_recipe_rows_and_the_doubling_check(tmp_path):
    b = BUDGETS["full"]
    rng = np.random.default_rng(4)
    base = rng.uniform(0, 1, 12)
    info = {"k_star": 12, "n_pairs": 47_029}
    docs = {m: _doc(base, train_info={**info, "steps": dict(b.method_steps)[m]}) for m in R.LABELS}
    docs["dql_dqlauthors"] = _doc(np.clip(base + 0.3, 0, 1), group="recipe")
    docs["dp_rlinit_val"] = _doc(base, group="budget")
    text = R.write_report(tmp_path, docs, {}, b).read_text()
    budgets = text.split("## Training budgets")[1].split("\n## ")[0]
    assert "| DP + RL init | 141,440 | 192.4 | the rule, seeds 0 and 1" in budgets
    recipe = text.split("## The critic methods' recipe")[1].split("\n## ")[0]
    assert (
        "| DQL, Diffusion-QL's recipe | 1 |" in recipe
        and "| DRIP (RL), Diffusion-QL's recipe | – | not run" in recipe
    )
    gain = next(line for line in recipe.splitlines() if line.startswith("| DQL, Diffusion-QL's recipe | +"))
    assert gain.endswith("| > |")  # every scene 0.3 better or clipped at 1: the paired CI excludes 0
    doubling = text.split("## The budget at twice its length (val)")[1].split("\n## ")[0]
    assert "not run yet" in doubling
    docs["dp_rlinit_steps282880_val"] = _doc(base, group="budget")
    text = R.write_report(tmp_path, docs, {}, b).read_text()
    doubling = text.split("## The budget at twice its length (val)")[1].split("\n## ")[0]
    assert "| +0.0% [+0.0%, +0.0%] | yes |" in doubling
    assert "## Training budgets" not in R.write_report(tmp_path, docs, {}, BUDGETS["classic"]).read_text()


def test_the_witness_line_says_when_the_witness_file_is_still_incomplete():
    base = np.random.default_rng(5).uniform(0, 1, 12)
    docs = {m: _doc(base) for m in R.LABELS}
    wit = {"per_level": {"normal": {"witnesses": 3, "scenes": 4}}, "complete": False}
    line = R.build_report(docs, {"witnesses": wit}, BUDGETS["classic"]).sections["witnesses"]
    assert "incomplete" in line and "normal 3 / 4" in line
    line = R.build_report(docs, {"witnesses": {**wit, "complete": True}}, BUDGETS["classic"]).sections[
        "witnesses"
    ]
    assert "incomplete" not in line
