"""Hybrid A* next to the search planner, measured side by side in one run (issue 9): median planning time
per scene by level, node expansions per second, the share of Hybrid A*'s time in the env step (arcs and
collision checks), the analytic expansion (its Reeds-Shepp paths' collision checks), the heuristic and
the queue, and the per-node (unbatched) collision-check variant beside the batched one.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/planners.py [--scenes data/scenes/val.json]
        [--per-level 10] [--budget generous|paper_like] [--unbatched-scenes 2] [--unbatched-nodes 40]
        [--levels normal,medium,hard]

Develop and tune on val.json; the test set only for the reported figures. Times are CPU seconds of this
process (``time.process_time``), i.e. time on one core, which other processes sharing the machine do not
inflate much (they still share its caches; the script prints the load average before and after).
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from tqdm.auto import tqdm  # noqa: E402

from drip_lite.planners import GENEROUS_BUDGET, PAPER_LIKE_BUDGET, hybrid_astar_plan, search_plan  # noqa: E402
from drip_lite.scenes import LEVEL_NAMES, load_scenes  # noqa: E402

BUDGETS = {"generous": GENEROUS_BUDGET, "paper_like": PAPER_LIKE_BUDGET}


def pick(scenes, per_level: int, levels: tuple[str, ...] = LEVEL_NAMES) -> list[int]:
    """The first ``per_level`` scenes of each of ``levels`` (bay / parallel alternate in the files),
    levels interleaved so that the per-scene lines of a cut-short run cover every level."""
    by_level = [[i for i, s in enumerate(scenes) if s.level == level][:per_level] for level in levels]
    return [i for group in zip(*by_level, strict=False) for i in group]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenes", default="data/scenes/val.json")
    parser.add_argument("--per-level", type=int, default=10, help="scenes per level")
    parser.add_argument("--budget", choices=sorted(BUDGETS), default="generous")
    parser.add_argument(
        "--unbatched-scenes", type=int, default=2, help="scenes per level for the per-node variant"
    )
    parser.add_argument(
        "--unbatched-nodes", type=int, default=40, help="node expansions per scene, both variants"
    )
    parser.add_argument("--levels", default=",".join(LEVEL_NAMES), help="comma-separated levels to run")
    args = parser.parse_args()
    levels = tuple(args.levels.split(","))
    for level in levels:
        if level not in LEVEL_NAMES:
            raise SystemExit(f"--levels: {level!r} is not a level; expected some of {LEVEL_NAMES}")
    scenes = load_scenes(args.scenes)
    budget = BUDGETS[args.budget]
    picks = pick(scenes, args.per_level, levels)
    print(f"{args.scenes}: {len(picks)} scenes, Hybrid A* budget '{args.budget}' = {budget}")
    print(f"load average before: {os.getloadavg()}")
    hybrid_astar_plan(scenes[picks[0]], replace(budget, max_expansions=2))  # compile the kernels
    search_plan(scenes[picks[0]], beam=2)

    rows = []
    for i in tqdm(picks, desc="planners", unit="scene"):
        t0 = time.process_time()
        sp = search_plan(scenes[i], beam=48, step_fractions=(1.0, 0.4))
        t_search = time.process_time() - t0
        ha = hybrid_astar_plan(scenes[i], budget)
        rows.append((scenes[i].level, sp["success"], t_search, sp["expansions"], ha))
        tqdm.write(
            f"  scene {i:3d} {scenes[i].kind:8s} {scenes[i].level:6s}  "
            f"search {'ok ' if sp['success'] else 'no '}"
            f"{t_search:6.2f}s {sp['expansions']:5d} nodes | HA* {'ok ' if ha['success'] else 'no '}"
            f"{ha['seconds']:6.2f}s {ha['expansions']:5d} nodes ({ha['stop']})"
        )

    print(f"\nplanning time per scene, 1 core ({'search planner: beam 48, step fractions (1.0, 0.4)'})")
    print(
        f"  {'level':8s} {'n':>3s} {'HA* solved':>10s} {'search solved':>13s} {'HA* median':>11s} "
        f"{'search median':>13s} {'ratio':>7s}"
    )
    for level in LEVEL_NAMES:
        sel = [r for r in rows if r[0] == level]
        if not sel:
            continue
        t_ha = np.median([r[4]["seconds"] for r in sel])
        t_sp = np.median([r[2] for r in sel])
        print(
            f"  {level:8s} {len(sel):3d} {sum(r[4]['success'] for r in sel):10d} "
            f"{sum(r[1] for r in sel):13d} "
            f"{t_ha:10.3f}s {t_sp:12.3f}s {t_ha / t_sp:6.2f}x"
        )
    ha_nodes = sum(r[4]["expansions"] for r in rows)
    ha_time = sum(r[4]["seconds"] for r in rows)
    sp_nodes, sp_time = sum(r[3] for r in rows), sum(r[2] for r in rows)
    print("\nnode expansions per second (each expansion steps all its children in one core.step)")
    print(f"  Hybrid A*        {ha_nodes / ha_time:8.1f} /s  ({ha_nodes} in {ha_time:.1f} s)")
    print(f"  search planner   {sp_nodes / sp_time:8.1f} /s  ({sp_nodes} in {sp_time:.1f} s)")
    print(f"  ratio            {ha_nodes / ha_time / (sp_nodes / sp_time):8.2f}x")
    share = {
        k: sum(r[4]["time"][k] for r in rows) / ha_time for k in ("step", "expansion", "heuristic", "queue")
    }
    print("\nHybrid A* time shares: " + ", ".join(f"{k} {v:.1%}" for k, v in share.items()))
    print(
        "  (step = arcs + collision / map-edge checks of the children; expansion = the env's analytic\n"
        "   expansion and its path checks; heuristic = RS lengths, holonomic grid and look-up;\n"
        "   queue = cells, heap, bookkeeping)"
    )

    # the per-node variant: the same search, one core.step (and expansion) per child
    sub = []
    for level in LEVEL_NAMES:
        sub += [i for i in picks if scenes[i].level == level][: args.unbatched_scenes]
    capped = replace(budget, max_expansions=args.unbatched_nodes, max_seconds=float("inf"))
    timing = {True: [0, 0.0, {}], False: [0, 0.0, {}]}
    same = 0
    for i in tqdm(sub, desc="batched vs per-node", unit="scene"):
        plans = {}
        for batched in (True, False):
            r = hybrid_astar_plan(scenes[i], replace(capped, batched=batched))
            timing[batched][0] += r["expansions"]
            timing[batched][1] += r["seconds"]
            for k, v in r["time"].items():
                timing[batched][2][k] = timing[batched][2].get(k, 0.0) + v
            plans[batched] = (r["success"], r["steps"], r["expansions"])
        same += plans[True] == plans[False]
    rate = {b: timing[b][0] / timing[b][1] for b in timing}
    print(
        f"\ncollision checks of a node's children, {len(sub)} scenes, "
        f"<= {args.unbatched_nodes} expansions each"
    )
    for b, label in ((True, "batched (one core.step)"), (False, "per node (a core.step each)")):
        checks = timing[b][2]["step"] + timing[b][2]["expansion"]
        print(
            f"  {label:28s} {rate[b]:8.1f} expansions/s, {1e3 * checks / timing[b][0]:7.2f} ms "
            f"of step + expansion per expansion"
        )
    per = {b: (timing[b][2]["step"] + timing[b][2]["expansion"]) / timing[b][0] for b in timing}
    print(
        f"  ratio                        {rate[True] / rate[False]:8.2f}x expansions/s (a search also pays "
        f"its set-up: cores, holonomic grid), {per[False] / per[True]:.2f}x in the checks alone\n"
        f"  (same success / steps / expansions on {same} of {len(sub)} scenes)"
    )
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
