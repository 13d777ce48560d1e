"""The dataset on disk: one writer for a shard and its record, one check, and the loader.

Layout of a dataset folder ``DIR``::

    DIR/manifest.json                   the trust anchor: config, hashes, one sha256 per shard
    DIR/shards/shard_00012.parquet      the rows of shard 12 (absent if all its skills were rejected)
    DIR/shards/shard_00012.json         its record: kept and rejected skills, rows, sha256

The collector's driver is the only writer (:func:`write_shard`): workers, local or on a Ray
cluster, return a :class:`ShardResult` (bytes and counts) and never touch the folder, so a
retried or duplicated task can never leave a second or half-written copy. The Parquet file is
written first and the record last, each atomically: a record on disk means its shard is
complete. Both a resumed collection and :func:`load_dataset` accept a shard only through
:func:`check_shard` (hash, rows, skills, columns and their types).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from tmskills.cell.robot import DQ_MAX, TAU_MAX
from tmskills.errors import UserError
from tmskills.io import atomic_write_bytes, atomic_write_json
from tmskills.schema import BOOLEAN, COLUMNS, SCHEMA_VERSION

SHARDS_DIR = "shards"
MANIFEST = "manifest.json"
STRINGS = ("skill_id", "split", "surface", "pattern", "draws")
INTEGERS = ("seed",)
# The splits a row can be in (a collection config's train_val_test splits into the first three;
# a robot record's runs are train, val or test). Training reads train and val, evaluation test and
# zeroshot: a row in any other would silently be in none of them.
ROW_SPLITS = ("train", "val", "test", "zeroshot")
# |power_w| of any real step is below what the joints deliver at their torque and speed limits
# (0.85 kW); twice that leaves the controller's commanded power its transients.
POWER_LIMIT_W = 2.0 * float(TAU_MAX @ DQ_MAX)


def shard_name(index: int) -> str:
    return f"shard_{index:05d}"


@dataclass(frozen=True)
class ShardResult:
    """What a worker returns for one shard: the Parquet bytes and what they hold.

    ``versions`` are the worker's package versions: the driver refuses a worker whose
    versions differ from its own (its bytes could differ), and stores none of it.
    """

    index: int
    payload: bytes | None  # Parquet (zstd), None when every skill was rejected
    kept: list[str]
    rejected: dict[str, str]  # skill id -> reason
    contact_seconds: float
    rows: int
    versions: dict[str, str] = field(default_factory=dict)


def encode_shard(
    index: int, frames: list[pd.DataFrame], kept, rejected, contact_seconds: float, versions: dict[str, str]
) -> ShardResult:
    """Worker side: a shard's rows as Parquet bytes (deterministic for equal rows)."""
    payload, rows = None, 0
    if frames:
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.Table.from_pandas(pd.concat(frames, ignore_index=True), preserve_index=False)
        sink = pa.BufferOutputStream()
        pq.write_table(table, sink, compression="zstd")
        payload, rows = sink.getvalue().to_pybytes(), table.num_rows
    return ShardResult(index, payload, list(kept), dict(rejected), float(contact_seconds), rows, versions)


def write_shard(out: Path, result: ShardResult) -> dict:
    """Driver side, the one writer: the Parquet file, then its record (the commit mark)."""
    shards = Path(out) / SHARDS_DIR
    name = shard_name(result.index)
    record = {
        "shard": result.index,
        "kept": result.kept,
        "rejected": result.rejected,
        "contact_seconds": result.contact_seconds,
        "rows": result.rows,
    }
    if result.payload is not None:
        atomic_write_bytes(shards / f"{name}.parquet", result.payload)
        record["sha256"] = hashlib.sha256(result.payload).hexdigest()
    else:
        (shards / f"{name}.parquet").unlink(missing_ok=True)
    atomic_write_json(shards / f"{name}.json", record)
    return record


class ShardError(UserError):
    """A shard that is missing, altered or inconsistent; the message names it."""


def read_record(shards: Path, index: int) -> dict:
    """The record of shard ``index``, checked for shape (not yet against its data)."""
    path = shards / f"{shard_name(index)}.json"
    if not path.is_file():
        raise ShardError(f"{path.name} is missing" if not path.exists() else f"{path.name} is not a file")
    try:
        record = json.loads(path.read_bytes())
    except (ValueError, UnicodeDecodeError) as exc:
        raise ShardError(f"{path.name} is not valid JSON ({exc})") from None
    ok = (
        isinstance(record, dict)
        and record.get("shard") == index
        and isinstance(record.get("kept"), list)
        and isinstance(record.get("rejected"), dict)
        and isinstance(record.get("rows"), int)
        and isinstance(record.get("contact_seconds"), (int, float))
        and all(isinstance(s, str) for s in record["kept"])
        and (isinstance(record.get("sha256"), str) if record["kept"] else "sha256" not in record)
    )
    if not ok:
        raise ShardError(f"{path.name} is not the record of shard {index}")
    return record


