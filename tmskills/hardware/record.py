"""A robot run on disk, as a dataset: ``load_dataset`` reads it and ``tmskills train`` trains on it.

Each run adds one shard to the record folder ``DIR`` (``shards/shard_0000N.parquet`` and its
``.json``, written by :func:`tmskills.data.dataset.write_shard`, the collector's own writer),
its 1 kHz ticks as ``ticks/run_0000N.parquet``, and rewrites ``manifest.json`` last, every
file atomically (:mod:`tmskills.io`). A run cut short (Ctrl-C, a fault, a halt) is recorded up
to its last complete control period. The skill ids are ``franka-0000N``; the split (``train``
by default, ``val`` or ``test``) is the caller's: record some runs of each to train on them.
Each run's entry in the manifest keeps the plan it executed (``plan``: pattern, seed, f_d,
speed, duration, the CSV's sha256; :func:`run_plans`); the shard's ``seed`` is the plan's.
Records written before plans were kept load as they are; :func:`run_plans` and ``load_dataset``
warn for them.

A robot collection (``tmskills franka collect``, :mod:`tmskills.hardware.collection`) is a
record with a config: its manifest also holds the config and its hash, the skills planned and
their seeds, ``complete`` only once every planned skill ran; its skill ids are the config's
(``franka-<job id>``), its plans' CSVs are in ``plans/``, and a run that faulted is a rejected
skill (``skills_rejected``: its reason; its ticks kept, no rows), never a label.
"""

from __future__ import annotations

import hashlib
import warnings
from dataclasses import fields
from pathlib import Path

import numpy as np
import pandas as pd

from tmskills.control import Ticks
from tmskills.data.dataset import MANIFEST, SHARDS_DIR, encode_shard, read_manifest, shard_name, write_shard
from tmskills.data.record import trace_to_frame
from tmskills.errors import UserError
from tmskills.io import atomic_write_bytes, atomic_write_json
from tmskills.limits import PHYSICS_TICK_S
from tmskills.schema import SCHEMA_VERSION

SOURCE = "franka"
TICKS_DIR = "ticks"
PLANS_DIR = "plans"  # a collection's planned skills, one CSV per skill id
SPLITS = ("train", "val", "test")


def ticks_frame(ticks: Ticks) -> pd.DataFrame:
    cols = {"t_s": np.arange(1, len(ticks) + 1) * PHYSICS_TICK_S}
    for f in fields(Ticks):
        cols[f.name] = np.asarray(getattr(ticks, f.name))
    return pd.DataFrame(cols)


def _parquet_bytes(frame: pd.DataFrame) -> bytes:
    import pyarrow as pa
    import pyarrow.parquet as pq

    sink = pa.BufferOutputStream()
    pq.write_table(pa.Table.from_pandas(frame, preserve_index=False), sink, compression="zstd")
    return sink.getvalue().to_pybytes()


def check_target(out) -> None:
    """Refuse, before anything runs, a record folder that is a dataset or holds other files."""
    _existing(Path(out))


