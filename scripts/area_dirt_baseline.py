"""WipeDirt-v1: the area planner's dirt-map policy beside the dirt-blind zigzag baseline.

    python scripts/area_dirt_baseline.py [--episodes 10] [--json]

Both are scripted (:class:`tmskills.area.dirt_policy.DirtPlanPolicy`,
:class:`tmskills.tasks.policies.ZigzagPolicy`) and run the same seeds; per policy: mean
return, cleaned fraction, success rate (95 % clean), steps, energy drawn (J) and energy per
cleaned cm^2 (mJ).
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np

import tmskills  # noqa: F401  (registers the environments)
from tmskills.area.dirt_policy import DirtPlanPolicy
from tmskills.tasks.policies import ZigzagPolicy, run_episode


def evaluate(policy, episodes: int, env_id: str) -> dict:
    env = gym.make(env_id)
    rows = []
    for seed in range(episodes):
        r = run_episode(env, policy, seed)
        last = r["last_info"]
        rows.append(
            {
                "return": r["return"],
                "cleaned": last["cleaned_fraction"],
                "steps": r["steps"],
                "success": bool(last["is_success"]),
                "energy_j": last["energy_total"],
                "mj_per_cm2": 1e3 * last["energy_total"] / max(last["cleaned_cm2"], 1e-9),
            }
        )
    env.close()
    return {k: float(np.mean([row[k] for row in rows])) for k in rows[0]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--env", default="tmskills/WipeDirt-v1")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    result = {p.name: evaluate(p, args.episodes, args.env) for p in (ZigzagPolicy(), DirtPlanPolicy())}
    if args.json:
        print(json.dumps(result, indent=2))
    print("| policy | return | cleaned | success | steps | energy (J) | mJ per cleaned cm² |")
    print("|---|---|---|---|---|---|---|")
    for name, r in result.items():
        print(
            f"| {name} | {r['return']:.1f} | {100 * r['cleaned']:.1f} % | {100 * r['success']:.0f} % | "
            f"{r['steps']:.0f} | {r['energy_j']:.2f} | {r['mj_per_cm2']:.1f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
