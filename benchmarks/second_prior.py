"""Table II's imitation rows rebuilt on a second SAC prior: does the ordering against the prior hold?

    PYTHONPATH=. OMP_NUM_THREADS=1 .venv/bin/python benchmarks/second_prior.py \
        [--prior data/checkpoints/levers/sac_seed0_near.pt] [--root build/prior_seed0_near] \
        [--out data/results/prior_seed0_near]

The shipped tables refine one prior (``data/checkpoints/sac.pt``: seed 1 of the near-field configuration,
the networks of its best validation check). This script runs the pipeline's own stages
(:mod:`drip_lite.pipeline`: rollouts by ``load_or_collect``, ``stage_evaluate`` with the headline plan's runs)
under another root whose ``checkpoints/sac.pt`` is ``--prior``, for ``--methods`` (default: DP, prior init
only and DRIP (IL), under a minute each, and DRIP (RL), ~3 min; DQL's ~9 min runs are left out), three
training seeds each, every test scene x 10 trials. The result documents (each carrying its spec, with the
content hashes of that prior and its rollouts) are copied to ``--out``; notebook 07 compares them with the
prior's own test row (``data/results/sac_levers/seed{0,1}_near_test.json``, notebook 10).

Two second priors are shipped: ``prior_seed1_near`` (``--prior .../sac_seed1_near.pt --root
build/prior_seed1_near --out data/results/prior_seed1_near``: seed 1's last networks) from this script, and
``prior_seed0_near``, near-field seed 0's last networks, which were the shipped prior until the swap: its
documents are the pipeline's own headline results of that time (commit 9713495, ``git show
9713495:data/results/drip_il.json``), made under the main root; their spec names that prior's and its
rollouts' hashes. On one core: rollouts 1 min, an IL run with its evaluation ~45 s, a DRIP (RL) run ~3 min."""

from __future__ import annotations

import argparse
import os
import shutil
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

from drip_lite import pipeline as P  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
METHODS = ("dp", "prior_init_only", "drip_il", "drip_rl")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--prior", default=str(ROOT / "data/checkpoints/levers/sac_seed0_near.pt"))
    ap.add_argument("--root", default=str(ROOT / "build/prior_seed0_near"))
    ap.add_argument("--out", default=str(ROOT / "data/results/prior_seed0_near"))
    ap.add_argument("--methods", nargs="+", default=list(METHODS), help="headline methods to rerun")
    args = ap.parse_args()
    torch.set_num_threads(1)
    paths = P.Paths(Path(args.root).resolve())
    paths.sac.parent.mkdir(parents=True, exist_ok=True)
    if not paths.sac.exists() or paths.sac.read_bytes() != Path(args.prior).read_bytes():
        shutil.copyfile(args.prior, paths.sac)
    scene_files = P.scene_paths("classic")
    data = P.stage_rollouts("classic", paths, scene_files["train"])
    fp = P.data_fingerprint(paths)
    timer = P.Timer()
    runs = [
        e
        for e in P.experiment_plan("classic")
        if e.group == "headline" and e.train is not None and e.train.method in args.methods
    ]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for ev in runs:
        t0 = time.perf_counter()
        doc = P.stage_evaluate(ev, "classic", paths, data, fp, scene_files, "cpu", timer, progress=False)
        shutil.copyfile(paths.results / f"{ev.name}.json", out / f"{ev.name}.json")
        sr = doc["success_rate"]
        print(
            f"{ev.name:22s} "
            + " / ".join(f"{100 * sr[k]:.1f}" for k in ("normal", "medium", "hard", "overall"))
            + f"  ({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )


if __name__ == "__main__":
    main()
