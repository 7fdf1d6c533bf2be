"""Parking-env throughput, one core, measured side by side in one run (issue 4 goals).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/env.py [--scenes FILE] [--seconds S]

Prints batched N = 256 env steps/s with the full observation (expansion off / tried at every step),
the single-env step time without expansion, and highway-env's parking-v0 steps/s if it is installed
(``.venv/bin/pip install highway-env``; not a project dependency). Each drip_lite figure is measured
with the compiled geometry kernels (the default, ``EnvConfig.geometry_kernel = "numba"``) and, next to
it in the same run, with the numpy array programs (``"numpy"``); both give identical episodes.
Goals: >= 20,000 steps/s (expansion off), >= 2,000 (expansion on), <= 0.5 ms per single-env step.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from drip_lite.env import EnvConfig, ParkingEnv, make_vector_env, resolve_scenes  # noqa: E402


def batched_steps_per_s(
    scenes, n_envs: int, expansion: bool, seconds: float, kernel: str = "numba"
) -> tuple[float, dict]:
    config = EnvConfig(geometry_kernel=kernel)
    env = make_vector_env(n_envs, scenes=scenes, seed=0, analytic_expansion=expansion, config=config)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(64, n_envs, 2))
    ended = 0
    for t in range(3):  # warm-up
        env.step(actions[t])
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, term, trunc, _ = env.step(actions[steps % 64])
        ended += int((term | trunc).sum())
        steps += 1
    dt = time.perf_counter() - t0
    return steps * n_envs / dt, {"batched steps": steps, "episodes ended": ended}


def breakdown_ms(scenes, n_envs: int, expansion: bool, repeats: int = 20) -> dict[str, float]:
    """Milliseconds per batched call of the core's dynamics + collision (+ expansion) and of the
    observation (geometry.rasterize_bev + cast_lidar + target), measured separately."""
    env = make_vector_env(n_envs, scenes=scenes, seed=0, analytic_expansion=expansion)
    env.reset(seed=0)
    core = env.core
    rng = np.random.default_rng(1)
    step_s = obs_s = 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        core.step(rng.uniform(-1, 1, size=(n_envs, 2)))
        t1 = time.perf_counter()
        core.observe()
        t2 = time.perf_counter()
        step_s, obs_s = step_s + t1 - t0, obs_s + t2 - t1
        ended = np.flatnonzero(core.status != 0)
        core.reset(ended, rng.integers(len(scenes), size=ended.size))
    return {"step": step_s / repeats * 1e3, "observe": obs_s / repeats * 1e3}


def single_step_ms(scenes, seconds: float, kernel: str = "numba") -> float:
    env = ParkingEnv(scenes=scenes, analytic_expansion=False, config=EnvConfig(geometry_kernel=kernel))
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(256, 2))
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, term, trunc, _ = env.step(actions[n % 256])
        if term or trunc:
            env.reset()
        n += 1
    return (time.perf_counter() - t0) / n * 1e3


def highway_env_steps_per_s(seconds: float) -> float | None:
    try:
        import gymnasium
        import highway_env  # noqa: F401
    except ImportError:
        return None
    env = gymnasium.make("parking-v0")
    env.reset(seed=0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
        n += 1
    return n / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenes", default=None, help="scene file (default: data/scenes/train.json)")
    parser.add_argument("--seconds", type=float, default=5.0, help="time per measurement [s]")
    parser.add_argument("--n-envs", type=int, default=256)
    args = parser.parse_args()
    scenes = resolve_scenes(args.scenes)
    n = args.n_envs
    single_step_ms(scenes, 0.2)  # compile (or load) the kernels before timing anything
    off, off_stats = batched_steps_per_s(scenes, n, False, args.seconds)
    off_np, _ = batched_steps_per_s(scenes, n, False, args.seconds, kernel="numpy")
    on, on_stats = batched_steps_per_s(scenes, n, True, args.seconds)
    on_np, _ = batched_steps_per_s(scenes, n, True, args.seconds, kernel="numpy")
    single = single_step_ms(scenes, args.seconds)
    single_np = single_step_ms(scenes, args.seconds, kernel="numpy")
    parts_off = breakdown_ms(scenes, n, False)
    parts_on = breakdown_ms(scenes, n, True)
    hw = highway_env_steps_per_s(args.seconds)
    print(
        f"parking env, 1 core (OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS']}), {len(scenes)} scenes, "
        f"random actions, full observation (bev 32x32, lidar 36, target 6)"
    )
    print(f"  batched N={n}, expansion off      {off:10,.0f} env steps/s   (goal >= 20,000)  {off_stats}")
    print(f"  batched N={n}, expansion every step {on:8,.0f} env steps/s   (goal >= 2,000)   {on_stats}")
    print(f"    same, numpy geometry kernels: expansion off {off_np:,.0f}, expansion every step {on_np:,.0f}")
    print(
        f"  where the time goes, ms per batched call (N={n}): dynamics+collision {parts_off['step']:.1f}, "
        f"with expansion {parts_on['step']:.1f}; observation (bev+lidar+target) {parts_off['observe']:.1f}"
    )
    print(f"  single env, expansion off         {single:10.3f} ms/step       (goal <= 0.5 ms)")
    print(f"    same with numpy geometry kernels {single_np:9.3f} ms/step")
    if hw is None:
        print("  highway-env parking-v0            not installed")
    else:
        print(f"  highway-env parking-v0 (1 env)    {hw:10,.0f} env steps/s")
        print(f"  ratio batched (expansion off) / highway-env   {off / hw:8.1f}x")
        print(f"  ratio batched (expansion on) / highway-env    {on / hw:8.1f}x")


if __name__ == "__main__":
    main()