_UNCHECKED = object()


def check_shard(shards: Path, index: int, record: dict, *, sha256=_UNCHECKED, skills: set[str] | None = None):
    """The one check of a shard; returns its rows as an Arrow table (None if it has none).

    ``record`` comes from :func:`read_record`; ``sha256`` is the manifest's hash of the shard
    (None for a shard of rejected skills only; given when loading: a resumed collection
    trusts only the records), ``skills`` the skill ids the job list puts in it (when
    resuming). Raises :class:`ShardError` naming the shard.
    """
    name = shard_name(index)
    path = shards / f"{name}.parquet"
    if skills is not None and set(record["kept"]) | set(record["rejected"]) != skills:
        raise ShardError(f"{name}.json lists other skills than this config puts in the shard")
    if sha256 is not _UNCHECKED and sha256 != record.get("sha256"):
        raise ShardError(f"{name}: the manifest and {name}.json disagree on its sha256")
    if "sha256" not in record:
        if path.exists():
            raise ShardError(f"{path.name} exists but its record says every skill was rejected")
        return None
    if not path.is_file():
        raise ShardError(f"{path.name} is missing" if not path.exists() else f"{path.name} is not a file")
    payload = path.read_bytes()
    if hashlib.sha256(payload).hexdigest() != record["sha256"]:
        raise ShardError(f"{path.name}: sha256 differs from its record (altered or corrupt)")
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(pa.BufferReader(payload))
    except (pa.ArrowException, OSError) as exc:
        raise ShardError(f"{path.name} is not readable Parquet ({exc})") from None
    problem = schema_problem(table.schema)
    if problem:
        raise ShardError(f"{path.name}: {problem}")
    if table.num_rows != record["rows"]:
        raise ShardError(f"{path.name}: {table.num_rows} rows, its record says {record['rows']}")
    ids = set(table.column("skill_id").unique().to_pylist())
    if ids != set(record["kept"]) or len(ids) != len(record["kept"]):
        raise ShardError(f"{path.name}: holds other skills than its record lists")
    problem = plausibility_problem(table)
    if problem:
        raise ShardError(f"{path.name}: {problem}")
    return table


def plausibility_problem(table) -> str | None:
    """What no recorded skill can hold (None: nothing): a power label that is not finite or
    beyond :data:`POWER_LIMIT_W`, a time that is not finite or does not increase within a
    skill, a skill's rows not in one block. A forgery consistent with its hashes still shows here."""
    import pyarrow.compute as pc

    power, t, ids = table.column("power_w"), table.column("t_s"), table.column("skill_id")
    if power.null_count or not pc.all(pc.is_finite(power)).as_py():
        return "power labels hold NaN or inf"
    peak = pc.max(pc.abs(power)).as_py()
    if peak is not None and peak > POWER_LIMIT_W:
        return (
            f"a power label of {peak:.4g} W, beyond the {POWER_LIMIT_W:.0f} W the Panda's joints "
            f"could deliver at their torque and speed limits"
        )
    if t.null_count or not pc.all(pc.is_finite(t)).as_py():
        return "t_s holds NaN or inf"
    problem = _split_and_friction_problem(table)
    if problem:
        return problem
    n = len(table)
    if n > 1:
        same = pc.equal(ids.slice(1), ids.slice(0, n - 1))
        backwards = pc.and_(same, pc.less_equal(pc.subtract(t.slice(1), t.slice(0, n - 1)), 0.0))
        if pc.any(backwards).as_py():
            return "t_s does not increase within a skill (rows out of order or edited)"
        if 1 + pc.sum(pc.invert(same)).as_py() != len(pc.unique(ids)):
            return "a skill's rows are not in one block"
    return None


def _split_and_friction_problem(table) -> str | None:
    """A split no command reads, or a friction that is not a positive number: the skills would
    drop out of training and evaluation without a word (a friction of NaN matches none)."""
    import pyarrow.compute as pc

    ids = table.column("skill_id")
    split = table.column("split")
    odd = pc.invert(pc.fill_null(pc.is_in(split, value_set=pa_strings(ROW_SPLITS)), False))
    if pc.any(odd).as_py():
        names = sorted(set(pc.filter(split, odd).to_pylist()), key=str)
        skills = sorted(set(pc.filter(ids, odd).to_pylist()))
        return (
            f"column split holds {', '.join(map(repr, names))} for skill(s) {', '.join(skills[:3])}"
            f"{' ...' if len(skills) > 3 else ''}; a split is one of {', '.join(ROW_SPLITS)}"
        )
    mu = table.column("friction")
    bad = pc.invert(pc.fill_null(pc.and_(pc.is_finite(mu), pc.greater(mu, 0.0)), False))
    if pc.any(bad).as_py():
        skills = sorted(set(pc.filter(ids, bad).to_pylist()))
        return (
            f"column friction holds NaN, inf or a value <= 0 for skill(s) {', '.join(skills[:3])}"
            f"{' ...' if len(skills) > 3 else ''}"
        )
    return None


