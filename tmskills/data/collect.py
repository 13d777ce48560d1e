"""Execute many planned skills and store their power labels, shard by shard.

One code path whatever the backend (:mod:`tmskills.data.backends`): the job list is a
pure function of the config, :func:`collect_shard` turns one shard's jobs into Parquet
bytes wherever it runs (a local worker process or a Ray task), and this process, the
driver, is the only writer of shards, records and manifest
(:func:`tmskills.data.dataset.write_shard`). Nothing is lost and nothing is half-written:
each file is written under a temporary name and renamed when complete, a shard's record
last. An interrupted run resumes (``--resume``) from the shards that pass the same check
as loading (:func:`tmskills.data.dataset.check_shard`) and re-collects the rest; since a
shard's bytes depend only on the config, the result equals an uninterrupted run, whatever
the backend, the number of workers or the order shards finish in.
"""

from __future__ import annotations

import functools
import hashlib
import json
import platform
import re
import sys
import time
from collections import OrderedDict
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

import tmskills
from tmskills.data.backends import make_backend
from tmskills.data.config import CollectConfig, Job, jobs_for
from tmskills.data.dataset import (
    MANIFEST,
    SHARDS_DIR,
    ShardError,
    ShardResult,
    build_manifest,
    check_shard,
    encode_shard,
    read_manifest,
    read_record,
    shard_name,
    write_shard,
)
from tmskills.data.record import trace_to_frame
from tmskills.errors import UserError
from tmskills.io import atomic_write_json, exclusive_folder, remove_stale_temporaries
from tmskills.skills.planner import APPROACH_S

LOCK = ".collect.lock"
_OURS = re.compile(r"shard_\d{5}\.(parquet|json)")  # what the driver writes into shards/
MANIFEST_EVERY_S = 1.0  # the manifest is rewritten at most this often while shards come in


# --------------------------------------------------------------------------- worker side
# A worker keeps its last environments and surface scans (built once, reused by the next skills
# on the same surface); a varied collection visits many surfaces, so the oldest go.
_WORKER_CACHE: OrderedDict = OrderedDict()
CACHE_LIMIT = 32


def _cached(key, build):
    if key in _WORKER_CACHE:
        _WORKER_CACHE.move_to_end(key)
    else:
        _WORKER_CACHE[key] = build()
        while len(_WORKER_CACHE) > CACHE_LIMIT:
            _WORKER_CACHE.popitem(last=False)
    return _WORKER_CACHE[key]


def _env(surface: str, friction: float, drawn: bool = False):
    """The environment of a surface and friction. ``drawn``: one whose model the skills'
    dynamics draws are written into (with its nominal values), never one of the others."""
    from tmskills.envs.wiping import WipingEnv

    def build():
        env = WipingEnv(surface=surface, friction=friction)
        if drawn:
            from tmskills.cell.variety import nominal_of

            env.nominal_dynamics = nominal_of(env.model)  # type: ignore[attr-defined]  # the collector's note on its cached env
        return env

    return _cached(("env", surface, friction, drawn), build)


def _planner(surface: str, noise_m: float):
    """The surface as the planner knows it: a fitted model of one seeded point-cloud scan."""
    from tmskills.skills.scan import scan_surface
    from tmskills.skills.surface_model import fit_surface

    return _cached(("scan", surface, noise_m), lambda: fit_surface(scan_surface(surface, noise_m=noise_m, seed=0)))


def job_draws(job: Job) -> str:
    """What a varied collection records of the skill's draws (JSON, the ``draws`` column):
    the procedural surface's parameters (None for a registered surface) and the plant's
    dynamics (None when not drawn)."""
    from tmskills.cell.procedural import describe
    from tmskills.cell.surfaces import get_surface

    dynamics = None if job.dynamics is None else job.dynamics.to_dict()
    return json.dumps({"surface": describe(get_surface(job.surface)), "dynamics": dynamics}, sort_keys=True)


def plan_job(job: Job, config: CollectConfig):
    """The skill ``job`` plans on its surface's scan (a ValueError where the planner cannot);
    a robot collection (:mod:`tmskills.hardware.collection`) plans its skills here too."""
    from tmskills.skills.planner import plan_skill

    return plan_skill(
        _planner(job.surface, config.scan_noise_m),
        job.pattern,
        seed=job.seed,
        force_n=job.force_n,
        speed_m_s=job.speed_m_s,
        duration_s=job.duration_s,
        surface_name=job.surface,
    )


def label_problem(trace, config: CollectConfig) -> str | None:
    """Why a rollout's trace is no power label (None: it is one): a fault, contact lost, the
    tank run dry. A robot collection rejects its runs by the same rules."""
    from tmskills.execute import summarize

    summary = summarize(trace)
    if trace.unstable:
        return f"{trace.fault} at t = {summary['sim_seconds']:.2f} s"
    if summary["contact_ratio"] < config.min_contact_ratio:
        return (
            f"lost contact: in contact {summary['contact_ratio']:.1%} of the contact phase "
            f"(< {config.min_contact_ratio:.0%})"
        )
    if summary["valve_closed_at"] is not None:
        return f"tank ran dry at t = {summary['valve_closed_at']:.2f} s"
    return None


