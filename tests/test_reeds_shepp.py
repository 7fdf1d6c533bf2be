"""Tests of drip_lite.reeds_shepp: every word lands, property tests, degenerate input, and a
cross-check of shortest_length against an independent implementation from PyPI (rsplan)."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drip_lite import reeds_shepp as rs

SEED = 20260512
PROPERTY = settings(max_examples=150, deadline=None, derandomize=True)

coord = st.floats(-12.0, 12.0, allow_nan=False)  # [m]
heading = st.floats(-math.pi, math.pi, allow_nan=False)  # [rad]
pose = st.tuples(coord, coord, heading)
radius = st.floats(0.5, 6.0)  # [m]


def random_poses(rng: np.random.Generator, n: int, extent: float = 12.0) -> np.ndarray:
    return np.column_stack([rng.uniform(-extent, extent, (n, 2)), rng.uniform(-math.pi, math.pi, n)])


def pose_error(a, b) -> float:
    """Largest of |Δx|, |Δy| [m] and the wrapped |Δθ| [rad]."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    d[..., 2] = (d[..., 2] + math.pi) % (2 * math.pi) - math.pi
    return float(np.abs(d).max())


def rigid_motion(poses: np.ndarray, dx: float, dy: float, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    out = np.array(poses, dtype=float)
    out[..., 0] = c * poses[..., 0] - s * poses[..., 1] + dx
    out[..., 1] = s * poses[..., 0] + c * poses[..., 1] + dy
    out[..., 2] = poses[..., 2] + angle
    return out


DEGENERATE = [
    ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),  # identical poses
    ((1.0, -2.0, 0.7), (1.0, -2.0, 0.7)),
    ((0.0, 0.0, 0.0), (1e-9, 0.0, 0.0)),  # offsets of 1e-9
    ((0.0, 0.0, 0.0), (0.0, 1e-9, 0.0)),
    ((0.0, 0.0, 0.0), (0.0, 0.0, 1e-9)),
    ((3.0, 4.0, 1.0), (3.0 + 1e-9, 4.0 - 1e-9, 1.0 + 1e-9)),
    ((0.0, 0.0, math.pi), (0.0, 0.0, -math.pi)),  # headings ±π: the same pose
    ((0.0, 0.0, math.pi), (5.0, 0.0, -math.pi)),
    ((0.0, 0.0, -math.pi), (-5.0, 1.0, math.pi)),
    ((0.0, 0.0, 0.0), (0.0, 0.0, math.pi)),  # rotations in place
    ((0.0, 0.0, 0.0), (0.0, 0.0, -math.pi)),
    ((0.0, 0.0, 0.0), (0.0, 0.0, math.pi / 2)),
    ((2.0, 1.0, 0.3), (2.0, 1.0, 0.3 - 2.0)),
    ((0.0, 0.0, 0.0), (4.0, 0.0, 0.0)),  # exactly straight ahead / behind / beside
    ((0.0, 0.0, 0.0), (-4.0, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (0.0, 2.0, math.pi)),  # a U-turn of exactly π on the circle
    ((0.0, 0.0, 0.0), (1.0, 1.0, math.pi / 2)),  # a quarter circle
]


# --- every formula reaches the goal --------------------------------------------------------


def candidates(impl: str, goals: np.ndarray):
    """(segments (N, 44, 5) [R], valid (N, 44), evaluations) of goals (N, 3) seen from the origin."""
    if impl == "numpy":
        segs, valid = rs._candidates_numpy(goals[:, 0], goals[:, 1], goals[:, 2])
        return segs, valid, rs.EVALUATIONS
    segs, kinds, valid = rs.candidates(np.zeros(3), goals, 1.0)
    assert kinds.tolist() == [list(ev.kinds) + [rs._S] * (5 - len(ev.kinds)) for ev in rs.KERNEL_SLOTS]
    return segs, valid, rs.KERNEL_SLOTS


def word_of(kinds, segs) -> str:
    return "".join(f"{rs.KINDS[k]}{'+' if x > 0 else '-'}" for k, x in zip(kinds, segs, strict=False))


@pytest.mark.parametrize("impl", ["numpy", "kernel"])
def test_all_44_evaluations_cover_the_48_words(impl):
    rng = np.random.default_rng(SEED)
    segs, valid, evaluations = candidates(impl, random_poses(rng, 4000, extent=8.0))
    words = set()
    for j, ev in enumerate(evaluations):
        for i in np.flatnonzero(valid[:, j]):
            s = segs[i, j, : len(ev.kinds)]
            if np.all(np.abs(s) > 1e-6):
                words.add(word_of(ev.kinds, s))
    assert len(evaluations) == 44
    assert len(words) == 48, sorted(words)


@pytest.mark.parametrize("impl", ["numpy", "kernel"])
def test_every_valid_evaluation_lands_on_its_goal(impl):
    rng = np.random.default_rng(SEED)
    goals = random_poses(rng, 3000, extent=8.0)  # unit radius: goals within 8 R
    segs, valid, evaluations = candidates(impl, goals)
    for j, ev in enumerate(evaluations):
        rows = np.flatnonzero(valid[:, j])
        assert rows.size > 10, f"evaluation {j} ({ev.formula.__name__}) was never valid"
        for i in rows[:60]:
            path = rs.Path(
                tuple((rs.KINDS[k], float(x)) for k, x in zip(ev.kinds, segs[i, j], strict=False)), 1.0
            )
            assert pose_error(path.end([0.0, 0.0, 0.0]), goals[i]) < 1e-9, (j, ev, goals[i])


def test_batched_candidates_land_from_any_start_and_match_all_paths():
    rng = np.random.default_rng(SEED)
    start, goal, r = random_poses(rng, 300).reshape(3, 100, 3), random_poses(rng, 300).reshape(3, 100, 3), 2.2
    segs, kinds, valid = rs.candidates(start, goal, r)
    assert segs.shape == (3, 100, 44, 5) and valid.shape == (3, 100, 44) and kinds.shape == (44, 5)
    for i, j in zip(*np.nonzero(valid.any(axis=-1)), strict=True):
        rows = np.flatnonzero(valid[i, j])
        for q in rows:
            path = rs.Path(
                tuple((rs.KINDS[k], float(x)) for k, x in zip(kinds[q], segs[i, j, q], strict=True)), r
            )
            assert pose_error(path.end(start[i, j]), goal[i, j]) < 1e-9
        best = min(np.abs(segs[i, j, rows]).sum(axis=-1))
        assert best == pytest.approx(rs.all_paths(start[i, j], goal[i, j], r)[0].length, abs=1e-9)


def lattice_goals() -> np.ndarray:
    """Goals on an integer grid with headings in steps of π/4: at R = 1 they sit exactly on the
    existence boundaries of the formulas (ρ = 2, ρ = 4, arcs of 0, π/2, π)."""
    grid = [(x, y, k * math.pi / 4) for x in range(-4, 5) for y in range(-4, 5) for k in range(-4, 5)]
    return np.array(grid, dtype=float)


def cut_goals(rng: np.random.Generator, n: int) -> np.ndarray:
    """Goals seen from the origin with headings on or within rounding of the cuts at 0 and ±π,
    where wrapped arcs flip between 0 and 2π or between π and -π."""
    near = [0.0, 1e-15, -1e-15, -1e-13, -1e-10, math.pi, -math.pi, math.pi - 1e-15, -math.pi + 1e-15]
    return np.column_stack([rng.uniform(-6.0, 6.0, (n, 2)), rng.choice(near, n)])


@pytest.mark.parametrize("max_gear_changes", [None, 0, 1, 2])
def test_kernel_agrees_with_the_numpy_version(max_gear_changes):
    # the kernel prunes words by lower bounds; the numpy version evaluates all of them
    rng = np.random.default_rng(SEED)
    special = np.concatenate([lattice_goals(), cut_goals(rng, 2000)])
    start = np.concatenate([random_poses(rng, 20_000), np.zeros_like(special)])
    goal = np.concatenate([random_poses(rng, 20_000), special])
    for r in (1.0, 2.5):
        fast = rs.shortest_length(start, goal, r, max_gear_changes)
        slow = rs._shortest_length_numpy(start, goal, r, max_gear_changes)
        np.testing.assert_array_equal(np.isinf(fast), np.isinf(slow))
        finite = np.isfinite(slow)
        np.testing.assert_allclose(fast[finite], slow[finite], rtol=0, atol=1e-9)


# --- paths, sampling and their properties ------------------------------------------------


@PROPERTY
@given(pose, pose, radius, st.floats(0.05, 1.0))
def test_sampled_path_ends_exactly_at_goal(start, goal, r, step):
    path = rs.shortest_path(start, goal, r)
    poses = rs.sample(path, start, step)
    assert pose_error(poses[0], start) == 0.0
    assert pose_error(poses[-1], goal) < 1e-9
    assert np.all(poses[:, 2] > -math.pi) and np.all(poses[:, 2] <= math.pi)


@PROPERTY
@given(pose, pose, radius)
def test_segment_lengths_sum_to_length(start, goal, r):
    paths = rs.all_paths(start, goal, r)
    assert paths, "no Reeds-Shepp word found"
    for path in paths:
        assert path.length == pytest.approx(sum(abs(s) for _, s in path.segments), abs=1e-12)
        assert path.length >= 0.0
    lengths = [p.length for p in paths]
    assert lengths == sorted(lengths)
    assert paths[0].length == pytest.approx(float(rs.shortest_length(start, goal, r)), abs=1e-9)


@PROPERTY
@given(pose, pose, radius, st.floats(0.05, 1.0))
def test_consecutive_samples_are_kinematically_feasible(start, goal, r, step):
    path = rs.shortest_path(start, goal, r)
    poses = rs.sample(path, start, step)
    chord = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    dtheta = np.abs((np.diff(poses[:, 2]) + math.pi) % (2 * math.pi) - math.pi)
    assert np.all(chord <= step + 1e-9)  # a chord is never longer than its arc
    assert np.all(dtheta <= step / r + 1e-9)  # an arc of radius r turns by arc / r
    # every step is one motion of the car: straight (dθ = 0), or an arc of radius r whose
    # chord is 2 r sin(dθ / 2)
    straight = dtheta < 1e-12
    assert np.allclose(chord[~straight], 2 * r * np.sin(dtheta[~straight] / 2), rtol=0, atol=1e-9)


def test_sample_spacing_matches_the_arc_length():
    path = rs.Path((("L", 2.0), ("S", -1.5), ("R", 0.75)), radius=2.0)
    poses = rs.sample(path, (0.0, 0.0, 0.0), 0.5)
    assert len(poses) == 1 + 4 + 3 + 2  # ceil(2/0.5), ceil(1.5/0.5), ceil(0.75/0.5)
    assert pose_error(poses[-1], path.end((0.0, 0.0, 0.0))) < 1e-12


@PROPERTY
@given(pose, pose, radius, st.floats(-20, 20), st.floats(-20, 20), st.floats(-4, 4))
def test_length_is_invariant_under_a_rigid_motion(start, goal, r, dx, dy, angle):
    both = np.array([start, goal])
    moved = rigid_motion(both, dx, dy, angle)
    a = rs.shortest_length(both[0], both[1], r)
    b = rs.shortest_length(moved[0], moved[1], r)
    assert float(a) == pytest.approx(float(b), abs=1e-9)


@PROPERTY
@given(pose, pose, radius)
def test_reversing_the_path_gives_the_same_length(start, goal, r):
    forward = rs.shortest_path(start, goal, r)
    back = rs.shortest_path(goal, start, r)
    assert forward.length == pytest.approx(back.length, abs=1e-9)
    # the forward path driven backwards, in reverse order, is a path from goal to start
    reversed_path = rs.Path(tuple((k, -s) for k, s in reversed(forward.segments)), r)
    assert pose_error(reversed_path.end(goal), start) < 1e-9


def test_triangle_inequality_over_random_triples():
    rng = np.random.default_rng(SEED)
    a, b, c = (random_poses(rng, 3000) for _ in range(3))
    r = 2.0
    ab, bc, ac = rs.shortest_length(a, b, r), rs.shortest_length(b, c, r), rs.shortest_length(a, c, r)
    assert np.all(ac <= ab + bc + 1e-9)


def test_length_scales_with_the_radius():
    rng = np.random.default_rng(SEED)
    start, goal = random_poses(rng, 2000), random_poses(rng, 2000)
    for k in (0.5, 3.0):
        scaled_start, scaled_goal = start.copy(), goal.copy()
        scaled_start[:, :2] *= k
        scaled_goal[:, :2] *= k
        np.testing.assert_allclose(
            rs.shortest_length(scaled_start, scaled_goal, 1.7 * k),
            k * rs.shortest_length(start, goal, 1.7),
            rtol=1e-12,
            atol=1e-9,
        )


def test_length_is_bounded_below_by_distance_and_turn():
    rng = np.random.default_rng(SEED)
    start, goal = random_poses(rng, 2000), random_poses(rng, 2000)
    r = 1.5
    length = rs.shortest_length(start, goal, r)
    dist = np.hypot(*(goal[:, :2] - start[:, :2]).T)
    turn = np.abs((goal[:, 2] - start[:, 2] + math.pi) % (2 * math.pi) - math.pi)
    assert np.all(length >= dist - 1e-9)
    assert np.all(length >= r * turn - 1e-9)


def test_headings_are_taken_modulo_two_pi():
    rng = np.random.default_rng(SEED)
    start, goal = random_poses(rng, 500), random_poses(rng, 500)
    base = rs.shortest_length(start, goal, 2.0)
    for k in (1, -1, 3, 50):
        turned_start, turned_goal = start.copy(), goal.copy()
        turned_start[:, 2] += 2 * math.pi * k
        turned_goal[:, 2] -= 2 * math.pi * (k + 1)
        np.testing.assert_allclose(rs.shortest_length(turned_start, turned_goal, 2.0), base, atol=1e-9)


def test_batched_shapes_broadcast():
    rng = np.random.default_rng(SEED)
    goals = random_poses(rng, 12).reshape(3, 4, 3)
    out = rs.shortest_length(np.zeros(3), goals, 1.0)
    assert out.shape == (3, 4)
    assert rs.shortest_length(np.zeros(3), goals[0, 0], 1.0).shape == ()
    assert out[1, 2] == pytest.approx(float(rs.shortest_length((0, 0, 0), goals[1, 2], 1.0)), abs=0)


# --- gear changes --------------------------------------------------------------------------


@PROPERTY
@given(pose, pose, radius, st.integers(0, 2))
def test_gear_limited_query_is_the_shortest_qualifying_word(start, goal, r, n):
    paths = rs.all_paths(start, goal, r)
    qualifying = [p for p in paths if p.gear_changes <= n]
    best = rs.shortest_path(start, goal, r, max_gear_changes=n)
    batched = float(rs.shortest_length(start, goal, r, max_gear_changes=n))
    if not qualifying:
        assert best is None and batched == math.inf
    else:
        assert best.gear_changes <= n
        assert best.length == pytest.approx(qualifying[0].length, abs=1e-12)
        assert batched == pytest.approx(best.length, abs=1e-9)
        assert best.length >= paths[0].length


def test_gear_changes_counts_cusps():
    assert rs.Path((("L", 1.0), ("S", 2.0), ("R", 1.0)), 1.0).gear_changes == 0
    assert rs.Path((("L", 1.0), ("R", -1.0), ("L", 1.0)), 1.0).gear_changes == 2
    assert rs.Path((("L", -1.0), ("R", -1.0), ("S", 3.0)), 1.0).gear_changes == 1
    assert rs.Path((), 1.0).gear_changes == 0
    assert rs.Path((("L", 1.0), ("S", 0.0), ("R", 1.0)), 1.0).gear_changes == 0


def test_straight_ahead_and_behind_is_a_straight_segment():
    for x in (0.3, 4.0, -2.5):
        path = rs.shortest_path((1.0, 1.0, 0.5), (1.0 + x * math.cos(0.5), 1.0 + x * math.sin(0.5), 0.5), 2.0)
        assert path.length == pytest.approx(abs(x), abs=1e-12)
        assert path.segments == (("S", pytest.approx(x, abs=1e-12)),)


def test_every_pose_has_a_path_with_two_gear_changes_at_most():
    rng = np.random.default_rng(SEED)
    start, goal = random_poses(rng, 2000), random_poses(rng, 2000)
    two = rs.shortest_length(start, goal, 2.0, max_gear_changes=2)
    np.testing.assert_allclose(two, rs.shortest_length(start, goal, 2.0), atol=1e-12)  # R&S: <= 2 cusps
    one = rs.shortest_length(start, goal, 2.0, max_gear_changes=1)
    assert np.all(one >= two - 1e-12)
    assert np.any(one > two + 1e-6)  # the one-cusp restriction binds somewhere


# --- degenerate and invalid input ----------------------------------------------------------


@pytest.mark.parametrize("start,goal", DEGENERATE)
def test_degenerate_poses_give_a_path_that_lands(start, goal):
    length = float(rs.shortest_length(start, goal, 1.3))
    path = rs.shortest_path(start, goal, 1.3)
    assert math.isfinite(length) and length == pytest.approx(path.length, abs=1e-9)
    assert pose_error(rs.sample(path, start, 0.1)[-1], goal) < 1e-9


def test_identical_poses_have_length_zero():
    assert float(rs.shortest_length((1.0, 2.0, 3.0), (1.0, 2.0, 3.0), 2.0)) == 0.0
    path = rs.shortest_path((1.0, 2.0, 3.0), (1.0, 2.0, 3.0), 2.0)
    assert path.length == 0.0 and path.segments == ()
    assert rs.sample(path, (1.0, 2.0, 3.0), 0.1).shape == (1, 3)


def test_rotation_in_place_by_pi_has_the_known_length():
    # any path turns by at least |Δθ| R = π R, and C|C|C with arcs (π/3, -π/3, π/3) turns on
    # the spot by π with exactly that length, so the optimum is π R
    length = float(rs.shortest_length((0.0, 0.0, 0.0), (0.0, 0.0, math.pi), 1.0))
    assert length == pytest.approx(math.pi, abs=1e-9)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("where", ["start", "goal"])
def test_non_finite_pose_is_refused_with_a_message(bad, where):
    p = [0.0, 1.0, bad]
    args = (p, (0.0, 0.0, 0.0)) if where == "start" else ((0.0, 0.0, 0.0), p)
    for fn in (rs.shortest_length, rs.shortest_path, rs.all_paths):
        with pytest.raises(ValueError, match=where):
            fn(*args, 1.0)


@pytest.mark.parametrize("r", [0.0, -1.0, math.nan, math.inf])
def test_bad_radius_is_refused_with_a_message(r):
    for fn in (rs.shortest_length, rs.shortest_path, rs.all_paths):
        with pytest.raises(ValueError, match="radius"):
            fn((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), r)


def test_bad_shapes_and_steps_are_refused():
    with pytest.raises(ValueError, match="goal"):
        rs.shortest_length((0.0, 0.0, 0.0), (1.0, 0.0), 1.0)
    with pytest.raises(ValueError, match="start"):
        rs.shortest_path(np.zeros((2, 3)), (1.0, 0.0, 0.0), 1.0)
    path = rs.shortest_path((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 1.0)
    for step in (0.0, -0.1, math.nan):
        with pytest.raises(ValueError, match="step"):
            rs.sample(path, (0.0, 0.0, 0.0), step)


# --- cross-check against an independent implementation ------------------------------------


def _rsplan_planner():
    """rsplan's planner module (the `reference` extra). Missing, the oracle test skips on a laptop but fails
    in CI (CI=true), where the Makefile installs the extra: a cross-check must not vanish quietly there."""
    try:
        import rsplan.planner as planner
    except ImportError:
        message = "rsplan not installed (`pip install -e .[reference]`): the Reeds-Shepp oracle cannot run"
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(message + " and CI is set", pytrace=False)
        pytest.skip(message)
    return planner


def reference_length(start, goal, r: float) -> float:
    """Shortest length [m] from rsplan (pure Python, metres and radians like ours)."""
    planner = _rsplan_planner()
    paths = planner._solve_path(tuple(map(float, start)), tuple(map(float, goal)), r, 1.0)
    return min(p.total_length for p in paths)


def test_shortest_length_agrees_with_rsplan_on_random_and_degenerate_poses():
    _rsplan_planner()
    rng = np.random.default_rng(SEED)
    n, r = 10_000, 2.5
    start, goal = random_poses(rng, n), random_poses(rng, n)
    special = np.concatenate([lattice_goals(), cut_goals(rng, 500)])
    special[:, :2] *= r  # the lattice sits on the formulas' boundaries at this radius
    start = np.concatenate([start, [s for s, _ in DEGENERATE], np.zeros_like(special)])
    goal = np.concatenate([goal, [g for _, g in DEGENERATE], special])
    ours = rs.shortest_length(start, goal, r)
    ref = np.array([reference_length(a, b, r) for a, b in zip(start, goal, strict=True)])
    diff = np.abs(ours - ref)
    bad = np.flatnonzero(diff > 1e-9)
    assert bad.size == 0, f"{bad.size} of {len(ref)} disagree, e.g. {start[bad[:3]]} -> {goal[bad[:3]]}"
