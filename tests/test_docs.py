"""The README and the pages under docs/, read as a newcomer runs them: every relative link and
picture points at a file; every ``tmskills`` command and sub-command they name exists (its
``--help`` runs), every flag they give it is one of its own, the commands of their bash blocks
parse as written; every ``make`` target is in the Makefile; every script exists and takes the
flags given to it; every repository file they name exists; every ``runs/demo/...`` path starts
with a folder or file that ``make demo`` writes (read from the demo's stages, not by running it);
no page names a path of the machine it was written on or narrates history (CHANGELOG.md does).

Commands are read from the pages' shell and text blocks (a synopsis's continuation lines joined
to their command) and from inline code that starts with ``tmskills``, ``make`` or ``python``.
Nothing here runs a command: the parser is called in-process and the scripts' ``--help`` in one
subprocess (a few seconds in all).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")  # [text](target) and ![alt](target)

FENCE = re.compile(r"^```([A-Za-z]*)\n(.*?)^```", re.S | re.M)
SHELL_FENCES = {"bash", "sh", "shell", "console", "text", ""}  # a text block holds synopses
RUNNABLE_FENCES = {"bash", "sh", "shell", "console"}  # lines run as written, values and all
INLINE = re.compile(r"(?<!`)`([^`\n]+)`(?!`)")
COMMENT = re.compile(r"(^|\s)#.*$")
# A command as a reader types it: `tmskills ...`, `make ...`, `python scripts/...`, maybe from .venv.
COMMAND = re.compile(r"^(?:\$\s+)?(?:\.venv/bin/)?(tmskills|make|python3?)(?=\s|$)")
FLAG = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")
WORD = re.compile(r"[a-z][a-z0-9-]*")
# A path in the repository (files of the checkout, not outputs of a run): configs/..., scripts/...
REPO_PATH = re.compile(r"(?<![\w./-])((?:configs|scripts|docs|tests|envs|\.ci)/[\w./*-]*[\w*/])")
# Package paths only where they are unmistakably files or folders (tmskills/Wiping-v0 is an env id).
PACKAGE_PATH = re.compile(r"(?<![\w./-])(tmskills/[\w/]*?(?:\.py|/))(?![\w.])")
DEMO_PATH = re.compile(r"(?<![\w./-])runs/demo((?:/[\w.-]+)*)/?")


@dataclass(frozen=True)
class Command:
    page: str
    text: str  # as written: comments dropped, continuation lines joined
    runnable: bool  # from a bash block: it runs as written (a synopsis or prose mention does not)

    @property
    def words(self) -> list[str]:
        words = self.text.split()
        if words[0] == "$":
            words = words[1:]
        return [words[0].removeprefix(".venv/bin/"), *words[1:]]


def commands_of(page: str, text: str) -> list[Command]:
    """Every command a page names: the lines of its shell and text blocks (with their
    continuation lines) and its inline code that starts with a command."""
    found = []
    for block in FENCE.finditer(text):
        if block.group(1) not in SHELL_FENCES:
            continue
        runnable = block.group(1) in RUNNABLE_FENCES
        current: str | None = None
        for line in block.group(2).splitlines():
            code = COMMENT.sub("", line).rstrip()
            if not code.strip():
                continue
            continued = current is not None and (line[:1].isspace() or current.endswith("\\"))
            if continued and not COMMAND.match(code.strip()):
                current = f"{current.removesuffix(chr(92)).rstrip()} {code.strip()}"
                continue
            if current is not None:
                found.append(Command(page, current, runnable))
            current = code.strip() if COMMAND.match(code.strip()) else None
        if current is not None:
            found.append(Command(page, current, runnable))
    for span in INLINE.finditer(FENCE.sub("", text)):
        code = span.group(1).strip()
        if COMMAND.match(code):
            found.append(Command(page, code, False))
    return found


def all_commands() -> list[Command]:
    return [c for page in PAGES for c in commands_of(page.relative_to(ROOT).as_posix(), page.read_text())]


# ------------------------------------------------------------------------------ tmskills
def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    return {
        name: p
        for action in parser._actions
        if isinstance(action, argparse._SubParsersAction)
        for name, p in action.choices.items()
    }


def resolve(parser: argparse.ArgumentParser, words: list[str]):
    """(the command's path, e.g. ["franka", "collect"], its parser, the words after it, the
    global flags before it); path None for a mention that names no command (``tmskills
    COMMAND ...``, or a quoted message such as ``tmskills collect: ...``)."""
    i, global_flags = 1, []
    while i < len(words) and words[i].startswith("-"):
        global_flags.append(words[i])
        i += 1
    if i == len(words) or not WORD.fullmatch(words[i]):
        return None, parser, [], global_flags
    path, current = [words[i]], parser
    subs = _subcommands(current)
    if words[i] not in subs:
        return path, None, words[i + 1 :], global_flags
    current = subs[words[i]]
    i += 1
    subs = _subcommands(current)
    if i < len(words) and words[i] in subs:
        path.append(words[i])
        current = subs[words[i]]
        i += 1
    return path, current, words[i:], global_flags


def tmskills_findings(parser: argparse.ArgumentParser, cmds: list[Command]) -> list[str]:
    """What is wrong with the ``tmskills`` commands: an unknown command, a flag it does not take,
    a runnable line its parser refuses."""
    findings = []
    for c in cmds:
        words = c.words
        if words[0] != "tmskills" or (len(words) > 1 and words[1].endswith(":")):
            continue  # another program, or a quoted message ("tmskills franka: stopped safely")
        path, sub, rest, global_flags = resolve(parser, words)
        for flag in FLAG.findall(" ".join(global_flags)):
            if flag not in parser._option_string_actions:
                findings.append(f"{c.page}: `{c.text}`: tmskills takes no {flag}")
        if path is None:
            continue
        if sub is None:
            findings.append(f"{c.page}: `{c.text}`: there is no command tmskills {path[0]}")
            continue
        name = " ".join(path)
        for flag in FLAG.findall(" ".join(rest)):
            if flag not in sub._option_string_actions:
                findings.append(f"{c.page}: `{c.text}`: tmskills {name} takes no {flag}")
        if c.runnable and "$" not in c.text:  # a shell variable's value is the shell's to give
            err = io.StringIO()
            try:
                with contextlib.redirect_stderr(err):
                    _, unknown = parser.parse_known_args(words[1:])
            except SystemExit:
                findings.append(f"{c.page}: `{c.text}`: refused: {err.getvalue().strip().splitlines()[-1]}")
                continue
            if unknown:
                findings.append(f"{c.page}: `{c.text}`: tmskills {name} does not take {unknown}")
    return findings


@pytest.fixture(scope="module")
def parser():
    from tmskills.cli import build_parser

    return build_parser()


def named_commands() -> list[list[str]]:
    """Each command path the docs name, once (["collect"], ["franka", "collect"])."""
    from tmskills.cli import COMMANDS

    paths = set()
    for c in all_commands():
        words = [w for w in c.words if not w.startswith("-")]
        if words[0] != "tmskills" or len(words) < 2 or words[1] not in COMMANDS:
            continue
        paths.add((words[1],))
        if words[1] == "franka" and len(words) > 2 and words[2] == "collect":
            paths.add(("franka", "collect"))
    return [list(p) for p in sorted(paths)]


@pytest.mark.parametrize("path", named_commands(), ids=" ".join)
def test_every_command_the_docs_name_exists_and_its_help_runs(parser, path):
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exc:
        parser.parse_args([*path, "--help"])
    assert exc.value.code == 0
    assert out.getvalue().startswith(f"usage: tmskills {' '.join(path)}")


def test_every_flag_the_docs_give_a_command_is_its_own_and_bash_blocks_parse(parser):
    findings = tmskills_findings(parser, all_commands())
    assert not findings, "\n".join(findings)


def test_the_command_check_finds_a_wrong_command_a_wrong_flag_and_a_refused_value(parser):
    page = (
        "`tmskills colect --out x` and `tmskills train --data d --epoch 3`\n"
        "```text\ntmskills plan --surface S [--seed N]\n              [--no-such-flag]\n```\n"
        "```bash\ntmskills collect --backend dask   # a value argparse refuses\n```\n"
        "`tmskills collect: ray: joined` and `tmskills --debug COMMAND ...` are no commands\n"
    )
    findings = tmskills_findings(parser, commands_of("page.md", page))
    assert len(findings) == 4, findings
    for expected in (
        "no command tmskills colect",
        "tmskills train takes no --epoch",
        "takes no --no-such-flag",
        "dask",
    ):
        assert any(expected in f for f in findings), (expected, findings)


# ------------------------------------------------------------------------------ make
def make_targets() -> set[str]:
    targets = set()
    for line in (ROOT / "Makefile").read_text().splitlines():
        rule = re.match(r"^([A-Za-z0-9_-][A-Za-z0-9_ .-]*?)\s*:(?!=)", line)
        if rule:
            targets.update(rule.group(1).split())
    return targets


def make_findings(cmds: list[Command], targets: set[str]) -> list[str]:
    findings = []
    for c in cmds:
        words = c.words
        if words[0] != "make":
            continue
        for word in words[1:]:
            if "=" in word or word.startswith("-") or not WORD.fullmatch(word):
                continue  # a variable (RL_ARGS=...), an option, or a quoted value's rest
            if word not in targets:
                findings.append(f"{c.page}: `{c.text}`: the Makefile has no target {word}")
    return findings


def test_every_make_target_the_docs_name_is_in_the_makefile():
    targets = make_targets()
    assert {"demo", "test", "lint", "collect", "train"} <= targets
    findings = make_findings(all_commands(), targets)
    assert not findings, "\n".join(findings)
    assert make_findings(commands_of("p.md", "`make colect train`"), targets) == [
        "p.md: `make colect train`: the Makefile has no target colect"
    ]


# ------------------------------------------------------------------------------ scripts
def script_uses(cmds: list[Command]) -> dict[str, list[Command]]:
    """``{script path: the commands that run it}`` for ``python scripts/X.py ...``."""
    uses: dict[str, list[Command]] = {}
    for c in cmds:
        words = c.words
        if words[0] in ("python", "python3") and len(words) > 1 and words[1].endswith(".py"):
            uses.setdefault(words[1], []).append(c)
    return uses


def test_every_script_the_docs_name_exists_and_takes_the_flags_given_it():
    uses = script_uses(all_commands())
    assert "scripts/reference_rollout.py" in uses
    missing = [f"{c.page}: `{c.text}`: no file {s}" for s, cs in uses.items() for c in cs if not (ROOT / s).is_file()]
    assert not missing, "\n".join(missing)
    # Every script's --help in one fresh process (the scripts pin thread counts at import).
    probe = (
        "import contextlib, io, json, runpy, sys\n"
        "helps = {}\n"
        "for path in sys.argv[1:]:\n"
        "    sys.argv, out = [path, '--help'], io.StringIO()\n"
        "    try:\n"
        "        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):\n"
        "            runpy.run_path(path, run_name='__main__')\n"
        "        code = None\n"
        "    except SystemExit as exc:\n"
        "        code = exc.code\n"
        "    helps[path] = (code, out.getvalue())\n"
        "print(json.dumps(helps))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe, *sorted(uses)], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-2000:]
    helps = json.loads(done.stdout.splitlines()[-1])
    findings = []
    for script, cmds in uses.items():
        code, text = helps[script]
        if code != 0:
            findings.append(f"{script} --help exits {code}: {text.strip()[-300:]}")
            continue
        offered = set(FLAG.findall(text))
        for c in cmds:
            findings += [
                f"{c.page}: `{c.text}`: {script} takes no {f}" for f in FLAG.findall(c.text) if f not in offered
            ]
    assert not findings, "\n".join(findings)


# ------------------------------------------------------------------------------ files
def path_findings(page: str, text: str) -> list[str]:
    """The repository paths a page names that do not exist (``*`` as a glob; ``tmskills/envs/``
    and ``tmskills/configs/`` are the installed names of ``envs/`` and ``configs/``)."""
    findings = []
    named = REPO_PATH.findall(text) + PACKAGE_PATH.findall(text)
    for name in sorted(set(named)):
        local = re.sub(r"^tmskills/(envs|configs)(?=/|$)", r"\1", name)
        exists = any(ROOT.glob(local.rstrip("/"))) if "*" in local else (ROOT / local).exists()
        if not exists:
            findings.append(f"{page}: names {name}, which is not in the repository")
    return findings


def test_every_repository_file_the_docs_name_exists():
    findings = [f for page in PAGES for f in path_findings(page.relative_to(ROOT).as_posix(), page.read_text())]
    assert not findings, "\n".join(findings)
    assert path_findings("p.md", "see `configs/collect.toml`, `tmskills/envs/pool.py` and docs/*.md") == []
    assert path_findings("p.md", "`configs/colect.toml`, `scripts/nothing.py`, `tmskills/cell/none.py`") == [
        "p.md: names configs/colect.toml, which is not in the repository",
        "p.md: names scripts/nothing.py, which is not in the repository",
        "p.md: names tmskills/cell/none.py, which is not in the repository",
    ]


def demo_outputs(tmp_path, monkeypatch) -> set[str]:
    """What ``tmskills demo --out DIR`` writes at the top of DIR, read from the stages it runs
    (their ``--out``, ``--data``, ``--model`` and ``--plot``) with every stage stubbed out."""
    import tmskills.cli
    from tmskills.commands import demo

    stages: list[list[str]] = []
    monkeypatch.setattr(tmskills.cli, "main", lambda argv: stages.append(list(argv)) or 0)
    out = tmp_path / "demo"
    parsed = argparse.ArgumentParser()
    demo.add_arguments(parsed)
    with contextlib.redirect_stdout(io.StringIO()):
        assert demo.run(parsed.parse_args(["--out", str(out)])) == 0
    assert len(stages) >= 5  # collect, train, evaluate, calibrate, safety, ...
    written = set()
    for argv in stages:
        for flag, value in zip(argv, argv[1:]):
            if flag in ("--out", "--data", "--model", "--plot"):
                written.add(Path(value).relative_to(out).parts[0])
    return written


def test_the_demo_paths_the_docs_name_are_what_the_demo_writes(tmp_path, monkeypatch):
    written = demo_outputs(tmp_path, monkeypatch)
    assert {"data", "tcn"} <= written
    findings = []
    for page in PAGES:
        for rest in DEMO_PATH.findall(page.read_text()):
            top = rest.strip("/").split("/")[0]
            if top and top not in written:
                findings.append(f"{page.name}: runs/demo{rest}: make demo writes only {sorted(written)} there")
    assert not findings, "\n".join(findings)


# ------------------------------------------------------------------------------ any machine, this version
# History belongs in CHANGELOG.md; a page says what is true of this version.
HISTORY = re.compile(r"\b(?:this|last|previous|next|earlier|later) round(?:'s)?\b", re.I)
# A path or lock file of the machine a figure was measured on runs nowhere else.
MACHINE = re.compile(r"(?<![\w.~])/(?:work|tmp|home|root|Users)/[\w.-]+|\bheavy\.lock\b")


def machine_and_history_findings(page: str, text: str) -> list[str]:
    findings = []
    for number, line in enumerate(text.splitlines(), 1):
        findings += [f"{page}:{number}: names a machine's own path {m!r}" for m in MACHINE.findall(line)]
        findings += [f"{page}:{number}: narrates history ({m!r}): CHANGELOG.md takes it" for m in HISTORY.findall(line)]
    return findings


def test_the_docs_name_no_machine_specific_path_and_narrate_no_history():
    findings = [
        f for page in PAGES for f in machine_and_history_findings(page.relative_to(ROOT).as_posix(), page.read_text())
    ]
    assert not findings, "\n".join(findings)
    caught = machine_and_history_findings("p.md", "`flock /work/heavy.lock make train`, as last round; a round trip")
    assert caught == [
        "p.md:1: names a machine's own path '/work/heavy.lock'",
        "p.md:1: narrates history ('last round'): CHANGELOG.md takes it",
    ]


# ------------------------------------------------------------------------------ links
@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_of_a_page_resolves_beside_it(page):
    targets = [t.split("#")[0] for t in LINK.findall(page.read_text())]
    local = [t for t in targets if t and "://" not in t]
    missing = [t for t in local if not (page.parent / t).exists()]
    assert not missing, f"{page.name} links to missing files {missing}"


def test_the_readme_links_every_page_under_docs():
    readme = (ROOT / "README.md").read_text()
    unlinked = [p.name for p in PAGES[1:] if f"(docs/{p.name})" not in readme]
    assert not unlinked
