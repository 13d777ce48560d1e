"""Execute many planned skills and store their power labels, shard by shard.

Nothing is lost and nothing is half-written: a shard (``shards/shard_00012.parquet`` and
its ``.json`` record of kept and rejected skills) is written under a temporary name and
renamed when complete, and the manifest is rewritten the same way after every shard.
An interrupted run resumes (``--resume``) from the shards that exist; since each
shard's content depends only on the config, the result equals an uninterrupted run,
whatever the number of workers.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import platform
import time
from pathlib import Path

import numpy as np
import pandas as pd

import tmskills
from tmskills.data.config import CollectConfig, Job, default_workers, jobs_for
from tmskills.data.record import trace_to_frame
from tmskills.errors import UserError
from tmskills.io import atomic_write_bytes, atomic_write_json, remove_stale_temporaries
from tmskills.schema import SCHEMA_VERSION

SHARDS_DIR = "shards"
MANIFEST = "manifest.json"


def shard_name(index: int) -> str:
    return f"shard_{index:05d}"


# --------------------------------------------------------------------------- worker side
_WORKER_CACHE: dict = {}


def _env(surface: str, friction: float):
    from tmskills.envs.wiping import WipingEnv
    key = ("env", surface, friction)
    if key not in _WORKER_CACHE:
        _WORKER_CACHE[key] = WipingEnv(surface=surface, friction=friction)
    return _WORKER_CACHE[key]


def _planner(surface: str, noise_m: float):
    """The surface as the planner knows it: a fitted model of one seeded point-cloud scan."""
    from tmskills.skills.surface_model import scanned_surface
    key = ("scan", surface, noise_m)
    if key not in _WORKER_CACHE:
        _WORKER_CACHE[key] = scanned_surface(surface, noise_m=noise_m, seed=0)
    return _WORKER_CACHE[key]


def run_job(job: Job, config: CollectConfig) -> tuple[pd.DataFrame | None, str | None, float]:
    """Plan and execute one skill. Returns (rows or None, rejection reason, contact seconds)."""
    from tmskills.execute import execute_skill, summarize
    from tmskills.skills.planner import plan_skill
    try:
        skill = plan_skill(_planner(job.surface, config.scan_noise_m), job.pattern, seed=job.seed,
                           force_n=job.force_n, speed_m_s=job.speed_m_s, duration_s=job.duration_s,
                           surface_name=job.surface)
    except ValueError as exc:
        return None, f"planning failed: {exc}", 0.0
    try:
        trace = execute_skill(_env(job.surface, job.friction), skill,
                              tank_energy_j=config.tank_energy_j, seed=job.seed)
    except ValueError as exc:
        return None, f"execution failed: {exc}", 0.0
    summary = summarize(trace)
    if trace.unstable:
        return None, f"{trace.fault} at t = {summary['sim_seconds']:.2f} s", 0.0
    if summary["contact_ratio"] < config.min_contact_ratio:
        return None, (f"lost contact: in contact {summary['contact_ratio']:.1%} of the contact phase "
                      f"(< {config.min_contact_ratio:.0%})"), 0.0
    if summary["valve_closed_at"] is not None:
        return None, f"tank ran dry at t = {summary['valve_closed_at']:.2f} s", 0.0
    frame = trace_to_frame(trace, skill, skill_id=job.skill_id, split=job.split,
                           surface=job.surface, friction=job.friction, pattern=job.pattern,
                           seed=job.seed)
    contact_s = float(trace.contact[:trace.steps].sum()) * skill.dt_s
    return frame, None, contact_s


def collect_shard(args) -> dict:
    """Worker entry point: execute one shard's jobs and write it atomically."""
    index, jobs, config, out = args
    frames, kept, rejected, contact_s = [], [], {}, 0.0
    for job in jobs:
        frame, reason, seconds = run_job(job, config)
        if frame is None:
            rejected[job.skill_id] = reason
        else:
            frames.append(frame)
            kept.append(job.skill_id)
            contact_s += seconds
    shards = Path(out) / SHARDS_DIR
    record = {"shard": index, "kept": kept, "rejected": rejected, "contact_seconds": contact_s,
              "rows": int(sum(len(f) for f in frames))}
    if frames:
        import pyarrow as pa
        import pyarrow.parquet as pq
        table = pa.Table.from_pandas(pd.concat(frames, ignore_index=True), preserve_index=False)
        sink = pa.BufferOutputStream()
        pq.write_table(table, sink, compression="zstd")
        payload = sink.getvalue().to_pybytes()
        atomic_write_bytes(shards / f"{shard_name(index)}.parquet", payload)
        record["sha256"] = hashlib.sha256(payload).hexdigest()
    atomic_write_json(shards / f"{shard_name(index)}.json", record)
    return record


# --------------------------------------------------------------------------- parent side
def scene_hashes(config: CollectConfig) -> dict[str, str]:
    """sha256 of each compiled scene (robot + tool + surface at each friction)."""
    import mujoco

    from tmskills.cell.scene import build_cell
    hashes = {}
    for surface in config.surfaces:
        for mu in config.frictions:
            model = build_cell(surface, mu).model
            buf = np.zeros(mujoco.mj_sizeModel(model), dtype=np.uint8)
            mujoco.mj_saveModel(model, None, buf)
            hashes[f"{surface}-mu{mu:.2f}"] = hashlib.sha256(buf.tobytes()).hexdigest()
    return hashes