def append_run(
    out,
    run,
    skill,
    *,
    split: str = "train",
    surface: str = "robot",
    friction: float = 0.4,
    source: dict | None = None,
    plan: dict | None = None,
    skill_id: str | None = None,
    rejected: str | None = None,
    collection: dict | None = None,
) -> Path:
    """Add ``run`` (a :class:`tmskills.hardware.franka.RobotRun`) to the record at ``out``;
    ``plan`` identifies the plan it executed (:func:`plan_identity`; None: the
    skill's own meta, without the CSV's hash).

    A collection's run (:mod:`tmskills.hardware.collection`) also gives its ``skill_id``,
    ``rejected`` (why the run is no label: its shard holds no rows) and ``collection`` (the
    manifest's ``config``, ``config_hash``, ``skills_planned``, ``seeds`` and ``versions``)."""
    if split not in SPLITS:
        raise UserError(f"--split must be one of {SPLITS}, got {split!r}")
    out = Path(out)
    manifest = _existing(out)
    index = manifest["n_shards"] if manifest else 0
    skill_id = skill_id or f"{SOURCE}-{index:05d}"
    if plan is None:
        plan = {
            "csv": None,
            "csv_sha256": None,
            "pattern": skill.meta.get("pattern"),
            "seed": skill.meta.get("seed"),
            "surface": skill.meta.get("surface"),
            "f_d_n": float(skill.force_n),
            "speed_m_s": skill.meta.get("speed_m_s"),
            "duration_s": float(skill.duration_s),
        }
    seed = plan.get("seed")
    frame = trace_to_frame(
        run.trace,
        skill,
        skill_id=skill_id,
        split=split,
        surface=surface,
        friction=friction,
        pattern=str(skill.meta.get("pattern", "csv")),
        seed=int(seed) if isinstance(seed, int) and not isinstance(seed, bool) else 0,
    )
    contact_s = 0.0 if rejected else float(run.trace.contact[: run.trace.steps].sum()) * skill.dt_s
    if rejected:
        shard = encode_shard(index, [], [], {skill_id: rejected}, 0.0, {})
    else:
        shard = encode_shard(index, [frame], [skill_id], {}, contact_s, {})
    record = write_shard(out, shard)
    atomic_write_bytes(out / TICKS_DIR / f"run_{index:05d}.parquet", _parquet_bytes(ticks_frame(run.ticks)))
    entry = {
        "skill_id": skill_id,
        "split": split,
        "steps": int(run.trace.steps),
        "planned_steps": len(skill),
        "fault": run.fault,
        "halted_at_s": run.trace.halted_at_s,
        "timing": run.timing.summary(),
        "source": source or {},
        "plan": plan,
        "energy_refused_j": run.trace.energy_refused_j,
        "peak_force_n": run.info.get("peak_force_n"),
    }
    if rejected:
        entry["rejected"] = rejected
    runs = (manifest or {}).get("runs", []) + [entry]
    shards = dict((manifest or {}).get("shard_sha256", {}))
    shards[shard_name(index)] = record.get("sha256")
    splits = dict((manifest or {}).get("splits", {}))
    if not rejected:
        splits[split] = splits.get(split, 0) + 1
    refused = dict((manifest or {}).get("skills_rejected", {}))
    if rejected:
        refused[skill_id] = rejected
    planned = index + 1 if collection is None else int(collection["skills_planned"])
    head = (
        {} if collection is None else {key: collection[key] for key in ("config", "config_hash", "seeds", "versions")}
    )
    atomic_write_json(
        out / MANIFEST,
        {
            "schema_version": SCHEMA_VERSION,
            "source": SOURCE,
            **head,
            "n_shards": index + 1,
            "shards_done": list(range(index + 1)),
            "complete": index + 1 >= planned,
            "skills_planned": planned,
            "skills_kept": index + 1 - len(refused),
            "skills_rejected": refused,
            "splits": splits,
            "contact_hours": (manifest or {}).get("contact_hours", 0.0) + contact_s / 3600.0,
            "shard_sha256": shards,
            "runs": runs,
        },
    )
    return out


def plan_identity(csv_path, skill) -> dict:
    """What identifies the plan a run executed: the CSV's hash and its planner's meta."""
    meta = skill.meta
    return {
        "csv": Path(csv_path).name,
        "csv_sha256": hashlib.sha256(Path(csv_path).read_bytes()).hexdigest(),
        "pattern": meta.get("pattern"),
        "seed": meta.get("seed"),
        "surface": meta.get("surface"),
        "f_d_n": float(skill.force_n),
        "speed_m_s": meta.get("speed_m_s"),
        "duration_s": float(skill.duration_s),
    }


def run_plans(out) -> list[dict | None]:
    """Each recorded run's plan identity, in order (None for a run recorded before plans were
    kept: one warning names how many)."""
    manifest = _existing(Path(out))
    if manifest is None:
        raise UserError(f"{out} is not a tmskills robot record (no {MANIFEST})")
    plans = [r.get("plan") for r in manifest.get("runs", [])]
    missing = sum(p is None for p in plans)
    if missing:
        warnings.warn(
            f"{out}: {missing} of {len(plans)} runs were recorded without their plan "
            f"(pattern, seed, f_d, speed, duration, CSV hash); their plan is None",
            stacklevel=2,
        )
    return plans


def _existing(out: Path) -> dict | None:
    """The record's manifest, None for a new record; refuses a folder that is something else."""
    if not (out / MANIFEST).exists():
        ours = (SHARDS_DIR, TICKS_DIR, PLANS_DIR)  # and hidden files: a lock, a temporary
        if out.exists() and any(p for p in out.iterdir() if p.name not in ours and not p.name.startswith(".")):
            raise UserError(f"{out} exists and is not a tmskills robot record: record into a new (or empty) folder")
        return None
    manifest = read_manifest(out)
    if manifest.get("source") != SOURCE:
        raise UserError(f"{out} is a dataset, not a robot record: record into a new folder")
    return manifest