def pa_strings(values):
    import pyarrow as pa

    return pa.array(list(values), pa.string())


def schema_problem(schema) -> str | None:
    """What is wrong with a shard's columns and types (None: the schema of tmskills.schema)."""
    import pyarrow as pa

    names = list(schema.names)
    if names == [*COLUMNS, "draws"]:  # a varied collection's skill draws (tmskills.data.record)
        names = names[:-1]
    if names != list(COLUMNS):
        missing = [c for c in COLUMNS if c not in names]
        extra = [c for c in names if c not in COLUMNS]
        return (
            f"columns differ from the schema (missing {missing}, unexpected {extra})"
            if missing or extra
            else "columns are out of order"
        )
    for f in schema:
        ok = (
            pa.types.is_string(f.type) or pa.types.is_large_string(f.type)
            if f.name in STRINGS
            else pa.types.is_int64(f.type)
            if f.name in INTEGERS
            else pa.types.is_boolean(f.type)
            if f.name in BOOLEAN
            else pa.types.is_float64(f.type)
        )
        if not ok:
            return f"column {f.name} has type {f.type}"
    return None


# --------------------------------------------------------------------------- manifest
def read_manifest(path: str | Path) -> dict:
    """``DIR/manifest.json`` as a dict; one-line errors naming the file otherwise."""
    file = Path(path) / MANIFEST
    if not file.exists():
        raise UserError(f"{path} is not a tmskills dataset (no {MANIFEST})")
    try:
        manifest = json.loads(file.read_bytes())
    except (ValueError, UnicodeDecodeError) as exc:
        raise UserError(f"{file}: not valid JSON ({exc})") from None
    if not isinstance(manifest, dict):
        raise UserError(f"{file}: not a tmskills manifest (a JSON {type(manifest).__name__}, not an object)")
    return manifest


