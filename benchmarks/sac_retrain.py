"""Does `train-sac --profile full` rebuild the shipped prior, and in how long? (issue 7's 45-minute goal)

    OMP_NUM_THREADS=1 .venv/bin/python -m drip_lite train-sac --profile full --out build/sac_full_retrain.pt
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/sac_retrain.py --retrained build/sac_full_retrain.pt \
        --json data/results/sac_retrain.json

Compares the retrained checkpoint with the shipped ``data/checkpoints/sac.pt`` tensor by tensor (encoder,
actor, critics), the training log row by row (every logged quantity but the wall clock) and the written
validation check, and prints both runs' wall times: the shipped one was trained on another machine, so its
time says little about this one's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from datetime import date
from pathlib import Path

import torch

from drip_lite.checkpoints import load_checkpoint
from drip_lite.sac import sac_config, same_config


def differing_tensors(a: dict, b: dict) -> list[str]:
    """Names of the tensors of state dicts ``a`` and ``b`` that differ in any bit (or exist in one only)."""
    names = sorted(set(a) | set(b))
    return [n for n in names if n not in a or n not in b or not torch.equal(a[n], b[n])]


def without_clock(row: dict) -> dict:
    return {k: v for k, v in row.items() if k != "wall_s"}


def compare(retrained: dict, shipped: dict) -> dict:
    """What is equal between two SAC checkpoint dicts, and their wall times [s]."""
    tensors = {
        part: differing_tensors(retrained[part], shipped[part]) for part in ("encoder", "actor", "critic")
    }
    rows_a = [without_clock(r) for r in retrained["log"]]
    rows_b = [without_clock(r) for r in shipped["log"]]
    sel_a, sel_b = retrained.get("selected"), shipped.get("selected")
    return {
        "retrained_config_is_full_profile": same_config(retrained["config"], sac_config("full")),
        "shipped_config_is_full_profile": same_config(shipped["config"], sac_config("full")),
        "differing_tensors": tensors,
        "tensors_equal": not any(tensors.values()),
        "log_rows": [len(rows_a), len(rows_b)],
        "log_rows_equal": sum(x == y for x, y in zip(rows_a, rows_b, strict=False)),
        "selected_equal": (
            sel_a is not None and sel_b is not None and without_clock(sel_a) == without_clock(sel_b)
        ),
        "selected_env_steps": [None if s is None else s["env_steps"] for s in (sel_a, sel_b)],
        "wall_s": {"retrained": retrained["wall_s"], "shipped": shipped["wall_s"]},
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--retrained", required=True, help="checkpoint written by train-sac --profile full")
    ap.add_argument("--shipped", default="data/checkpoints/sac.pt")
    ap.add_argument("--json", help="write the comparison here")
    args = ap.parse_args()
    a, b = (load_checkpoint(p, kinds=("sac",)) for p in (args.retrained, args.shipped))
    out = compare(a, b)
    print(f"{args.retrained} against {args.shipped}")
    print(
        f"  configs are sac_config('full'): {out['retrained_config_is_full_profile']}, "
        f"{out['shipped_config_is_full_profile']}"
    )
    print(f"  tensors equal bit for bit: {out['tensors_equal']} (differing: {out['differing_tensors']})")
    print(f"  training log rows equal but the clock: {out['log_rows_equal']} of {out['log_rows']}")
    print(f"  written check equal: {out['selected_equal']} (env steps {out['selected_env_steps']})")
    w = out["wall_s"]
    print(
        f"  wall time: retrained {w['retrained'] / 60:.1f} min here, "
        f"shipped {w['shipped'] / 60:.1f} min on its machine"
    )
    if args.json:
        out.update(
            retrained=args.retrained,
            shipped=args.shipped,
            date=date.today().isoformat(),
            machine=f"{platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}",
        )
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
