"""Generated blocks of the docs: tables written from result files, each stamped with where it came from.

A block is the text between two markers in a markdown page::

    <!-- gen:results-table1:begin dataset_config=7bdf795be07cc6c1 dataset=… model=… commit=… labels=… content=… -->
    | estimator | MAPE_sum % | … |
    <!-- gen:results-table1:end -->

The begin marker carries the block's **stamp**: the dataset's config hash (``dataset_config``,
the manifest's ``config_hash``), the dataset's digest (``dataset``: sha256 of its manifest, which
holds every shard's sha256; the ``manifest_hash`` a trained model records), the model's digest
(``model``: sha256 of its weights, :func:`tmskills.learn.checkpoint.weights_digest`, unchanged by
a calibration), the tmskills commit that wrote it, the hash of the label-affecting sources the
labels were made with (``labels``, :data:`LABEL_SOURCES`) and the hash of the block's own content
(``content``). A block whose origin is not known says ``provenance=unknown`` (and ``from="…"``,
what is known of it). Digests are the first 16 hex digits of the sha256.

:func:`write_block` replaces a block's content and stamp (the page written atomically; the
markers must already be there: a page's layout is the author's). :func:`check_blocks` says what
is wrong with a page's stamps, one line each; :data:`GROUPS` declares which blocks must come from
the same dataset and model. ``tests/test_docs_provenance.py`` runs the checks on the README and
docs/ (reads stamps only, runs nothing); ``tmskills reproduce`` writes the blocks.
"""

from __future__ import annotations

import hashlib
import json
import re
import subprocess
from dataclasses import dataclass
from pathlib import Path

from tmskills.errors import UserError
from tmskills.io import atomic_write_text

ROOT = Path(__file__).resolve().parents[1]
DIGITS = 16  # hex digits of a digest in a stamp

# The sources whose code decides a power label (and so every figure made from one): the
# simulated cell and its contact, the controller and tank that pay the label, the planner
# that makes the skills, and the recording of a rollout (the collection's config is hashed
# separately, as the manifest's config_hash). The expert estimate is in the tables beside it.
LABEL_SOURCES = (
    "tmskills/cell",
    "tmskills/control",
    "tmskills/skills",
    "tmskills/mujoco_c.py",
    "tmskills/execute.py",
    "tmskills/skill.py",
    "tmskills/expert.py",
    "tmskills/data/record.py",
    "tmskills/data/config.py",
)

# Stamp fields that blocks of one group must share (the commit may differ: a table regenerated
# by a later commit from the same dataset and model is of the same generation).
SHARED_FIELDS = ("dataset_config", "dataset", "model", "labels")
# Blocks that must come from the same dataset and model: the default dataset (`make collect`)
# and the default model (`make train`, runs/tcn), and everything measured with that model.
GROUPS: dict[str, tuple[str, ...]] = {
    "the default dataset and model (data/default, runs/tcn)": (
        "readme-table1",
        "results-table1",
        "results-table2",
        "results-friction",
        "results-ablation",
        "results-transfer",
        "safety-tracking",
        "safety-contact-loss",
        "safety-scenarios",
        "safety-ordinary",
        "safety-robustness",
        "area-scenarios",
        "rl-results",
    ),
}

_BEGIN = re.compile(r"^<!-- gen:(?P<name>[a-z0-9][a-z0-9_-]*):begin(?P<stamp>(?: [^\n]*?)?) -->[ \t]*$", re.M)
_END = "<!-- gen:{name}:end -->"
_ANY_END = re.compile(r"^<!-- gen:(?P<name>[a-z0-9][a-z0-9_-]*):end -->[ \t]*$", re.M)
_PAIR = re.compile(r'(?P<key>[a-z_]+)=(?:"(?P<quoted>[^"]*)"|(?P<bare>[^\s"]+))')
UNKNOWN = "unknown"


@dataclass(frozen=True)
class Block:
    """One generated block of a page: its name, stamp, content, and the line of its begin marker."""

    page: str
    name: str
    stamp: dict
    content: str
    line: int


def digest(data: bytes | str) -> str:
    """The first :data:`DIGITS` hex digits of the sha256 of ``data``."""
    return hashlib.sha256(data.encode() if isinstance(data, str) else data).hexdigest()[:DIGITS]


