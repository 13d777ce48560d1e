"""Benchmark: collection throughput (skills/s) by backend and worker count, and what limits scale.

Collects the same small job list (curved surface, all four patterns) into temporary folders;
every rate is the best of ``--repeat`` runs, after a warm-up (workers compiled, surface
scanned), and every run must give the same shard bytes as the first.

    python scripts/bench_collect.py [--backend local|ray] [--skills-per-pattern 6] [--repeat 3]
                                    [--oversubscribe 8] [--json]

``--backend local`` (default): the local pool with 1 and 2 workers; target ratio >= 1.8.
``--backend ray`` adds, in the same run: Ray with 1 and 2 CPUs (targets: 2 CPUs >= 0.9x the
local pool's 2 workers and >= 1.8x Ray's own 1 CPU), a local Ray instance started with
``--oversubscribe`` logical CPUs on this machine's cores (must give the identical dataset),
and the per-task overhead of a Ray task and of a pool task (ms). Both add the driver-side
costs a cluster run meets first: writing one default-size shard, rewriting the manifest of
100,000 skills, and the bytes of one default-size shard (what sits in Ray's object store).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

from tmskills.data import CollectConfig, collect
from tmskills.data.config import SurfacePlan

DEFAULT_SHARD_SIZE = CollectConfig.shard_size


def config(folder: Path, per_pattern: int, backend: str, workers: int) -> CollectConfig:
    return CollectConfig(
        out=str(folder),
        workers=workers,
        backend=backend,
        shard_size=2,
        frictions=(0.4,),
        surfaces={"curved": SurfacePlan(per_pattern, "train_val_test")},
    ).validate()


def shard_bytes(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((folder / "shards").glob("shard_*"))}


class Runs:
    """Timed collections into one temporary folder; checks each against the first."""

    def __init__(self, root: Path, per_pattern: int):
        self.root, self.per_pattern, self.reference, self.identical = root, per_pattern, None, True
        self.n = 0

    def rate(self, backend: str, workers: int, repeat: int) -> float:
        best = 0.0
        for _ in range(repeat):
            self.n += 1
            out = self.root / f"run{self.n}"
            manifest = collect(config(out, self.per_pattern, backend, workers), progress=False)
            best = max(best, manifest["skills_run"] / manifest["wall_seconds"])
            got = shard_bytes(out)
            if self.reference is None:
                self.reference = got
            self.identical &= got == self.reference
            shutil.rmtree(out)
        return best

    def warm(self, backend: str, workers: int) -> None:
        """One one-skill shard per worker, so every worker has compiled and scanned."""
        out = self.root / "warm"
        cfg = CollectConfig(
            out=str(out),
            workers=workers,
            backend=backend,
            shard_size=1,
            patterns=("line",),
            frictions=(0.4,),
            surfaces={"curved": SurfacePlan(max(1, workers), "train_val_test")},
        )
        collect(cfg.validate(), progress=False)
        shutil.rmtree(out)


def ray_instance(cpus: int):
    import ray

    started = time.perf_counter()
    ray.init(address="local", num_cpus=cpus, include_dashboard=False, log_to_driver=False)
    return time.perf_counter() - started


def _noop(x):
    return x


def _payload(n: int) -> bytes:
    return bytes(n)


def ray_task_overhead_ms(n: int = 200, payload: int = 0) -> float:
    """Mean round trip of one task (submit, run, get), one at a time: the latency a shard pays."""
    import ray

    task = ray.remote(num_cpus=1)(_payload if payload else _noop)
    ray.get(task.remote(payload))
    started = time.perf_counter()
    for _ in range(n):
        ray.get(task.remote(payload))
    return (time.perf_counter() - started) / n * 1e3


def pool_task_overhead_ms(n: int = 200, payload: int = 0) -> float:
    """The same round trip through a fork pool of 2 processes (the local backend's pool)."""
    import multiprocessing as mp

    fn, arg = (_payload, payload) if payload else (_noop, 0)
    with mp.get_context("fork").Pool(2) as pool:
        pool.apply(fn, (arg,))
        started = time.perf_counter()
        for _ in range(n):
            pool.apply(fn, (arg,))
        return (time.perf_counter() - started) / n * 1e3


def _run_all(tasks, queue) -> None:
    from tmskills.data.collect import collect_shard

    started = time.perf_counter()
    for task in tasks:
        collect_shard(task)
    queue.put(time.perf_counter() - started)


def core_ceiling(per_pattern: int, root: Path) -> float:
    """What 2 cores give at best: the whole job list run by 1 process, then by 2 independent
    processes at once (no pool, no sharing); 2 x t(alone) / t(together). The pool cannot
    beat this; the gap between the two is the pool's own cost."""
    import multiprocessing as mp

    from tmskills.data.collect import shard_tasks
    from tmskills.data.config import jobs_for

    cfg = config(root / "ceiling", per_pattern, "local", 1)
    tasks = shard_tasks(cfg, jobs_for(cfg))
    ctx = mp.get_context("fork")

    def together(n: int) -> float:
        queue = ctx.Queue()
        procs = [ctx.Process(target=_run_all, args=(tasks, queue)) for _ in range(n)]
        for p in procs:
            p.start()
        times = [queue.get() for _ in procs]
        for p in procs:
            p.join()
        return max(times)

    return 2 * together(1) / together(2)


def driver_costs(root: Path, shard_bytes_default: int) -> dict:
    """What the driver pays per shard on a big run, measured with stand-ins of the real sizes."""
    import numpy as np

    from tmskills.data.collect import package_versions, shard_tasks
    from tmskills.data.config import jobs_for
    from tmskills.data.dataset import ShardResult, build_manifest, write_shard
    from tmskills.io import atomic_write_json

    out = root / "driver"
    payload = np.random.default_rng(0).bytes(shard_bytes_default)  # incompressible, as Parquet/zstd
    times = []
    for k in range(20):
        result = ShardResult(k, payload, [f"s{k}-{i}" for i in range(DEFAULT_SHARD_SIZE)], {}, 40.0, 5000)
        started = time.perf_counter()
        write_shard(out, result)
        times.append(time.perf_counter() - started)
    write_ms = float(np.median(times)) * 1e3

    # The manifest of 100,000 skills (12,500 shards of 8), every shard done.
    big = CollectConfig(
        out=str(out),
        frictions=(0.4,),
        shard_size=DEFAULT_SHARD_SIZE,
        surfaces={"curved": SurfacePlan(25_000, "train_val_test")},
    ).validate()
    jobs = jobs_for(big)
    tasks = shard_tasks(big, jobs)
    records = {
        t.index: {
            "shard": t.index,
            "kept": [j.skill_id for j in t.jobs],
            "rejected": {},
            "contact_seconds": 40.0,
            "rows": 5000,
            "sha256": "0" * 64,
        }
        for t in tasks
    }
    started = time.perf_counter()
    atomic_write_json(out / "manifest.json", build_manifest(big, jobs, records, {}, package_versions()))
    manifest_ms = (time.perf_counter() - started) * 1e3
    return {
        "write_shard_ms": write_ms,
        "manifest_100k_ms": manifest_ms,
        "manifest_100k_bytes": (out / "manifest.json").stat().st_size,
        "shard_bytes_default": shard_bytes_default,
        "shards_100k": len(tasks),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backend", choices=("local", "ray"), default="local")
    p.add_argument("--skills-per-pattern", type=int, default=6)
    p.add_argument("--repeat", type=int, default=3, help="runs per figure; the best counts")
    p.add_argument(
        "--oversubscribe", type=int, default=8, help="logical CPUs of the over-subscribed Ray instance (--backend ray)"
    )
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    r = {"skills": 4 * args.skills_per_pattern, "cores": len(os.sched_getaffinity(0))}
    with tempfile.TemporaryDirectory() as tmp:
        runs = Runs(Path(tmp), args.skills_per_pattern)
        runs.warm("local", 1)  # compile and scan once here; forked workers inherit it
        r["local_1"] = runs.rate("local", 1, args.repeat)
        r["local_2"] = runs.rate("local", 2, args.repeat)
        r["local_scaling"] = r["local_2"] / r["local_1"]
        r["core_ceiling"] = core_ceiling(args.skills_per_pattern, Path(tmp))
        skills_per_shard = 2
        shard_size_bytes = sum(len(b) for n, b in runs.reference.items() if n.endswith(".parquet"))
        shard_size_bytes /= max(1, sum(n.endswith(".parquet") for n in runs.reference))
        if args.backend == "ray":
            import ray

            for key, cpus, repeat in (
                ("ray_1", 1, args.repeat),
                ("ray_2", 2, args.repeat),
                ("ray_over", args.oversubscribe, 1),
            ):
                r[f"{key}_init_s"] = ray_instance(cpus)
                started = time.perf_counter()
                runs.warm("ray", cpus)
                r[f"{key}_warm_s"] = time.perf_counter() - started
                r[key] = runs.rate("ray", 0, repeat)
                if key == "ray_2":
                    r["ray_task_ms"] = ray_task_overhead_ms()
                    r["ray_task_2mb_ms"] = ray_task_overhead_ms(payload=2_000_000)
                ray.shutdown()
            r["ray_vs_local"] = r["ray_2"] / r["local_2"]
            r["ray_scaling"] = r["ray_2"] / r["ray_1"]
            r["pool_task_ms"] = pool_task_overhead_ms()
            r["pool_task_2mb_ms"] = pool_task_overhead_ms(payload=2_000_000)
        r["identical"] = runs.identical
        r.update(driver_costs(Path(tmp), int(shard_size_bytes / skills_per_shard * DEFAULT_SHARD_SIZE)))
    if args.json:
        print(json.dumps(r))
    else:
        print(f"{r['skills']} curved skills in shards of 2, {r['cores']} cores, best of {args.repeat}:")
        rows = [
            ("local pool, 1 worker", r["local_1"], ""),
            ("local pool, 2 workers", r["local_2"], f"scaling {r['local_scaling']:.2f}x (target >= 1.8)"),
        ]
        if args.backend == "ray":
            rows += [
                ("ray, 1 CPU", r["ray_1"], ""),
                (
                    "ray, 2 CPUs",
                    r["ray_2"],
                    f"{r['ray_vs_local']:.2f}x the pool (>= 0.9), {r['ray_scaling']:.2f}x ray 1 CPU (>= 1.8)",
                ),
                (f"ray, {args.oversubscribe} CPUs on {r['cores']} cores", r["ray_over"], "one run"),
            ]
        for name, rate, note in rows:
            print(f"  {name:<26} {rate:6.2f} skills/s  {note}")
        print(
            f"  ceiling: two independent processes on the {r['cores']} cores run "
            f"{r['core_ceiling']:.2f}x one (no pool; the pool cannot beat it)"
        )
        print(f"  every run gave the same shard bytes: {'yes' if r['identical'] else 'NO'}")
        if args.backend == "ray":
            print(
                f"  ray instance start {r['ray_2_init_s']:.1f} s; worker warm-up (import, compile, "
                f"scan) {r['ray_2_warm_s']:.1f} s for 2, {r['ray_over_warm_s']:.1f} s for "
                f"{args.oversubscribe}"
            )
            print(
                f"  per-task overhead (round trip, one at a time): ray {r['ray_task_ms']:.2f} ms, "
                f"{r['ray_task_2mb_ms']:.2f} ms returning 2 MB; pool {r['pool_task_ms']:.2f} ms, "
                f"{r['pool_task_2mb_ms']:.2f} ms returning 2 MB"
            )
        print(
            f"  driver: writing one {DEFAULT_SHARD_SIZE}-skill shard ({r['shard_bytes_default'] / 1e6:.1f} MB "
            f"+ record, fsync) {r['write_shard_ms']:.1f} ms; manifest of 100,000 skills "
            f"({r['shards_100k']} shards, {r['manifest_100k_bytes'] / 1e6:.1f} MB) "
            f"{r['manifest_100k_ms']:.0f} ms per rewrite"
        )
    if not r["identical"]:
        raise SystemExit("the shards differ between runs")


if __name__ == "__main__":
    main()
