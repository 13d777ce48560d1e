"""``tmskills reproduce``: every published figure from scratch, in dependency order, skipping what is current.

A :class:`Stage` is a small declarative record: the commands it runs (the project's own CLI and
scripts, as the Makefile runs them), its inputs (config files, the outputs of the stages it
comes after, the source files that affect it, its own commands) and its outputs. The real
table is :data:`tmskills.reproduce_stages.STAGES`.

After a stage succeeds, its **stamp** ``runs/.reproduce/<stage>.json`` is written atomically:
the fingerprints of its inputs, the digests of its outputs, the wall time, the tmskills commit.
A stage is *fresh*, and skipped, when its outputs exist, their digests are the stamp's and the
stamp's input fingerprints are the current ones; otherwise it runs (its stamp is removed first,
so an interrupted stage is never taken for done). A stage's stdout and stderr go to
``runs/.reproduce/logs/<stage>.log``; a failed stage names itself and its log, the stages before
it keep their outputs, and the next run resumes there.

An output made before (or outside) the pipeline can be **adopted** instead of remade: by hand
(``--adopt STAGE``: the existing outputs are taken as made by the current inputs), or at once
where the output records its own inputs and they are the current ones (a dataset's manifest
its config hash; a model's checkpoint the digest of its dataset and its training settings).

Digests: a file is its bytes' sha256; a dataset its manifest's (which holds every shard's
sha256); a model its weights' (a calibration written into ``model.pt`` does not change it; the
calibration is an output of its own); a docs block its content hash (:mod:`tmskills.docs_blocks`).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from tmskills import docs_blocks
from tmskills.errors import UserError
from tmskills.io import atomic_write_json, atomic_write_text, exclusive_folder

STATE_DIR = "runs/.reproduce"
STAMP_VERSION = 1
LOCK = ".reproduce.lock"

# Outcomes of a stage in a run (the report's vocabulary).
REUSED, ADOPTED, REGENERATED, MISSING, FAILED, INTERRUPTED, WOULD_RUN = (
    "reused",
    "adopted",
    "regenerated",
    "missing",
    "failed",
    "interrupted",
    "would run",
)


@dataclass(frozen=True)
class Output:
    """One output of a stage: a ``path`` relative to the root, digested as ``kind``.

    ``file``: its bytes; ``dataset``: a complete dataset folder (its manifest); ``model``: a run
    folder's weights; ``calibration``: the calibration stored in a run's model.pt; ``block``:
    ``PAGE#NAME``, a generated docs block (of known provenance).
    """

    path: str
    kind: str = "file"


@dataclass(frozen=True)
class Stage:
    """A step of the pipeline.

    ``commands``: argument lists run in order from the root (``{python}`` is this Python,
    ``{tmskills}`` the tmskills command line of this Python); ``after``: the stages whose
    outputs it reads; ``configs``: files whose bytes are inputs; ``sources``: files and folders
    of code (every ``.py`` under a folder) whose bytes are inputs; ``adopt``: a function of the
    root that says why the existing outputs record the current inputs (or returns None);
    ``publish``: a function of the root run after the commands that writes docs blocks and
    returns ``{block: [figures that moved]}``; ``label_sources``: the stage makes the power labels
    (its stamp records the hash of :data:`tmskills.docs_blocks.LABEL_SOURCES`); ``stdout``: a
    file (relative to the root) that receives the commands' standard output instead of the log,
    written only when they all succeed; ``optional``: upstream stages whose outputs it uses where
    they exist and their stage is not missing in the run (``build`` makes the commands from the
    set of those available; which were used is an input, so a later run with more reruns it).
    """

    name: str
    help: str
    commands: tuple[tuple[str, ...], ...] = ()
    outputs: tuple[Output, ...] = ()
    after: tuple[str, ...] = ()
    configs: tuple[str, ...] = ()
    sources: tuple[str, ...] = ()
    adopt: Callable[[Path], str | None] | None = None
    publish: Callable[[Path], dict] | None = None
    label_sources: bool = False
    stdout: str | None = None
    optional: tuple[str, ...] = ()
    build: Callable[[set], tuple] | None = None

    def commands_for(self, available: set) -> tuple[tuple[str, ...], ...]:
        """The commands, given which ``optional`` upstream stages are available in this run."""
        return self.commands if self.build is None else self.build(set(available))


@dataclass
class Assessment:
    """A stage's state now: ``fresh``, ``stale``, ``missing`` (outputs absent), ``adoptable`` or
    ``blocked`` (an upstream output absent), and why."""

    state: str
    reasons: list[str] = field(default_factory=list)
    inputs: dict | None = None
    outputs: dict | None = None
    files: dict | None = None
    commands: tuple = ()
    unused: tuple = ()  # optional upstream stages not available


@dataclass
class Result:
    stage: str
    outcome: str
    reason: str = ""
    wall_s: float = 0.0
    log: str | None = None
    moved: dict = field(default_factory=dict)
    made_s: float | None = None  # the wall time recorded in the stamp (of the run that made it)


# --------------------------------------------------------------------------- digests


class Digests:
    """Output digests of one root, computed once each until :meth:`forget`."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self._cache: dict[tuple[str, str], str | None] = {}

    def forget(self) -> None:
        self._cache.clear()

    def of(self, output: Output) -> str | None:
        """The output's digest, or None where it does not exist (or is incomplete)."""
        key = (output.kind, output.path)
        if key not in self._cache:
            self._cache[key] = self._compute(output)
        return self._cache[key]

    def absent(self, output: Output) -> str:
        """Why an output has no digest, as a phrase after its path."""
        path = self.root / output.path.split("#")[0]
        if output.kind == "dataset" and (path / "manifest.json").is_file():
            return "is not a complete dataset (its collection has not finished)"
        if output.kind == "calibration" and (path / "model.pt").is_file():
            return "holds no calibration (tmskills calibrate has not run on it)"
        if output.kind in ("model", "calibration") and path.is_dir():
            return "has no model.pt (its training has not finished)"
        if output.kind == "block" and path.is_file():
            return "has no generated block of known provenance by that name"
        return "does not exist"

    def _compute(self, output: Output) -> str | None:
        path = self.root / output.path.split("#")[0]
        if output.kind == "file":
            return docs_blocks.digest(path.read_bytes()) if path.is_file() else None
        if output.kind == "dataset":
            manifest = path / "manifest.json"
            if not manifest.is_file():
                return None
            try:
                if not json.loads(manifest.read_bytes()).get("complete"):
                    return None
            except ValueError:
                return None
            return docs_blocks.dataset_digest(path)
        if output.kind in ("model", "calibration"):
            if not (path / "model.pt").is_file() and not (path.is_file() and path.suffix == ".pt"):
                return None
            from tmskills.learn.checkpoint import load_checkpoint, model_file, weights_digest

            try:
                ckpt = load_checkpoint(model_file(path))
            except UserError:
                return None
            if output.kind == "model":
                return weights_digest(ckpt["state_dict"])[: docs_blocks.DIGITS]
            calibration = ckpt.get("calibration")
            return None if calibration is None else docs_blocks.digest(json.dumps(calibration, sort_keys=True))
        if output.kind == "block":
            name = output.path.split("#", 1)[1]
            if not path.is_file():
                return None
            for block in docs_blocks.read_blocks(path):
                if block.name == name and block.stamp.get("provenance") != docs_blocks.UNKNOWN:
                    return docs_blocks.content_hash(block.content)
            return None
        raise ValueError(f"unknown output kind {output.kind!r}")