def _normalised(content: str) -> str:
    return "\n".join(line.rstrip() for line in content.strip("\n").splitlines())


def content_hash(content: str) -> str:
    """The hash a stamp records of its block's content (trailing spaces and outer blank lines ignored)."""
    return digest(_normalised(content))


def files_of(paths, root: Path = ROOT) -> list[Path]:
    """The ``.py`` files under each path (a folder, recursively) or the file itself, sorted."""
    found = []
    for rel in paths:
        path = Path(root) / rel
        if path.is_dir():
            found += [p for p in path.rglob("*.py") if "__pycache__" not in p.parts]
        elif path.exists():
            found.append(path)
    return sorted(set(found))


def sources_hash(paths, root: Path = ROOT) -> str:
    """One hash of the named sources: each file's path (relative to ``root``) and bytes."""
    h = hashlib.sha256()
    for file in files_of(paths, root):
        h.update(file.relative_to(root).as_posix().encode() + b"\0" + file.read_bytes() + b"\0")
    return h.hexdigest()[:DIGITS]


def label_sources_hash(root: Path = ROOT) -> str:
    """The hash of :data:`LABEL_SOURCES` in the code at ``root``."""
    return sources_hash(LABEL_SOURCES, root)


def commit(root: Path = ROOT) -> str:
    """The short commit of the checkout at ``root`` (``+dirty`` when tracked code differs), or ``unknown``."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True, timeout=30
        )
        if head.returncode != 0:
            return UNKNOWN
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", "tmskills", "envs", "scripts", "configs"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=30,
        )
        return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return UNKNOWN


def dataset_digest(data_dir) -> str:
    """The dataset's digest: sha256 of its manifest as canonical JSON (the ``manifest_hash`` a model records)."""
    from tmskills.data import manifest_of

    return digest(json.dumps(manifest_of(data_dir), sort_keys=True))


def model_digest(run) -> str:
    """The model's digest: sha256 of its weights (a calibration written into model.pt leaves it as it is)."""
    from tmskills.learn.checkpoint import load_checkpoint, model_file, weights_digest

    return weights_digest(load_checkpoint(model_file(run))["state_dict"])[:DIGITS]


# --------------------------------------------------------------------------- stamps


def format_stamp(stamp: dict) -> str:
    parts = []
    for key, value in stamp.items():
        value = str(value)
        if not re.fullmatch(r"[a-z_]+", key) or '"' in value or "-->" in value or "\n" in value:
            raise ValueError(f"stamp field {key}={value!r} cannot be written into a marker")
        parts.append(f'{key}="{value}"' if (not value or re.search(r"\s", value)) else f"{key}={value}")
    return " ".join(parts)


def parse_stamp(text: str) -> dict:
    return {m["key"]: m["quoted"] if m["quoted"] is not None else m["bare"] for m in _PAIR.finditer(text)}


def begin_marker(name: str, stamp: dict) -> str:
    stamp = {k: v for k, v in stamp.items() if k != "content"}
    return f"<!-- gen:{name}:begin {format_stamp(stamp)} -->".replace("begin  -->", "begin -->")


def unknown_stamp(content: str, known: str) -> dict:
    """The stamp of a block whose origin is not known: ``known`` says what is (one line, no quotes)."""
    return {"provenance": UNKNOWN, "from": known, "content": content_hash(content)}


# --------------------------------------------------------------------------- pages


def read_blocks(page, text: str | None = None) -> list[Block]:
    """Every generated block of ``page``; a marker without its partner, a nested or repeated block is a UserError."""
    page = Path(page)
    text = page.read_text() if text is None else text
    blocks: list[Block] = []
    names: set[str] = set()
    pos = 0
    while True:
        begin = _BEGIN.search(text, pos)
        stray_end = _ANY_END.search(text, pos)
        if begin is None:
            if stray_end is not None:
                raise UserError(
                    f"{page}: line {_line(text, stray_end.start())}: {stray_end.group(0)} has no begin marker"
                )
            return blocks
        if stray_end is not None and stray_end.start() < begin.start():
            raise UserError(f"{page}: line {_line(text, stray_end.start())}: {stray_end.group(0)} has no begin marker")
        name = begin["name"]
        end = text.find(_END.format(name=name), begin.end())
        if end < 0:
            raise UserError(
                f"{page}: line {_line(text, begin.start())}: block {name!r} has no {_END.format(name=name)}"
            )
        inner = _BEGIN.search(text, begin.end(), end)
        if inner is not None:
            raise UserError(f"{page}: line {_line(text, inner.start())}: block {inner['name']!r} inside block {name!r}")
        if name in names:
            raise UserError(f"{page}: line {_line(text, begin.start())}: a second block named {name!r}")
        names.add(name)
        content = text[begin.end() : end].strip("\n")
        blocks.append(Block(str(page), name, parse_stamp(begin["stamp"]), content, _line(text, begin.start())))
        pos = end + len(_END.format(name=name))