def package_versions() -> dict[str, str]:
    import gymnasium
    import mujoco
    import numba
    import pyarrow
    return {"tmskills": tmskills.__version__, "mujoco": mujoco.__version__,
            "gymnasium": gymnasium.__version__, "numpy": np.__version__, "numba": numba.__version__,
            "pandas": pd.__version__, "pyarrow": pyarrow.__version__,
            "python": platform.python_version()}


def _manifest(config, jobs, records, hashes) -> dict:
    kept = [sid for r in records for sid in r["kept"]]
    rejected = {sid: why for r in records for sid, why in r["rejected"].items()}
    return {
        "schema_version": SCHEMA_VERSION,
        "config": config.to_dict(),
        "config_hash": config.data_hash(),
        "seeds": sorted({j.seed for j in jobs}),
        "n_shards": -(-len(jobs) // config.shard_size),
        "shards_done": sorted(r["shard"] for r in records),
        "complete": len(records) == -(-len(jobs) // config.shard_size),
        "skills_planned": len(jobs),
        "skills_kept": len(kept),
        "skills_rejected": rejected,
        "splits": {s: sum(1 for j in jobs if j.split == s and j.skill_id in set(kept))
                   for s in sorted({j.split for j in jobs})},
        "contact_hours": sum(r["contact_seconds"] for r in records) / 3600.0,
        "shard_sha256": {shard_name(r["shard"]): r.get("sha256") for r in records},
        "scene_sha256": hashes,
        "versions": package_versions(),
    }


def collect(config: CollectConfig, *, resume: bool = False, progress: bool = True) -> dict:
    """Collect the dataset of ``config`` into ``config.out``; returns the manifest."""
    from tqdm import tqdm
    out = Path(config.out)
    shards = out / SHARDS_DIR
    manifest_path = out / MANIFEST
    if manifest_path.exists() and not resume:
        raise UserError(f"{out} already holds a dataset; pass --resume to continue it or choose "
                        f"another --out")
    if resume and manifest_path.exists():
        old = json.loads(manifest_path.read_text())
        if old.get("config_hash") != config.data_hash():
            raise UserError(f"{out} was collected with a different config; resume needs the same "
                            f"one (or choose another --out)")
    shards.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(shards)  # leftovers of an interrupted write

    jobs = jobs_for(config)
    chunks = [jobs[i:i + config.shard_size] for i in range(0, len(jobs), config.shard_size)]
    records = []
    for index in range(len(chunks)):
        record_path = shards / f"{shard_name(index)}.json"
        if record_path.exists():
            records.append(json.loads(record_path.read_text()))
    done = {r["shard"] for r in records}
    todo = [(i, chunk, config, str(out)) for i, chunk in enumerate(chunks) if i not in done]
    hashes = scene_hashes(config)
    atomic_write_json(manifest_path, _manifest(config, jobs, records, hashes))

    workers = config.workers or default_workers()
    started = time.perf_counter()
    bar = tqdm(total=len(jobs), initial=sum(len(chunks[i]) for i in done), unit="skill",
               desc="collect", disable=not progress, dynamic_ncols=True)
    try:
        if workers == 1:
            results = map(collect_shard, todo)
            for record in results:
                records.append(record)
                atomic_write_json(manifest_path, _manifest(config, jobs, records, hashes))
                bar.update(len(chunks[record["shard"]]))
        else:
            ctx = mp.get_context("fork" if hasattr(os, "fork") else "spawn")
            with ctx.Pool(workers) as pool:
                for record in pool.imap_unordered(collect_shard, todo):
                    records.append(record)
                    atomic_write_json(manifest_path, _manifest(config, jobs, records, hashes))
                    bar.update(len(chunks[record["shard"]]))
    finally:
        bar.close()
    manifest = _manifest(config, jobs, records, hashes)
    atomic_write_json(manifest_path, manifest)
    manifest["wall_seconds"] = time.perf_counter() - started
    manifest["workers"] = workers
    return manifest


def load_dataset(path: str | Path, *, splits=None) -> pd.DataFrame:
    """The whole dataset (or some splits) as one DataFrame, shards in order."""
    path = Path(path)
    manifest_path = path / MANIFEST
    if not manifest_path.exists():
        raise UserError(f"{path} is not a tmskills dataset (no {MANIFEST})")
    manifest = json.loads(manifest_path.read_text())
    if manifest.get("schema_version") != SCHEMA_VERSION:
        raise UserError(f"{path}: dataset schema version {manifest.get('schema_version')} but this "
                        f"tmskills reads version {SCHEMA_VERSION}; collect it again")
    files = sorted((path / SHARDS_DIR).glob("shard_*.parquet"))
    if not files:
        raise UserError(f"{path} holds no shards yet")
    frame = pd.concat([pd.read_parquet(f) for f in files], ignore_index=True)
    if splits is not None:
        frame = frame[frame["split"].isin(list(splits))].reset_index(drop=True)
    return frame


def manifest_of(path: str | Path) -> dict:
    return json.loads((Path(path) / MANIFEST).read_text())


__all__ = ["collect", "load_dataset", "manifest_of"]
