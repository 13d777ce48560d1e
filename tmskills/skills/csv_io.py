"""Skills as CSV files: a lossless writer and a loader that rejects what the robot must not run.

File layout (see ``docs/csv_schema.md``)::

    # tmskills skill v2
    # contact_start_s: 0.6
    # meta: {"surface": "curved", "pattern": "zigzag", "seed": 3, ...}
    t_s,xd_x,xd_y,xd_z,qd_w,qd_x,qd_y,qd_z,vd_x,vd_y,vd_z,wd_x,wd_y,wd_z,f_d_n
    0.0,0.4249...,...

The columns are the dataset's names for the planned trajectory (:data:`tmskills.schema.DESIRED`),
so a skill is spelled the same in a CSV file and in a dataset row, and they are read by
name, in any order. One row per control period (0.01 s), world frame (robot base), SI units;
the quaternion is (w, x, y, z) of the tool frame whose z axis points into the surface;
``f_d_n`` is the one time-invariant desired normal force, repeated on every row. Both comment
lines are optional (``contact_start_s`` defaults to 0, ``meta`` to ``{}``). Floats are written
with ``repr``, so plan -> CSV -> load gives identical arrays. Files are written atomically
(:mod:`tmskills.io`): an interrupted write leaves the previous file as it was.

Version 1 files (``# tmskills skill v1``, columns ``x_m, qw, vx_m_s, ...``) still load, to
the same skill: :data:`V1_COLUMNS` are their names for the same quantities.

Every problem found on loading raises :class:`tmskills.errors.UserError` with one line
that names the file (and line) and what is wrong.
"""

from __future__ import annotations

import json
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from tmskills import schema
from tmskills.cell.surfaces import Surface
from tmskills.errors import UserError
from tmskills.io import atomic_write_text
from tmskills.skill import Skill, SkillError
from tmskills.skills.surface_model import SurfaceModel, scanned_surface

COLUMNS = schema.DESIRED
# What version 1 called the same columns, in the same order.
V1_COLUMNS = (
    "t_s",
    "x_m",
    "y_m",
    "z_m",
    "qw",
    "qx",
    "qy",
    "qz",
    "vx_m_s",
    "vy_m_s",
    "vz_m_s",
    "wx_rad_s",
    "wy_rad_s",
    "wz_rad_s",
    "f_d_n",
)
FORMAT = "tmskills skill"
VERSION = 2
FORMAT_LINE = f"# {FORMAT} v{VERSION}"
VOCABULARIES = {1: V1_COLUMNS, 2: COLUMNS}  # format version -> its column names, in COLUMNS' order
SURFACE_TOLERANCE_M = 0.02  # a wipe farther than this from the scan is not a wipe


def save_skill_csv(skill: Skill, path: str | Path) -> Path:
    """Write ``skill`` to ``path`` atomically (floats at full precision); return the path."""
    columns = {"t_s": skill.time_s, "f_d_n": np.full(len(skill), skill.force_n)}
    for names, block in (
        (schema.DESIRED_POSITION, skill.position_m),
        (schema.DESIRED_QUAT, skill.quat),
        (schema.DESIRED_TWIST, skill.twist),
    ):
        columns.update(zip(names, block.T))
    table = np.column_stack([columns[name] for name in COLUMNS])
    lines = [
        FORMAT_LINE,
        f"# contact_start_s: {float(skill.contact_start_s)!r}",
        f"# meta: {json.dumps(skill.meta, default=_jsonable)}",
        ",".join(COLUMNS),
    ]
    lines += [",".join(repr(float(x)) for x in row) for row in table]
    return atomic_write_text(path, "\n".join(lines) + "\n")