def _line(text: str, index: int) -> int:
    return text.count("\n", 0, index) + 1


def write_block(page, name: str, content: str, stamp: dict) -> str | None:
    """Replace block ``name`` of ``page`` by ``content`` under ``stamp`` (its content hash added).

    Returns the block's previous content. The page must already hold the block's markers.
    """
    page = Path(page)
    text = page.read_text()
    old = {b.name: b for b in read_blocks(page, text)}.get(name)
    if old is None:
        raise UserError(
            f"{page}: no generated block {name!r} (add the markers <!-- gen:{name}:begin --> and "
            f"{_END.format(name=name)} where the table belongs)"
        )
    content = _normalised(content)
    stamp = {**{k: v for k, v in stamp.items() if k != "content"}, "content": content_hash(content)}
    begin = _BEGIN.search(text, _offset_of_line(text, old.line))
    assert begin is not None  # read_blocks found it on that line
    end = text.find(_END.format(name=name), begin.end())
    new = text[: begin.start()] + f"<!-- gen:{name}:begin {format_stamp(stamp)} -->\n{content}\n" + text[end:]
    if new != text:
        atomic_write_text(page, new)
    return old.content


def _offset_of_line(text: str, line: int) -> int:
    offset = 0
    for _ in range(line - 1):
        offset = text.index("\n", offset) + 1
    return offset


# --------------------------------------------------------------------------- checks


def check_block(block: Block, labels: str | None = None) -> list[str]:
    """What is wrong with one block's stamp, one line each (``labels``: the current label-sources hash)."""
    where = f"{Path(block.page).name}: block {block.name!r}"
    problems = []
    recorded = block.stamp.get("content")
    if recorded is None:
        problems.append(f"{where} has no content hash in its stamp")
    elif recorded != content_hash(block.content):
        problems.append(
            f"{where} was edited by hand: its content no longer matches its stamp "
            f"(regenerate it with `tmskills reproduce`, or undo the edit)"
        )
    if block.stamp.get("provenance") == UNKNOWN:
        known = block.stamp.get("from")
        problems.append(f"{where} has unknown provenance{f' ({known})' if known else ''}")
    elif labels is not None and block.stamp.get("labels") not in (None, labels):
        problems.append(
            f"{where} was made with other label-affecting sources (labels={block.stamp.get('labels')}, "
            f"the code's {labels}): its figures are of another generation"
        )
    return problems


def check_groups(blocks, groups: dict[str, tuple[str, ...]] | None = None) -> list[str]:
    """Blocks of one group whose stamps name different datasets, models or label sources."""
    groups = GROUPS if groups is None else groups
    by_name = {b.name: b for b in blocks}
    problems = []
    for group, names in groups.items():
        members = [by_name[n] for n in names if n in by_name and by_name[n].stamp.get("provenance") != UNKNOWN]
        for field in SHARED_FIELDS:
            values: dict[str, list[str]] = {}
            for b in members:
                if field in b.stamp:
                    values.setdefault(b.stamp[field], []).append(f"{Path(b.page).name}:{b.name}")
            if len(values) > 1:
                seen = "; ".join(f"{v} in {', '.join(where)}" for v, where in values.items())
                problems.append(f"{group}: the blocks carry different {field} ({seen})")
    return problems


def check_blocks(blocks, labels: str | None = None, groups=None) -> list[str]:
    """Every problem of ``blocks``: each block's own, then the groups'."""
    return [p for b in blocks for p in check_block(b, labels)] + check_groups(blocks, groups)


# --------------------------------------------------------------------------- what moved

