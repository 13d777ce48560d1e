"""Benchmark: how much the 1 kHz control loop costs next to the physics it drives.

Measures, on the same compiled cell and the same in-contact state:
  raw_steps_per_s   -- bare ``mujoco.mj_step`` (constant torques)
  loop_steps_per_s  -- the compiled UFIC + tank + physics loop alone
  env_steps_per_s   -- physics steps per second through ``WipingEnv.step`` (everything)
  ratio             -- env / raw (1.0 = the controller is free; target >= 0.5)
  realtime_factor   -- simulated seconds per wall second through the environment (target >= 50)

    python scripts/bench_env.py [--surface planar|inclined|curved|all] [--seconds 5] [--repeats 5] [--json]
"""

from __future__ import annotations

import argparse
import copy
import json
import platform
import time

import mujoco
import numpy as np

from tmskills.envs.wiping import WipingEnv


def best_rate(run, steps: int, repeats: int, setup=lambda: None) -> float:
    """Steps per second of the fastest of ``repeats`` runs (the least disturbed by other load)."""
    best = float("inf")
    for _ in range(repeats):
        setup()
        t0 = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - t0)
    return steps / best


def bench_surface(surface: str, seconds: float, repeats: int = 5) -> dict:
    env = WipingEnv(surface=surface, friction=0.4)
    env.reset(seed=0)
    slide = np.array([0, 0.0003, 0, 0, 0, 0, 0, 0.0])
    for _ in range(100):  # settle into sliding contact (and compile the loop)
        env.step(slide)
    n_env = max(int(seconds / env.control_period_s), 10)
    physics_steps = n_env * env.substeps

    start = copy.copy(env.data)  # the same in-contact state for every measurement

    def raw_steps():
        data = copy.copy(start)
        for _ in range(physics_steps):
            mujoco.mj_step(env.model, data)

    ctl = env.controller
    ref = env._reference_slice(np.zeros(8))
    force = np.full(env.substeps, ref[3])

    def loop_steps():
        data = copy.copy(start)
        for _ in range(n_env):
            ctl.run(data, ref[0], ref[1], ref[2], force)

    def env_steps():
        for _ in range(n_env):
            env.step(slide)

    raw = best_rate(raw_steps, physics_steps, repeats)
    loop = best_rate(loop_steps, physics_steps, repeats)
    full = best_rate(env_steps, physics_steps, repeats, setup=lambda: env.reset(seed=0))
    dt = float(env.model.opt.timestep)
    return {"surface": surface, "raw_steps_per_s": raw, "loop_steps_per_s": loop,
            "env_steps_per_s": full, "ratio": full / raw, "realtime_factor": full * dt}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--surface", default="planar", help="planar, inclined, curved or all")
    p.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per measurement")
    p.add_argument("--repeats", type=int, default=5, help="measurements per figure (the fastest counts)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args()
    names = ["planar", "inclined", "curved"] if args.surface == "all" else [args.surface]
    rows = [bench_surface(name, args.seconds, args.repeats) for name in names]
    if args.json:
        result = dict(rows[0]) if len(rows) == 1 else {"surfaces": rows, **rows[0]}
        result["machine"] = platform.processor() or platform.machine()
        print(json.dumps(result))
        return
    print(f"{'surface':>9} {'raw mj_step/s':>14} {'loop/s':>10} {'env/s':>10} {'ratio':>6} {'x real time':>12}")
    for r in rows:
        print(f"{r['surface']:>9} {r['raw_steps_per_s']:>14,.0f} {r['loop_steps_per_s']:>10,.0f} "
              f"{r['env_steps_per_s']:>10,.0f} {r['ratio']:>6.2f} {r['realtime_factor']:>12.1f}")


if __name__ == "__main__":
    main()