def run_job(job: Job, config: CollectConfig) -> tuple[pd.DataFrame | None, str | None, float]:
    """Plan and execute one skill. Returns (rows or None, rejection reason, contact seconds)."""
    from tmskills.execute import execute_skill

    try:
        skill = plan_job(job, config)
    except ValueError as exc:
        return None, f"planning failed: {exc}", 0.0
    env = _env(job.surface, job.friction, job.dynamics is not None)
    if job.dynamics is not None:
        job.dynamics.apply(env.model, env.nominal_dynamics)
        env.ft_noise_n = job.dynamics.ft_noise_n
    try:
        trace = execute_skill(env, skill, tank_energy_j=config.tank_energy_j, seed=job.seed)
    except ValueError as exc:
        return None, f"execution failed: {exc}", 0.0
    problem = label_problem(trace, config)
    if problem is not None:
        return None, problem, 0.0
    frame = trace_to_frame(
        trace,
        skill,
        skill_id=job.skill_id,
        split=job.split,
        surface=job.surface,
        friction=job.friction,
        pattern=job.pattern,
        seed=job.seed,
        draws=job_draws(job) if config.varied else None,
    )
    contact_s = float(trace.contact[: trace.steps].sum()) * skill.dt_s
    return frame, None, contact_s


@dataclass(frozen=True)
class ShardTask:
    """One shard's work: its index and jobs (a slice of the job list) under ``config``."""

    index: int
    jobs: tuple[Job, ...]
    config: CollectConfig


def collect_shard(task: ShardTask) -> ShardResult:
    """Worker entry point (a pool process or a Ray task): run one shard's jobs, return bytes.

    Writes nothing: the driver writes the result (:func:`tmskills.data.dataset.write_shard`).
    """
    frames, kept, rejected, contact_s = [], [], {}, 0.0
    for job in task.jobs:
        frame, reason, seconds = run_job(job, task.config)
        if frame is None:
            rejected[job.skill_id] = reason
        else:
            frames.append(frame)
            kept.append(job.skill_id)
            contact_s += seconds
    return encode_shard(task.index, frames, kept, rejected, contact_s, package_versions())


# --------------------------------------------------------------------------- driver side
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


@functools.cache
def _versions() -> tuple:
    import gymnasium
    import mujoco
    import numba
    import pyarrow

    return tuple(
        {
            "tmskills": tmskills.__version__,
            "mujoco": mujoco.__version__,
            "gymnasium": gymnasium.__version__,
            "numpy": np.__version__,
            "numba": numba.__version__,
            "pandas": pd.__version__,
            "pyarrow": pyarrow.__version__,
            "python": platform.python_version(),
        }.items()
    )


def package_versions() -> dict[str, str]:
    return dict(_versions())


def shard_tasks(config: CollectConfig, jobs: list[Job]) -> list[ShardTask]:
    """The job list cut into shards of ``config.shard_size`` skills, in job order."""
    size = config.shard_size
    return [ShardTask(i, tuple(jobs[s : s + size]), config) for i, s in enumerate(range(0, len(jobs), size))]


@contextmanager
def exclusive(out: Path):
    """Hold an exclusive lock on the dataset folder: one collector at a time writes it."""
    with exclusive_folder(out, LOCK, "tmskills collect"):
        yield


def _resume_state(shards: Path, tasks: list[ShardTask]) -> tuple[dict[int, dict], dict[str, str]]:
    """Records of the shards that pass the check, and why each other finished shard fails it."""
    known = {f"{shard_name(t.index)}.{ext}" for t in tasks for ext in ("json", "parquet")}
    for entry in sorted(shards.iterdir()):
        if entry.name.startswith("."):
            continue
        if entry.name not in known or not entry.is_file():
            what = "not a file" if entry.name in known else "not part of this dataset"
            raise UserError(f"{entry} is {what}; move it away and resume (tmskills deletes only what it wrote)")
    records, redo = {}, {}
    for task in tasks:
        name = shard_name(task.index)
        if not (shards / f"{name}.json").exists():
            if (shards / f"{name}.parquet").exists():
                redo[name] = "its record is missing"
            continue
        try:
            record = read_record(shards, task.index)
            check_shard(shards, task.index, record, skills={j.skill_id for j in task.jobs})
        except ShardError as exc:
            redo[name] = str(exc)
            (shards / f"{name}.json").unlink()  # ours: it no longer vouches for the shard
            continue
        records[task.index] = record
    return records, redo