def load_skill_csv(path: str | Path, surface: str | Surface | SurfaceModel | None = None) -> Skill:
    """Read and validate a skill file.

    ``surface`` (a name, a :class:`Surface` or a fitted model) is the surface the skill
    will wipe; its contact phase must stay on a scan of it. Without one, the file's
    ``meta["surface"]`` is used, and with neither the surface check is skipped.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")  # a byte-order mark is not a column name
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot read the skill file ({exc.__class__.__name__}: {exc})") from None
    header, table, line_numbers, names = _parse(path, text)
    skill = _to_skill(path, header, table, line_numbers, names)
    with _naming_lines(path, line_numbers):
        skill.check_executable()
    target = surface if surface is not None else skill.meta.get("surface")
    if target is not None:
        _check_on_surface(path, skill, target, line_numbers)
    return skill


def _parse(path: Path, text: str):
    """Comment header, numeric table (rows x COLUMNS), each row's line number, and the file's
    own names for COLUMNS (its version's), in COLUMNS' order."""
    header, rows, line_numbers, names, version = {}, [], [], None, None
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        if line.startswith("#"):
            comment = line[1:].strip()
            if comment.startswith(FORMAT) and names is None:
                version = _version(path, number, comment)
            key, sep, value = line[1:].partition(":")
            if sep and key.strip() in ("contact_start_s", "meta"):
                header[key.strip()] = (value.strip(), number)
            continue
        cells = [c.strip() for c in line.split(",")]
        if names is None:
            names = cells
            expected = _vocabulary(version, names)
            _check_columns(path, names, expected)
            order = [names.index(c) for c in expected]
            continue
        if len(cells) != len(names):
            raise UserError(f"{path} line {number}: {len(cells)} values, the header has {len(names)}")
        try:
            values = [float(cells[i]) for i in order]
        except ValueError:
            bad = next(i for i in order if not _is_float(cells[i]))
            raise UserError(f"{path} line {number}: {names[bad]} = {cells[bad]!r} is not a number") from None
        rows.append(values)
        line_numbers.append(number)
    if names is None:
        expected = VOCABULARIES[version] if version is not None else COLUMNS
        raise UserError(f"{path}: no header line; expected the columns {','.join(expected)}")
    if len(rows) < 2:
        raise UserError(f"{path}: {len(rows)} data rows; a skill needs at least 2")
    return header, np.array(rows), np.array(line_numbers), expected


def _version(path: Path, number: int, comment: str) -> int:
    """The format version a ``tmskills skill vN`` line states."""
    tag = comment[len(FORMAT) :].strip()
    version = int(tag[1:]) if tag[:1] == "v" and tag[1:].isdigit() else None
    if version not in VOCABULARIES:
        known = ", ".join(f"v{v}" for v in VOCABULARIES)
        raise UserError(f"{path} line {number}: unknown format {comment!r}; this tmskills reads {known}")
    return version


def _vocabulary(version: int | None, names: list[str]) -> tuple[str, ...]:
    """The column names a file uses: its version's; without a format line, those its header
    shares most names with (the current ones on a tie)."""
    if version is not None:
        return VOCABULARIES[version]
    return max((COLUMNS, V1_COLUMNS), key=lambda columns: len(set(columns) & set(names)))


def _check_columns(path: Path, names: list[str], expected: tuple[str, ...]) -> None:
    missing = [c for c in expected if c not in names]
    unexpected = [c for c in names if c not in expected]
    duplicated = sorted({c for c in names if names.count(c) > 1})
    if missing or unexpected or duplicated:
        parts = [
            f"{label} column(s) {', '.join(cols)}"
            for label, cols in (("missing", missing), ("unexpected", unexpected), ("duplicated", duplicated))
            if cols
        ]
        raise UserError(f"{path}: {'; '.join(parts)} (expected {','.join(expected)})")


def _to_skill(path: Path, header: dict, table: np.ndarray, lines: np.ndarray, names: tuple[str, ...]) -> Skill:
    """The file's table (columns in COLUMNS' order) as a :class:`Skill`; the skill's own checks
    name the file's line, and a bad cell is named as the file (``names``) names its column."""

    def columns(wanted: tuple[str, ...]) -> np.ndarray:
        return table[:, [COLUMNS.index(name) for name in wanted]]

    force = columns(("f_d_n",))[:, 0]
    if np.all(np.isfinite(force)) and np.any(force != force[0]):
        raise UserError(
            f"{path}: f_d_n varies from {force.min():g} to {force.max():g} N; a skill has "
            "one time-invariant desired force"
        )
    contact_start_s = _header_float(path, header, "contact_start_s", 0.0)
    meta = {}
    if "meta" in header:
        value, number = header["meta"]
        try:
            meta = json.loads(value)
        except json.JSONDecodeError as exc:
            raise UserError(f"{path} line {number}: meta is not valid JSON ({exc.msg})") from None
        if not isinstance(meta, dict):
            raise UserError(f"{path} line {number}: meta must be a JSON object")
    with _naming_lines(path, lines):
        bad = ~np.isfinite(table)
        if bad.any():  # name the column, as the file does
            row, col = np.argwhere(bad)[0]
            raise SkillError(f"{names[col]} is {table[row, col]} (NaN or inf)", int(row))
        return Skill(
            time_s=columns(("t_s",))[:, 0],
            position_m=columns(schema.DESIRED_POSITION),
            quat=columns(schema.DESIRED_QUAT),
            twist=columns(schema.DESIRED_TWIST),
            force_n=float(force[0]),
            contact_start_s=contact_start_s,
            meta=meta,
        )


@contextmanager
def _naming_lines(path: Path, lines: np.ndarray):
    """Turn a :class:`SkillError` at sample ``row`` into a one-line error naming the file's line."""
    try:
        yield
    except SkillError as exc:
        where = f"{path}" if exc.row is None else f"{path} line {lines[exc.row]}"
        raise UserError(f"{where}: {exc.reason}") from None


def _header_float(path: Path, header: dict, key: str, default: float) -> float:
    if key not in header:
        return default
    value, number = header[key]
    try:
        result = float(value)
    except ValueError:
        raise UserError(f"{path} line {number}: {key} = {value!r} is not a number") from None
    if not np.isfinite(result):
        raise UserError(f"{path} line {number}: {key} is {value}")
    return result


def _check_on_surface(path: Path, skill: Skill, surface, lines: np.ndarray) -> None:
    """The contact phase must lie on (a scan of) the surface the skill will wipe."""
    try:
        model = surface if isinstance(surface, SurfaceModel) else scanned_surface(surface)
    except ValueError as exc:
        raise UserError(f"{path}: {exc}") from None
    name = surface if isinstance(surface, str) else getattr(surface, "name", "the given surface")
    phase = np.flatnonzero(skill.time_s >= skill.contact_start_s)
    points = skill.position_m[phase]
    uvw = model.to_uvw(points)
    outside = ~model.contains(uvw[:, 0], uvw[:, 1])
    if outside.any():
        k = phase[int(np.argmax(outside))]
        raise UserError(
            f"{path} line {lines[k]}: position {np.round(skill.position_m[k], 3).tolist()} m "
            f"is outside the scanned {name} patch"
        )
    gap = model.distance_m(points)
    if np.any(gap > SURFACE_TOLERANCE_M):
        i = int(np.argmax(gap > SURFACE_TOLERANCE_M))
        raise UserError(
            f"{path} line {lines[phase[i]]}: position is {gap[i] * 1000:.0f} mm from the "
            f"scanned {name} surface (limit {SURFACE_TOLERANCE_M * 1000:.0f} mm)"
        )
    with _naming_lines(path, lines):  # the fitted plane's third axis points out of the surface
        skill.check_facing(-model.axes[:, 2], samples=phase)


def _is_float(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def _jsonable(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"meta value {value!r} of type {type(value).__name__} cannot be written to CSV")