def build_manifest(config, jobs, records: dict[int, dict], hashes, versions) -> dict:
    """The manifest of the shards done so far; independent of the order they finished in."""
    ordered = [records[i] for i in sorted(records)]
    n_shards = -(-len(jobs) // config.shard_size)
    kept = {sid for r in ordered for sid in r["kept"]}
    splits = sorted({j.split for j in jobs})
    return {
        "schema_version": SCHEMA_VERSION,
        "config": config.to_dict(),
        "config_hash": config.data_hash(),
        "seeds": sorted({j.seed for j in jobs}),
        "n_shards": n_shards,
        "shards_done": sorted(records),
        "complete": len(records) == n_shards,
        "skills_planned": len(jobs),
        "skills_kept": len(kept),
        "skills_rejected": {sid: why for r in ordered for sid, why in r["rejected"].items()},
        "splits": {s: sum(1 for j in jobs if j.split == s and j.skill_id in kept) for s in splits},
        "contact_hours": math.fsum(r["contact_seconds"] for r in ordered) / 3600.0,
        "shard_sha256": {shard_name(r["shard"]): r.get("sha256") for r in ordered},
        "scene_sha256": hashes,
        "versions": versions,
    }


# --------------------------------------------------------------------------- loading
def load_dataset(path: str | Path, *, splits=None, verify: bool = True) -> pd.DataFrame:
    """The whole dataset (or some splits) as one DataFrame, shards in order.

    Every shard is checked against the manifest first: its sha256, row count, skills,
    columns and types, and the folder must hold exactly the manifest's shards of a complete
    collection. Anything missing, extra, altered or incomplete raises
    :class:`tmskills.errors.UserError` naming the shard (``tmskills collect --resume``
    re-collects missing and corrupt shards). Reading and hashing the default dataset
    (285 shards, 572 MB) takes about half a second.

    ``verify=False`` skips every check and reads whatever ``shards/shard_*.parquet`` files
    exist, in name order: for looking into a collection still running, or into a dataset you
    altered on purpose. Nothing guarantees such a frame is what was collected.
    """
    path = Path(path)
    manifest = read_manifest(path)
    if manifest.get("schema_version") != SCHEMA_VERSION:
        raise UserError(
            f"{path}: dataset schema version {manifest.get('schema_version')} but this "
            f"tmskills reads version {SCHEMA_VERSION}; collect it again"
        )
    _check_config_block(path, manifest)
    _warn_of_runs_without_plans(path, manifest)
    shards = path / SHARDS_DIR
    if not verify:
        files = sorted(p for p in shards.glob("shard_*.parquet") if p.is_file())
        if not files:
            raise UserError(f"{path} holds no shards yet")
        tables = [pd.read_parquet(f) for f in files]
        frame = pd.concat(tables, ignore_index=True)
    else:
        frame = _verified_frame(path, manifest)
    if splits is not None:
        frame = frame[frame["split"].isin(list(splits))].reset_index(drop=True)
    return frame


def _check_config_block(path: Path, manifest: dict) -> None:
    """The manifest's ``config`` block must still hash to its ``config_hash`` (the hash every
    collection writes, :meth:`CollectConfig.data_hash`): the shards' hashes cover the rows, this
    covers what the manifest says they are. A manifest without either is not checked."""
    from tmskills.data.config import config_digest

    config, digest = manifest.get("config"), manifest.get("config_hash")
    if config is None or digest is None:
        return
    if not isinstance(config, dict) or config_digest(config) != digest:
        raise UserError(
            f"{path / MANIFEST}: the config block does not match its config_hash "
            f"(edited after collection?); restore the manifest or collect again"
        )


def _warn_of_runs_without_plans(path: Path, manifest: dict) -> None:
    """A robot record from before runs kept their plan (pattern, seed, f_d, speed, duration, the
    CSV's sha256) loads as it is, with one warning naming the folder."""
    runs = manifest.get("runs")
    if manifest.get("source") != "franka" or not isinstance(runs, list):
        return
    missing = sum(1 for r in runs if not isinstance(r, dict) or r.get("plan") is None)
    if missing:
        import warnings

        warnings.warn(
            f"{path}: {missing} of {len(runs)} runs were recorded without their plan "
            f"(pattern, seed, f_d, speed, duration, CSV hash), as records of older "
            f"versions are; their rows load, their plans are unknown",
            stacklevel=3,
        )


def _verified_frame(path: Path, manifest: dict) -> pd.DataFrame:
    import pyarrow as pa

    shards = path / SHARDS_DIR
    n_shards, hashes = manifest.get("n_shards"), manifest.get("shard_sha256")
    if not isinstance(n_shards, int) or not isinstance(hashes, dict):
        raise UserError(f"{path / MANIFEST}: no shard list (n_shards, shard_sha256)")
    planned = manifest.get("skills_planned")
    if manifest.get("source") == "franka" and manifest.get("complete") is not True and isinstance(planned, int):
        raise UserError(
            f"{path}: incomplete robot collection ({n_shards} of {planned} planned runs); "
            f"finish it with tmskills franka collect --resume (or load_dataset(verify=False))"
        )
    if manifest.get("complete") is not True or len(hashes) != n_shards:
        raise UserError(
            f"{path}: incomplete collection ({len(hashes)} of {n_shards} shards); "
            f"finish it with tmskills collect --resume (or load_dataset(verify=False))"
        )
    names = [shard_name(i) for i in range(n_shards)]
    if sorted(hashes) != names:
        raise UserError(f"{path / MANIFEST}: shard names differ from shard_00000 ... {shard_name(n_shards - 1)}")
    expected = {f"{n}.json" for n in names} | {f"{n}.parquet" for n in names if hashes[n]}
    present = {p.name for p in shards.iterdir() if not _ignorable(p.name)} if shards.is_dir() else set()
    extra = sorted(present - expected)
    if extra:
        raise UserError(
            f"{path}: {SHARDS_DIR}/{extra[0]} is not part of this dataset "
            f"({len(extra)} unexpected file(s); a copy or a leftover?)"
        )
    tables, rejected = [], {}
    seen: set[str] = set()
    for index, name in enumerate(names):
        try:
            record = read_record(shards, index)
            table = check_shard(shards, index, record, sha256=hashes[name])
        except ShardError as exc:
            raise UserError(f"{path}: {exc}; run tmskills collect --resume to re-collect it") from None
        twice = seen & set(record["kept"])
        if twice:
            raise UserError(f"{path}: {name} repeats skill {sorted(twice)[0]} of an earlier shard")
        seen |= set(record["kept"])
        rejected.update(record["rejected"])
        if table is not None:
            tables.append(table)
    if len(seen) != manifest.get("skills_kept") or set(rejected) != set(manifest.get("skills_rejected", {})):
        raise UserError(f"{path}: the shard records disagree with the manifest's kept and rejected skills")
    if not tables:
        raise UserError(f"{path}: every skill was rejected; the dataset has no rows")
    return pa.concat_tables(tables).to_pandas()


def _ignorable(name: str) -> bool:
    """Hidden files (the temporaries of an atomic write in progress, a desktop's litter)."""
    return name.startswith(".")


def manifest_of(path: str | Path) -> dict:
    return read_manifest(path)