def collect(config: CollectConfig, *, resume: bool = False, progress: bool = True, address: str | None = None) -> dict:
    """Collect the dataset of ``config`` into ``config.out``; returns the manifest.

    ``config.backend`` says where the shards run (``local`` or ``ray``; ``address`` joins a
    running Ray cluster); ``progress`` draws a bar of the skills done on stderr. The returned
    manifest also holds what this run did:
    ``wall_seconds`` (of the shards), ``start_seconds`` (before them: the backend, the
    scene hashes, the resume check), ``skills_run``, ``skills_per_s``, ``workers`` (e.g. ``"2 workers"``,
    ``"ray: 16 CPUs on 2 nodes"``) and ``recollected`` (shard -> why it was collected again).
    """
    called_s = time.perf_counter()
    out = Path(config.out)
    if config.backend == "local":
        make_backend("local", config.workers, address)  # refuses bad settings before any work
    with exclusive(out):
        return _collect_locked(
            config,
            out,
            resume,
            progress,
            called_s,
            lambda: make_backend(config.backend, config.workers, address, _say if progress else None),
        )


def _collect_locked(config, out, resume, progress, called_s, open_backend) -> dict:
    shards = out / SHARDS_DIR
    manifest_path = out / MANIFEST
    if manifest_path.exists() and not resume:
        raise UserError(f"{out} already holds a dataset; pass --resume to continue it or choose another --out")
    if resume and manifest_path.exists():
        old = read_manifest(out)
        if old.get("config_hash") != config.data_hash():
            raise UserError(
                f"{out} was collected with a different config; resume needs the same one (or choose another --out)"
            )
    shards.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(shards, _OURS.fullmatch)  # leftovers of an interrupted write
    remove_stale_temporaries(out, lambda name: name == MANIFEST)

    jobs = jobs_for(config)
    tasks = shard_tasks(config, jobs)
    records, redo = _resume_state(shards, tasks)
    # Longest shards first: the last shard to finish is a short one, so no worker idles long.
    todo = sorted(
        (t for t in tasks if t.index not in records),
        key=lambda t: (-sum(j.duration_s + APPROACH_S for j in t.jobs), t.index),
    )
    hashes = scene_hashes(config)
    versions = package_versions()
    backend = open_backend()  # after the checks: a Ray instance takes seconds to start
    try:
        return _run(config, out, backend, jobs, tasks, records, redo, todo, hashes, versions, progress, called_s)
    finally:
        backend.close()


def _run(config, out, backend, jobs, tasks, records, redo, todo, hashes, versions, progress, called_s) -> dict:
    manifest_path = out / MANIFEST

    def write_manifest() -> dict:
        manifest = build_manifest(config, jobs, records, hashes, versions)
        atomic_write_json(manifest_path, manifest)
        return manifest

    write_manifest()
    started = time.perf_counter()
    written = time.monotonic()
    skills_run = 0
    bar = _progress_bar(len(jobs), sum(len(tasks[i].jobs) for i in records), progress)
    results = backend.run(collect_shard, todo)
    try:
        for result in results:
            _check_versions(result, versions)
            records[result.index] = write_shard(out, result)
            skills_run += len(tasks[result.index].jobs)
            bar.update(len(tasks[result.index].jobs))
            if time.monotonic() - written >= MANIFEST_EVERY_S:
                write_manifest()
                written = time.monotonic()
    finally:
        results.close()  # stops the workers still running (Ctrl-C, an error)
        bar.close()
        manifest = write_manifest()
    wall = time.perf_counter() - started
    manifest.update(
        wall_seconds=wall,
        start_seconds=started - called_s,
        skills_run=skills_run,
        skills_per_s=skills_run / wall,
        workers=backend.describe(),
        recollected=redo,
    )
    return manifest


def _say(message: str) -> None:
    print(f"tmskills collect: {message}", file=sys.stderr, flush=True)


def _progress_bar(total: int, done: int, shown: bool):
    """The skills' progress on stderr (a bar that draws nothing when not ``shown``)."""
    from tqdm import tqdm

    return tqdm(total=total, initial=done, unit="skill", desc="collect", disable=not shown, dynamic_ncols=True)


def _check_versions(result: ShardResult, versions: dict) -> None:
    """Refuse a worker whose packages differ from the driver's (Python: major.minor only)."""

    def key(name, version):
        return version.rsplit(".", 1)[0] if name == "python" else version

    differ = {k: v for k, v in result.versions.items() if key(k, versions.get(k, "")) != key(k, v)}
    if differ:
        ((name, theirs),) = list(differ.items())[:1]
        raise UserError(
            f"a worker runs {name} {theirs}, this driver {versions.get(name)}: every "
            f"node needs the same package versions, or shards could differ"
        )


__all__ = ["ShardTask", "collect", "collect_shard", "package_versions", "scene_hashes"]
