"""Benchmark: what a new process pays before its first environment step (numba's JIT or its cache).

Spawns fresh Python processes and prints the wall time of each one's first ``reset`` and
first ``step`` (and, for scale, its second step):
  cold -- numba cache in an empty folder (NUMBA_CACHE_DIR): everything is compiled
  warm -- a second process on that same folder: what every later process pays
  installed -- numba's default cache location for this install (``__pycache__`` beside the
           module, or numba's user-wide fallback if that is not writable)

    python scripts/bench_first_step.py [--surface planar] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
import numpy as np
from tmskills.envs.wiping import WipingEnv
t1 = time.perf_counter()
env = WipingEnv(surface=sys.argv[1])
t2 = time.perf_counter()
env.reset(seed=0)
t3 = time.perf_counter()
env.step(np.zeros(8))
t4 = time.perf_counter()
env.step(np.zeros(8))
t5 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "build_s": t2 - t1, "first_reset_s": t3 - t2,
                  "first_step_s": t4 - t3, "second_step_s": t5 - t4}))
"""


def first_step(surface: str, cache_dir: str | None) -> dict:
    env = dict(os.environ)
    env.pop("NUMBA_CACHE_DIR", None)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    done = subprocess.run([sys.executable, "-c", CHILD, surface], env=env, check=True, capture_output=True, text=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--surface", default="planar")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="numba_cache_") as cache:
        rows = {"cold": first_step(args.surface, cache), "warm": first_step(args.surface, cache)}
    rows["installed"] = first_step(args.surface, None)
    if args.json:
        print(json.dumps(rows))
        return
    print(f"{'process':>10} {'import s':>9} {'1st reset s':>12} {'1st step s':>11} {'2nd step s':>11}")
    for name, r in rows.items():
        print(
            f"{name:>10} {r['import_s']:>9.2f} {r['first_reset_s']:>12.3f} {r['first_step_s']:>11.3f} "
            f"{r['second_step_s']:>11.4f}"
        )


if __name__ == "__main__":
    main()