def expand(command: tuple[str, ...]) -> list[str]:
    """A stage's command as it runs: ``{python}`` and ``{tmskills}`` for this interpreter's."""
    argv = []
    for arg in command:
        if arg == "{tmskills}":
            argv += [sys.executable, "-m", "tmskills.cli"]
        elif arg == "{python}":
            argv.append(sys.executable)
        else:
            argv.append(arg)
    return argv


def shown(command: tuple[str, ...]) -> str:
    """A stage's command as a user would type it."""
    return " ".join({"{tmskills}": "tmskills", "{python}": "python"}.get(a, a) for a in command)


# --------------------------------------------------------------------------- stamps


def stamp_path(root: Path, name: str) -> Path:
    return Path(root) / STATE_DIR / f"{name}.json"


def log_path(root: Path, name: str) -> Path:
    return Path(root) / STATE_DIR / "logs" / f"{name}.log"


def read_stamp(root: Path, name: str) -> dict | None:
    path = stamp_path(root, name)
    try:
        stamp = json.loads(path.read_bytes())
    except FileNotFoundError:
        return None
    except (ValueError, UnicodeDecodeError):
        return None  # a damaged stamp is no stamp: the stage runs again
    return stamp if isinstance(stamp, dict) and stamp.get("version") == STAMP_VERSION else None


