"""A whole collection config recorded on a robot (``tmskills franka collect``): a dataset.

The skills are the config's, planned as ``tmskills collect`` plans them
(:func:`tmskills.data.config.jobs_for`: each skill's seed, f_d, speed, duration and split;
:func:`tmskills.data.collect.plan_job` on the surface's scan). Each is written as a CSV into
``OUT/plans/`` and run from that file, as ``tmskills franka --skill`` runs one; each run is
added to the record at ``OUT`` (:func:`tmskills.hardware.record.append_run`) with its plan
identity (the CSV's sha256, pattern, seed, f_d, speed, duration) under the config's skill id
(``franka-<job id>``). A run the simulator's collection would reject (a fault such as the
force limit or no contact, a halt, contact lost, the tank run dry:
:func:`tmskills.data.collect.label_problem`) is recorded as rejected with its reason.

The manifest holds the config and its hash; ``complete`` once every planned skill ran.
Resumable: a run cut short by Ctrl-C, SIGTERM or SIGHUP is not recorded (the runs before it
are), and ``resume`` continues with the next planned skill, for the same config only.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from tmskills.data.config import CollectConfig, Job, jobs_for
from tmskills.errors import UserError

LOCK = ".collect.lock"
SIM_SURFACE = "planar"  # franky-sim's box is the planar cell's surface (tmskills.hardware.sim.Box)


def skill_id(job: Job) -> str:
    from tmskills.hardware.record import SOURCE

    return f"{SOURCE}-{job.skill_id}"


def check_config(config: CollectConfig, *, simulated: bool, where: str = "--config") -> None:
    """Refuse a config a robot cannot record: drawn dynamics or procedural surfaces (the
    robot's plant and surface are its own), on franky-sim another surface than its box's or
    more than one friction (its box has one)."""
    from tmskills.cell.procedural import is_procedural

    if config.dynamics != "none":
        raise UserError(
            f"{where}: dynamics = {config.dynamics!r} draws the simulator's plant; a robot "
            f'has its own: set dynamics = "none"'
        )
    drawn = sorted(name for name in config.surfaces if is_procedural(name))
    if drawn:
        named = ", ".join(drawn[:3]) + (f", ... {len(drawn)} in all" if len(drawn) > 3 else "")
        raise UserError(
            f"{where}: procedural surfaces ({named}) exist only in the simulator; record on "
            f"the surface the robot wipes (the default config's: --preset paper leaves them out)"
        )
    if simulated:
        other = sorted(set(config.surfaces) - {SIM_SURFACE})
        if other:
            raise UserError(
                f"{where}: franky-sim's box is the {SIM_SURFACE!r} surface; the config also "
                f"plans on {', '.join(other)}: plan on {SIM_SURFACE!r} only with --sim"
            )
        if len(config.frictions) != 1:
            raise UserError(
                f"{where}: franky-sim's box has one friction; the config gives "
                f"{len(config.frictions)} ({', '.join(f'{mu:g}' for mu in config.frictions)}): "
                f"give one"
            )


def collection_block(config: CollectConfig, jobs: list[Job]) -> dict:
    """What the record's manifest says of the collection (:func:`record.append_run`): the
    config, its hash, the skills planned, their seeds, and the package versions (the
    simulator's collection's, with franky's and franky-sim's)."""
    from importlib.metadata import PackageNotFoundError, version

    from tmskills.data.collect import package_versions

    versions: dict[str, str | None] = {**package_versions()}
    for name in ("franky-control", "franky-sim"):
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            versions[name] = None
    return {
        "config": config.to_dict(),
        "config_hash": config.data_hash(),
        "skills_planned": len(jobs),
        "seeds": sorted({j.seed for j in jobs}),
        "versions": versions,
    }


def runs_done(out: Path, config: CollectConfig, jobs: list[Job], resume: bool) -> int:
    """How many of ``jobs`` the folder ``out`` already holds (0: a new one). Refuses a folder
    that is another dataset, another file's, another config's, or a collection without
    ``resume``."""
    from tmskills.data.dataset import MANIFEST, read_manifest
    from tmskills.hardware import record

    try:
        record.check_target(out)
    except UserError as exc:
        raise UserError(f"--out {exc}") from None
    if not (out / MANIFEST).exists():
        return 0
    manifest = read_manifest(out)
    if "config_hash" not in manifest:
        raise UserError(
            f"--out {out} is a record of single runs (tmskills franka --record), not a collection: choose another --out"
        )
    if not resume:
        raise UserError(
            f"--out {out} already holds a robot collection; pass --resume to continue it or choose another --out"
        )
    if manifest["config_hash"] != config.data_hash():
        raise UserError(
            f"--out {out} was recorded with a different config (hash "
            f"{manifest['config_hash']}, this one {config.data_hash()}); --resume needs the "
            f"same one (or choose another --out)"
        )
    runs = manifest.get("runs", [])
    done = [r.get("skill_id") for r in runs]
    if done != [skill_id(j) for j in jobs[: len(done)]]:
        raise UserError(f"--out {out}: its runs are not this config's first {len(done)} skills")
    return len(done)


def write_plans(out: Path, config: CollectConfig, jobs: list[Job]) -> list[Path]:
    """Plan ``jobs`` and write each as ``OUT/plans/<skill id>.csv`` (before anything moves:
    a skill the planner cannot plan is one line)."""
    from tmskills.data.collect import plan_job
    from tmskills.hardware.record import PLANS_DIR
    from tmskills.skills.csv_io import save_skill_csv

    skills = []
    for job in jobs:
        try:
            skills.append(plan_job(job, config))
        except ValueError as exc:
            raise UserError(f"--config: skill {job.skill_id} cannot be planned ({exc})") from None
    return [save_skill_csv(skill, out / PLANS_DIR / f"{skill_id(job)}.csv") for job, skill in zip(jobs, skills)]


def _undo_start(out: Path, new_plans: list[Path], existed: bool) -> None:
    """A collection refused while connecting (a kernel without real time, an unreachable robot,
    a skill out of reach) ran nothing: remove the plans it wrote, its lock, and the folder if it
    made it, so the refused command changed nothing."""
    from tmskills.hardware.record import PLANS_DIR

    for csv in new_plans:
        Path(csv).unlink(missing_ok=True)
    plans = out / PLANS_DIR
    if plans.is_dir() and not any(plans.iterdir()):
        plans.rmdir()
    (out / LOCK).unlink(missing_ok=True)  # still ours (held until the caller's block ends)
    if not existed and out.is_dir() and not any(out.iterdir()):
        out.rmdir()


def rejection(run, config: CollectConfig) -> str | None:
    """Why a robot run is no label (None: it is one): a halt of the contact watch, or what
    the simulator's collection rejects (:func:`tmskills.data.collect.label_problem`)."""
    from tmskills.data.collect import label_problem

    if run.fault is None and run.trace.halted_at_s is not None:
        return f"halted by the contact watch at t = {run.trace.halted_at_s:.2f} s"
    return label_problem(run.trace, config)


@dataclass
class Outcome:
    """What :func:`record_collection` did: runs recorded now, rejected now (id -> why), the
    planned count, the manifest, and the signal that stopped it (None: it ran to the end)."""

    recorded: int
    rejected: dict
    planned: int
    manifest: dict
    stopped_by: str | None = None


def record_collection(
    config: CollectConfig, out, runner, *, resume: bool = False, progress: bool = True, source: dict | None = None
) -> Outcome:
    """Record the collection ``config`` into ``out`` with ``runner``: ``runner.open(skills)``
    connects and checks every skill's reach (nothing moves), ``runner.run(skill)`` runs one
    (a :class:`tmskills.hardware.franka.RobotRun`), ``runner.close()``. Everything is checked
    before the runner opens."""
    from tqdm import tqdm

    from tmskills.data.dataset import read_manifest
    from tmskills.hardware import record
    from tmskills.hardware.franka import stop_signals
    from tmskills.io import exclusive_folder
    from tmskills.skills.csv_io import load_skill_csv

    out = Path(out)
    jobs = jobs_for(config)
    block = collection_block(config, jobs)
    existed = out.exists()
    with exclusive_folder(out, LOCK, "tmskills franka collect"):
        start = runs_done(out, config, jobs, resume)
        todo = jobs[start:]
        before = set((out / record.PLANS_DIR).glob("*.csv"))
        csvs = write_plans(out, config, todo)
        skills = [load_skill_csv(csv) for csv in csvs]  # each run executes its file
        rejected, recorded, stopped = {}, 0, None
        bar = tqdm(
            total=len(jobs),
            initial=start,
            unit="skill",
            desc="franka collect",
            disable=not progress,
            dynamic_ncols=True,
            file=sys.stderr,
        )
        try:
            with stop_signals():  # SIGTERM/SIGHUP between runs too: the runs done are kept
                if todo:
                    try:
                        runner.open(skills)
                    except BaseException:  # nothing moved: leave the folder as it was
                        _undo_start(out, [c for c in csvs if Path(c) not in before], existed)
                        raise
                for job, csv, skill in zip(todo, csvs, skills):
                    run = runner.run(skill)
                    if run.fault is not None and run.fault.startswith("interrupted ("):
                        stopped = run.fault[len("interrupted (") :].split(")", 1)[0]  # Ctrl-C, SIGTERM
                        break
                    why = rejection(run, config)
                    record.append_run(
                        out,
                        run,
                        skill,
                        split=job.split,
                        friction=job.friction,
                        source=source,
                        plan=record.plan_identity(csv, skill),
                        skill_id=skill_id(job),
                        rejected=why,
                        collection=block,
                    )
                    recorded += 1
                    if why:
                        rejected[skill_id(job)] = why
                        bar.write(f"tmskills franka collect: rejected {skill_id(job)}: {why}", file=sys.stderr)
                    bar.update(1)
        except KeyboardInterrupt as exc:  # Ctrl-C, or a StopSignal before a torque loop
            stopped = getattr(exc, "name", "Ctrl-C")
        finally:
            bar.close()
            if todo:
                runner.close()
        manifest = read_manifest(out) if recorded or start else {}
        return Outcome(recorded, rejected, len(jobs), manifest, stopped)
