"""Benchmark: collection throughput (skills/s) with 1 and 2 workers, and the scaling ratio.

Collects the same small job list (curved surface, all four patterns) twice into temporary
folders. Target: ratio >= 1.8 on 2 cores (the work is embarrassingly parallel by shard).

    python scripts/bench_collect.py [--skills-per-pattern 6] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from tmskills.data import CollectConfig, collect
from tmskills.data.config import SurfacePlan


def rate(workers: int, per_pattern: int, folder: Path) -> float:
    config = CollectConfig(out=str(folder / f"w{workers}"), workers=workers, shard_size=2,
                           frictions=(0.4,),
                           surfaces={"curved": SurfacePlan(per_pattern, "train_val_test")}).validate()
    started = time.perf_counter()
    manifest = collect(config, progress=False)
    return manifest["skills_planned"] / (time.perf_counter() - started)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--skills-per-pattern", type=int, default=6)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rate(1, 1, Path(tmp) / "warm-up")  # compile the loop and scan once; forked workers inherit
        one = rate(1, args.skills_per_pattern, Path(tmp))
        two = rate(2, args.skills_per_pattern, Path(tmp))
    result = {"skills": 4 * args.skills_per_pattern, "skills_per_s_1_worker": one,
              "skills_per_s_2_workers": two, "scaling_ratio": two / one}
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{result['skills']} curved skills: 1 worker {one:.2f} skills/s, "
              f"2 workers {two:.2f} skills/s, scaling {two / one:.2f}x")


if __name__ == "__main__":
    main()