_NUMBER = re.compile(r"[-−]?\d[\d,]*(?:\.\d+)?(?:e[-+]?\d+)?")


_CELL_SPLIT = re.compile(r"(?<!\\)\|")  # a table's cell separator (an escaped \| is inside a cell)


def _tables(content: str) -> list[tuple[list[str], list[list[str]]]]:
    """The markdown tables of a block: each one's header cells and its rows' cells."""
    tables: list[tuple[list[str], list[list[str]]]] = []
    lines = content.splitlines()
    i = 0
    while i < len(lines):
        if not lines[i].lstrip().startswith("|"):
            i += 1
            continue
        header: list[str] = []
        if i + 1 < len(lines) and lines[i + 1].strip().startswith("|") and set(lines[i + 1].strip()) <= set("|-: "):
            header, i = _cells(lines[i]), i + 2  # a header row and its rule
        rows = []
        while i < len(lines) and lines[i].lstrip().startswith("|"):
            rows.append(_cells(lines[i]))
            i += 1
        tables.append((header, rows))
    return tables


def _cells(line: str) -> list[str]:
    return [c.strip() for c in _CELL_SPLIT.split(line.strip().strip("|"))]


def _key(label: str) -> str:
    """A row label with its numbers blanked (a count or a fitted scale in a label is the same row in
    the next run), unless the label is a number itself (μ, a noise level, a latency)."""
    return label if _NUMBER.fullmatch(label.strip("* ")) else _NUMBER.sub("#", label)


def _rows(content: str) -> dict[str, tuple[str, dict[str, list[str]]]]:
    """Each table row's label and its figures by column, keyed by :func:`_key` of the label: the
    first cell, or the first two where the first repeats in its table (prefixed by the table's
    number where the block holds more than one)."""
    tables = _tables(content)
    rows: dict[str, tuple[str, dict[str, list[str]]]] = {}
    for index, (header, table) in enumerate(tables, 1):
        blanked = [_key(cells[0]) for cells in table]
        exact = [cells[0] for cells in table]
        for cells in table:
            n, key = 1, _key(cells[0])
            if blanked.count(key) > 1:  # rows that differ only by a number ("edge, board 5 cm", "... 12 cm")
                key = cells[0]
                if exact.count(key) > 1 and len(cells) > 1:  # a repeated first cell ("planar" and its estimators)
                    n, key = 2, f"{_key(cells[0])} | {_key(cells[1])}"
            label = " | ".join(cells[:n])
            key = (f"table {index}: " if len(tables) > 1 else "") + key
            while key in rows:
                key += " (again)"
            # A column without a header is named by its place, which the report leaves out.
            names = [header[j] if j < len(header) and header[j] else f"\0{j}" for j in range(len(cells))]
            figures = {names[j]: _NUMBER.findall(cells[j]) for j in range(n, len(cells))}
            rows[key] = (label, figures)
    return rows


def moved_figures(old: str | None, new: str) -> list[str]:
    """The table rows whose figures differ between two versions of a block, one line each
    ("row: column a → b"), columns matched by their header."""
    before, after = _rows(old or ""), _rows(new)
    if not before:  # written for the first time: nothing to compare with
        return []
    moved = []
    for key, (label, figures) in after.items():
        if key not in before:
            shown = " / ".join(n for numbers in figures.values() for n in numbers)
            moved.append(f"{label}: new row ({shown})")
            continue
        old_label, old_figures = before[key]
        changes = [f"was “{old_label}”"] if old_label != label else []
        for column, numbers in figures.items():
            if column not in old_figures:
                if numbers:
                    changes.append(
                        f"{'a new column' if column.startswith(chr(0)) else column} new: {' '.join(numbers)}"
                    )
                continue
            was = old_figures[column]
            if was != numbers:
                if len(was) == len(numbers):
                    pairs = ", ".join(f"{a} → {b}" for a, b in zip(was, numbers) if a != b)
                else:  # the cell's layout changed (a ± or a [max] added): the whole cell
                    pairs = f"{' '.join(was) or '–'} → {' '.join(numbers) or '–'}"
                changes.append(pairs if column.startswith("\0") else f"{column} {pairs}")
        if changes:
            moved.append(f"{label}: {'; '.join(changes)}")
    moved += [f"{label}: row removed" for key, (label, _) in before.items() if key not in after]
    return moved