def source_files(stage: Stage, root: Path) -> dict[str, str]:
    root = Path(root)
    return {
        f.relative_to(root).as_posix(): docs_blocks.digest(f.read_bytes())
        for f in docs_blocks.files_of(stage.sources, root)
    }


def fingerprints(stage: Stage, stages: dict[str, Stage], root: Path, digests: Digests, absent=frozenset()):
    """The stage's input fingerprints, its source files' digests, its commands and the optional
    upstream stages it goes without (those in ``absent`` or without outputs); raises LookupError
    naming a required upstream output that does not exist."""
    root = Path(root)
    unused = tuple(
        up for up in stage.optional if up in absent or any(digests.of(o) is None for o in stages[up].outputs)
    )
    commands = stage.commands_for(set(stage.optional) - set(unused))
    inputs = {"commands": docs_blocks.digest(json.dumps([list(c) for c in commands]))}
    for config in stage.configs:
        path = root / config
        inputs[f"config {config}"] = docs_blocks.digest(path.read_bytes()) if path.is_file() else "absent"
    for up in stage.after:
        for out in stages[up].outputs:
            value = digests.of(out)
            if value is None:
                raise LookupError(f"needs {up}: {out.path} {digests.absent(out)}")
            inputs[f"{up}: {out.path}"] = value
    for up in stage.optional:
        for out in stages[up].outputs:
            inputs[f"{up}: {out.path}"] = "not used" if up in unused else str(digests.of(out))
    if stage.publish is not None:  # the label-sources hash its blocks' stamps carry
        inputs["label sources of the labels"] = recorded_labels(root)
    files = source_files(stage, root)
    inputs["sources"] = docs_blocks.digest(json.dumps(files, sort_keys=True))
    return inputs, files, commands, unused


def recorded_labels(root: Path) -> str:
    """The label-sources hash the labelling stage's stamp recorded (``unknown`` without one)."""
    for path in sorted((Path(root) / STATE_DIR).glob("*.json")):
        try:
            stamp = json.loads(path.read_bytes())
        except (OSError, ValueError):
            continue
        if isinstance(stamp, dict) and "label_sources" in stamp:
            return str(stamp["label_sources"])
    return docs_blocks.UNKNOWN


def _changes(stamp: dict, inputs: dict, files: dict) -> list[str]:
    """Which inputs differ from the stamp's, one phrase each."""
    old = stamp.get("inputs", {})
    reasons = []
    for key, value in inputs.items():
        if old.get(key) == value:
            continue
        if key == "sources":
            before = stamp.get("source_files", {})
            changed = sorted(k for k in files if k in before and before[k] != files[k])
            added = sorted(set(files) - set(before))
            removed = sorted(set(before) - set(files))
            for what, names in (("changed", changed), ("new", added), ("removed", removed)):
                if names:
                    more = f" and {len(names) - 3} more" if len(names) > 3 else ""
                    reasons.append(f"source {what}: {', '.join(names[:3])}{more}")
        elif key == "commands":
            reasons.append("its commands changed")
        elif key.startswith("config "):
            reasons.append(f"{key[len('config ') :]} changed")
        else:
            reasons.append(f"input {key} changed" if key in old else f"new input {key}")
    reasons += [f"input {key} is gone" for key in old if key not in inputs]
    return reasons


def assess(stage: Stage, stages: dict[str, Stage], root: Path, digests: Digests, absent=frozenset()) -> Assessment:
    """The stage's state: fresh, stale, missing, adoptable or blocked, with the reasons (``absent``:
    the stages missing in this run, which an optional input goes without)."""
    try:
        inputs, files, commands, unused = fingerprints(stage, stages, root, digests, absent)
    except LookupError as exc:
        return Assessment("blocked", [str(exc)])
    outputs = {o.path: digests.of(o) for o in stage.outputs}
    gone = [o for o in stage.outputs if outputs[o.path] is None]
    extra = dict(commands=commands, unused=unused)
    if gone:
        return Assessment("missing", [f"{o.path} {digests.absent(o)}" for o in gone], inputs, outputs, files, **extra)
    stamp = read_stamp(root, stage.name)
    if stamp is None:
        why = stage.adopt(Path(root)) if stage.adopt is not None else None
        if why:
            return Assessment("adoptable", [why], inputs, outputs, files, **extra)
        return Assessment(
            "stale",
            [f"no stamp (made outside `tmskills reproduce`; `--adopt {stage.name}` keeps it)"],
            inputs,
            outputs,
            files,
            **extra,
        )
    reasons = _changes(stamp, inputs, files)
    recorded = stamp.get("outputs", {})
    reasons += [f"{p} changed since its stamp" for p, d in outputs.items() if recorded.get(p) != d]
    return Assessment("stale" if reasons else "fresh", reasons, inputs, outputs, files, **extra)


def write_stamp(root: Path, stage: Stage, a: Assessment, status: str, wall_s: float | None, note: str = "") -> None:
    stamp = {
        "version": STAMP_VERSION,
        "stage": stage.name,
        "status": status,
        "note": note,
        "inputs": a.inputs,
        "source_files": a.files,
        "outputs": a.outputs,
        "wall_s": None if wall_s is None else round(wall_s, 3),  # None: adopted, made outside
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "commit": docs_blocks.commit(Path(root)),
    }
    if stage.label_sources:
        stamp["label_sources"] = docs_blocks.label_sources_hash(Path(root))
    atomic_write_json(stamp_path(root, stage.name), stamp)


# --------------------------------------------------------------------------- running


class Interrupted(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C is: the running stage is stopped and reported."""


def _raise_interrupted(signum, frame):
    raise Interrupted(signal.Signals(signum).name)


def run_commands(stage: Stage, root: Path, env: dict, commands=None) -> int:
    """Run the stage's commands (``commands``: as built for this run), output to its log; the
    first non-zero status, or 0."""
    commands = stage.commands if commands is None else commands
    log = log_path(root, stage.name)
    log.parent.mkdir(parents=True, exist_ok=True)
    target = None if stage.stdout is None else Path(root) / stage.stdout
    partial = None if target is None else target.with_name(f".{target.name}.partial")
    with open(log, "w") as fh:
        if partial is not None:
            partial.parent.mkdir(parents=True, exist_ok=True)
        out = fh if partial is None else open(partial, "w")  # noqa: SIM115 (closed in the finally)
        done = False
        try:
            for command in commands:
                fh.write(f"$ {shown(command)}" + (f" > {stage.stdout}" if partial is not None else "") + "\n")
                fh.flush()
                proc = subprocess.Popen(
                    expand(command), cwd=root, stdout=out, stderr=fh, env=env, start_new_session=True
                )
                try:
                    status = proc.wait()
                except BaseException:
                    _stop(proc)
                    fh.write(f"\n[tmskills reproduce: interrupted; stopped {shown(command)}]\n")
                    raise
                if status != 0:
                    fh.write(f"\n[tmskills reproduce: {shown(command)} exited with status {status}]\n")
                    return status
            done = True
        finally:
            if partial is not None:
                out.close()
                if done and target is not None:
                    os.replace(partial, target)
                else:
                    partial.unlink(missing_ok=True)
    return 0


def _stop(proc: subprocess.Popen) -> None:
    """SIGTERM to the command's process group, SIGKILL after 30 s."""
    for sig, wait_s in ((signal.SIGTERM, 30.0), (signal.SIGKILL, 10.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(wait_s)
            return
        except subprocess.TimeoutExpired:
            continue


def select(stages: list[Stage], only=None, until=None, skip=(), adopt=()) -> tuple[set, set]:
    """The names to run and the names skipped; a name that is no stage is a UserError."""
    names = [s.name for s in stages]
    for flag, given in (
        ("--only", only or ()),
        ("--until", [until] if until else ()),
        ("--skip", skip),
        ("--adopt", adopt),
    ):
        unknown = [g for g in given if g not in names]
        if unknown:
            raise UserError(f"{flag} {' '.join(unknown)}: no such stage (the stages: {', '.join(names)})")
    if only and until:
        raise UserError("--only and --until together: give one (--until STAGE runs every stage up to STAGE)")
    chosen = set(only) if only else set(names[: names.index(until) + 1]) if until else set(names)
    return chosen - set(skip), set(skip)


def assess_all(stages: list[Stage], root: Path) -> list[tuple[Stage, Assessment]]:
    table = {s.name: s for s in stages}
    digests = Digests(root)
    return [(s, assess(s, table, root, digests)) for s in stages]


def run(
    stages: list[Stage],
    root: Path,
    *,
    only=None,
    until=None,
    skip=(),
    adopt=(),
    dry_run: bool = False,
    note: Callable[[str], None] = print,
    env: dict | None = None,
) -> tuple[int, list[Result]]:
    """Run the pipeline; returns the exit status (0, 1 after a failed stage, 130 interrupted) and
    the results, which are also written as ``runs/.reproduce/report.md`` and ``report.json``."""
    root = Path(root)
    chosen, skipped = select(stages, only, until, skip, adopt)
    table = {s.name: s for s in stages}
    digests = Digests(root)
    for name in adopt:  # refused before anything runs: adoption keeps outputs that exist
        absent = [o for o in table[name].outputs if digests.of(o) is None]
        if absent:
            what = "; ".join(f"{o.path} {digests.absent(o)}" for o in absent)
            raise UserError(f"--adopt {name}: {what}; there is nothing to adopt (run it instead)")
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")} if env is None else env
    if dry_run:
        return 0, _dry_run(stages, table, root, digests, chosen, skipped, set(adopt), note)
    with exclusive_folder(root / STATE_DIR, LOCK, "tmskills reproduce"):
        previous = {sig: signal.signal(sig, _raise_interrupted) for sig in (signal.SIGTERM,)}
        try:
            status, results = _run(stages, table, root, digests, chosen, skipped, set(adopt), note, env)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        write_report(root, results)
    note(report_markdown(results))
    return status, results


def _missing_upstream(stage: Stage, outcome: dict[str, str]) -> str | None:
    for up in stage.after:
        if outcome.get(up) in (MISSING, FAILED, INTERRUPTED):
            return up
    return None


def _run(stages, table, root, digests, chosen, skipped, adopt, note, env):
    results: list[Result] = []
    outcome: dict[str, str] = {}
    total = len(stages)

    def absent():
        return frozenset(n for n, o in outcome.items() if o in (MISSING, FAILED, INTERRUPTED))

    for i, stage in enumerate(stages, 1):
        head = f"[{i}/{total}] {stage.name}"
        up = _missing_upstream(stage, outcome)
        if stage.name in skipped:
            results.append(Result(stage.name, MISSING, "skipped (--skip)"))
        elif up is not None:
            results.append(Result(stage.name, MISSING, f"not run: it needs {up}, which is {outcome[up]} in this run"))
        else:
            a = assess(stage, table, root, digests, absent())
            made = (read_stamp(root, stage.name) or {}).get("wall_s")
            if a.state == "fresh":
                results.append(Result(stage.name, REUSED, "inputs unchanged", made_s=made))
            elif stage.name not in chosen:
                results.append(Result(stage.name, MISSING, f"not selected; {a.state}: {'; '.join(a.reasons)}"))
            elif a.state == "blocked":
                results.append(Result(stage.name, MISSING, f"blocked: {'; '.join(a.reasons)}"))
            elif a.state == "adoptable" or (stage.name in adopt and a.state in ("stale", "adoptable")):
                why = a.reasons[0] if a.state == "adoptable" else "adopted by hand (--adopt): existing outputs kept"
                write_stamp(root, stage, a, ADOPTED, None, why)
                results.append(Result(stage.name, ADOPTED, why))
            else:
                why = "; ".join(a.reasons) + (f"; without {', '.join(a.unused)} (missing)" if a.unused else "")
                note(f"{head}: running ({why}); log {log_path(root, stage.name).relative_to(root)}")
                results.append(_run_stage(stage, table, root, digests, env, why, note, head, a, absent()))
        outcome[stage.name] = results[-1].outcome
        if results[-1].outcome != REGENERATED:
            note(f"{head}: {results[-1].outcome}" + (f" ({results[-1].reason})" if results[-1].reason else ""))
        if results[-1].outcome in (FAILED, INTERRUPTED):
            rest = stages[i:]
            results += [Result(s.name, MISSING, f"not run: {stage.name} {results[-1].outcome}") for s in rest]
            return (130 if results[-len(rest) - 1].outcome == INTERRUPTED else 1), results
    return 0, results


def _run_stage(stage, table, root, digests, env, why, note, head, before: Assessment, absent) -> Result:
    log = log_path(root, stage.name)
    rel_log = log.relative_to(root).as_posix()
    stamp_path(root, stage.name).unlink(missing_ok=True)  # an interrupted stage is never taken for done
    blocks_before = _block_contents(root, stage)
    start = time.perf_counter()
    try:
        status = run_commands(stage, root, env, before.commands)
    except (KeyboardInterrupt, Interrupted):
        wall = time.perf_counter() - start
        return Result(
            stage.name, INTERRUPTED, f"interrupted after {wall:.0f} s; run again to resume here", wall, rel_log
        )
    wall = time.perf_counter() - start
    if status != 0:
        return Result(stage.name, FAILED, f"exited with status {status}: see {rel_log}", wall, rel_log)
    digests.forget()
    a = assess(stage, table, root, digests, absent)
    if a.state in ("missing", "blocked") and stage.publish is None:
        return Result(stage.name, FAILED, f"finished but {'; '.join(a.reasons)}: see {rel_log}", wall, rel_log)
    moved: dict = {}
    if stage.publish is not None:
        try:
            moved = stage.publish(Path(root)) or {}
        except (UserError, OSError) as exc:
            with open(log, "a") as fh:
                fh.write(f"\n[tmskills reproduce: writing the docs blocks failed: {exc}]\n")
            return Result(stage.name, FAILED, f"writing its docs blocks failed: {exc}", wall, rel_log)
        digests.forget()
        a = assess(stage, table, root, digests, absent)
        if a.state in ("missing", "blocked"):
            return Result(stage.name, FAILED, f"published, but {'; '.join(a.reasons)}", wall, rel_log)
    after = _block_contents(root, stage)
    for key, old in blocks_before.items():  # blocks a command wrote itself (train_rl.py --update-readme)
        if key not in moved and key in after:
            moved[key] = docs_blocks.moved_figures(old, after[key])
    wall = time.perf_counter() - start
    write_stamp(root, stage, a, REGENERATED, wall, why)
    note(f"{head}: regenerated in {_duration(wall)}")
    return Result(stage.name, REGENERATED, why, wall, rel_log, moved)


def _block_contents(root: Path, stage: Stage) -> dict[str, str]:
    """The current content of the stage's docs-block outputs, by ``PAGE#NAME``."""
    out = {}
    for o in stage.outputs:
        if o.kind != "block":
            continue
        page, name = o.path.split("#", 1)
        try:
            blocks = {b.name: b.content for b in docs_blocks.read_blocks(Path(root) / page)}
        except (OSError, UserError):
            continue
        if name in blocks:
            out[o.path] = blocks[name]
    return out


def _dry_run(stages, table, root, digests, chosen, skipped, adopt, note) -> list[Result]:
    """What a run would do, without running or writing anything."""
    results: list[Result] = []
    outcome: dict[str, str] = {}
    for stage in stages:
        up = _missing_upstream(stage, outcome)
        upstream_runs = any(outcome.get(u) == WOULD_RUN for u in stage.after + stage.optional)
        if stage.name in skipped:
            r = Result(stage.name, MISSING, "skipped (--skip)")
        elif up is not None:
            r = Result(stage.name, MISSING, f"not run: it needs {up}, which would be {outcome[up]}")
        elif upstream_runs and stage.name in chosen:
            ups = [u for u in stage.after + stage.optional if outcome.get(u) == WOULD_RUN]
            r = Result(stage.name, WOULD_RUN, f"once {', '.join(ups)} {'has' if len(ups) == 1 else 'have'} run")
        elif upstream_runs:
            r = Result(stage.name, MISSING, "not selected; its inputs would change")
        else:
            a = assess(stage, table, root, digests, frozenset(n for n, o in outcome.items() if o == MISSING))
            if a.state == "fresh":
                r = Result(stage.name, REUSED, "inputs unchanged")
            elif stage.name not in chosen:
                r = Result(stage.name, MISSING, f"not selected; {a.state}: {'; '.join(a.reasons)}")
            elif a.state == "blocked":
                r = Result(stage.name, MISSING, f"blocked: {'; '.join(a.reasons)}")
            elif a.state == "adoptable" or (stage.name in adopt and a.state in ("stale", "adoptable")):
                r = Result(stage.name, ADOPTED, a.reasons[0] if a.state == "adoptable" else "--adopt")
            else:
                unused = f"; without {', '.join(a.unused)} (missing)" if a.unused else ""
                r = Result(stage.name, WOULD_RUN, "; ".join(a.reasons) + unused)
        outcome[stage.name] = r.outcome
        results.append(r)
        note(f"{stage.name}: {r.outcome} ({r.reason})")
        if r.outcome == WOULD_RUN:
            skipped_now = frozenset(n for n, o in outcome.items() if o == MISSING)
            available = {u for u in stage.optional if u not in skipped_now}
            for command in stage.commands_for(available):
                note(f"    $ {shown(command)}")
            if stage.publish is not None:
                note(
                    f"    then writes its docs blocks ({', '.join(o.path for o in stage.outputs if o.kind == 'block')})"
                )
    counts: dict[str, int] = {}
    for r in results:
        counts[r.outcome] = counts.get(r.outcome, 0) + 1
    note("dry run (nothing ran, nothing written): " + ", ".join(f"{n} {k}" for k, n in counts.items()))
    return results


# --------------------------------------------------------------------------- listing and report


def list_stages(stages: list[Stage], root: Path) -> str:
    """The stages in order, each with its state and why (the output of ``--list``)."""
    rows = assess_all(stages, root)
    width = max(len(s.name) for s, _ in rows)
    lines = [f"{'stage':<{width}}  {'state':<9}  why", f"{'-' * width}  {'-' * 9}  ---"]
    for stage, a in rows:
        why = "; ".join(a.reasons)
        if a.state == "fresh":
            stamp = read_stamp(root, stage.name) or {}
            made = "" if stamp.get("wall_s") is None else f" in {_duration(stamp['wall_s'])}"
            why = f"inputs and outputs as stamped: {stamp.get('status')} {stamp.get('finished_utc')}{made}"
        lines.append(f"{stage.name:<{width}}  {a.state:<9}  {why}")
    return "\n".join(lines)


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "–"
    if seconds < 60:
        return f"{seconds:.1f} s"
    return f"{int(seconds // 60)} min {int(seconds % 60)} s"


def report_markdown(results: list[Result]) -> str:
    counts: dict[str, int] = {}
    for r in results:
        counts[r.outcome] = counts.get(r.outcome, 0) + 1
    total = sum(r.wall_s for r in results)
    lines = [
        "# tmskills reproduce: report",
        "",
        f"Finished {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; "
        + ", ".join(f"{n} {k}" for k, n in counts.items())
        + f"; {_duration(total)} of stages in this run.",
        "",
    ]
    if not any(r.outcome in (REGENERATED, ADOPTED, FAILED, INTERRUPTED) for r in results):
        lines += ["Nothing regenerated: every stage run is current (its inputs unchanged).", ""]
    lines += [
        "| stage | outcome | wall (this run) | wall (when made) | why |",
        "|---|---|---|---|---|",
    ]
    for r in results:
        why = r.reason.replace("|", "\\|") + (f" (log {r.log})" if r.outcome in (FAILED, INTERRUPTED) else "")
        lines.append(
            f"| {r.stage} | {r.outcome} | {_duration(r.wall_s) if r.wall_s else '–'} | {_duration(r.made_s)} | {why} |"
        )
    moved = [(r.stage, block, lines_) for r in results for block, lines_ in r.moved.items()]
    lines += ["", "## Published figures that moved", ""]
    if not moved:
        lines.append("None: no generated block's figures changed in this run.")
    for stage, block, changes in moved:
        if changes:
            lines.append(f"- **{block}** ({stage}): " + "; ".join(changes))
        else:
            lines.append(f"- {block} ({stage}): rewritten, no figure moved")
    failed = [r for r in results if r.outcome in (FAILED, INTERRUPTED)]
    for r in failed:
        lines += ["", f"Stage **{r.stage}** {r.outcome}: {r.reason}. `tmskills reproduce` again resumes there."]
    return "\n".join(lines) + "\n"


def write_report(root: Path, results: list[Result]) -> None:
    """``report.md`` and ``report.json`` of this run, and a copy of the markdown under ``reports/`` (one per run)."""
    state = Path(root) / STATE_DIR
    text = report_markdown(results)
    atomic_write_text(state / "report.md", text)
    atomic_write_text(state / "reports" / time.strftime("%Y%m%dT%H%M%SZ.md", time.gmtime()), text)
    atomic_write_json(
        state / "report.json",
        {
            "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "stages": [
                {
                    "stage": r.stage,
                    "outcome": r.outcome,
                    "reason": r.reason,
                    "wall_s": round(r.wall_s, 3),
                    "made_wall_s": r.made_s,
                    "log": r.log,
                    "moved": r.moved,
                }
                for r in results
            ],
        },
    )
