"""Skills as CSV files and the plan command (tmskills/skills/csv_io.py, tmskills/commands/plan.py).

Every bad input must stop with one line that names the file and the problem, before a
robot could run it.
"""

from pathlib import Path

import numpy as np
import pytest

from tmskills import cli, schema
from tmskills.errors import UserError
from tmskills.skills.csv_io import COLUMNS, V1_COLUMNS, load_skill_csv, save_skill_csv
from tmskills.skills.planner import plan_on_surface

# Written by tmskills' version 1 writer (main at 93bc3aa) from V1_SKILL's plan.
V1_FILE = Path(__file__).parent / "data" / "skill_v1.csv"
V1_SKILL = dict(surface="planar", pattern="line", seed=2, duration_s=1.0)


@pytest.fixture(scope="module")
def skill():
    return plan_on_surface("planar", "spiral", seed=1, duration_s=2.0)


@pytest.fixture
def good_csv(skill, tmp_path):
    return save_skill_csv(skill, tmp_path / "good.csv")


def _edit(path, edit_table=None, edit_text=None):
    """Rewrite the skill file at ``path``: ``edit_table(header, rows)`` on the parsed table,
    or ``edit_text(text)`` on the raw text."""
    text = path.read_text()
    if edit_text:
        text = edit_text(text)
    if edit_table:
        lines = text.splitlines()
        comments = [ln for ln in lines if ln.startswith("#")]
        header = lines[len(comments)].split(",")
        rows = np.array([[float(c) for c in ln.split(",")] for ln in lines[len(comments) + 1 :]])
        header, rows = edit_table(header, rows)
        text = "\n".join(comments + [",".join(header)] + [",".join(repr(float(x)) for x in r) for r in rows])
    bad = path.with_name("bad.csv")
    bad.write_text(text + "\n")
    return bad


def _set(column, row, value):
    def edit(header, rows):
        rows[row, header.index(column)] = value
        return header, rows

    return edit


def _shift(column, offset):
    def edit(header, rows):
        rows[:, header.index(column)] += offset
        return header, rows

    return edit


def _fails(path, match, surface="planar"):
    with pytest.raises(UserError, match=match) as info:
        load_skill_csv(path, surface=surface)
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    return message


def _cli_fails(capsys, argv, match):
    code = cli.main(argv)
    err = capsys.readouterr().err.strip()
    assert code != 0 and "\n" not in err and "Traceback" not in err
    assert err.startswith(f"tmskills {argv[0]}: error:") and match in err, err
    return err


def _same_skill(a, b):
    """Bit-identical arrays, force, contact start and meta."""
    for name in ("time_s", "position_m", "quat", "twist"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert (a.force_n, a.contact_start_s, a.meta) == (b.force_n, b.contact_start_s, b.meta)


# ------------------------------------------------------------------------- round trip
def test_round_trip_is_lossless(skill, good_csv):
    """Plan -> CSV -> load gives bit-identical arrays, force, contact start and meta."""
    _same_skill(load_skill_csv(good_csv, surface="planar"), skill)


def test_columns_may_come_in_any_order(skill, good_csv):
    """The column names, not their order, say what a number means."""

    def reverse(header, rows):
        return header[::-1], rows[:, ::-1]

    def shuffle(header, rows):
        order = np.random.default_rng(0).permutation(len(header))
        return [header[i] for i in order], rows[:, order]

    _same_skill(load_skill_csv(_edit(good_csv, reverse)), skill)
    _same_skill(load_skill_csv(_edit(good_csv, shuffle)), skill)


def test_the_file_speaks_the_datasets_vocabulary(good_csv):
    """A v2 file names the planned trajectory as a dataset row does (tmskills.schema.DESIRED)."""
    lines = good_csv.read_text().splitlines()
    assert lines[0] == "# tmskills skill v2"
    assert tuple(lines[3].split(",")) == COLUMNS == schema.DESIRED


def _v1_numbers(name: str, *columns: str) -> np.ndarray:
    """Columns of the v1 file as its text gives them, read without the loader."""
    lines = [ln for ln in V1_FILE.read_text().splitlines() if not ln.startswith("#")]
    header = lines[0].split(",")
    rows = np.array([[float(x) for x in ln.split(",")] for ln in lines[1:]])
    return rows[:, [header.index(c) for c in columns]]


def test_a_version_1_file_loads_to_the_identical_skill(tmp_path):
    """A file the v1 writer wrote (x_m, qw, vx_m_s, ...) is the skill its numbers say, bit for
    bit, and written again it becomes a v2 file of that same skill."""
    assert V1_FILE.read_text().splitlines()[:4:3] == ["# tmskills skill v1", ",".join(V1_COLUMNS)]
    loaded = load_skill_csv(V1_FILE)
    assert loaded.meta["pattern"] == V1_SKILL["pattern"] and loaded.meta["seed"] == V1_SKILL["seed"]
    for name, columns in (
        ("time_s", ("t_s",)),
        ("position_m", ("x_m", "y_m", "z_m")),
        ("quat", ("qw", "qx", "qy", "qz")),
        ("twist", ("vx_m_s", "vy_m_s", "vz_m_s", "wx_rad_s", "wy_rad_s", "wz_rad_s")),
    ):
        np.testing.assert_array_equal(getattr(loaded, name).reshape(len(loaded), -1), _v1_numbers(name, *columns))
    _same_skill(load_skill_csv(save_skill_csv(loaded, tmp_path / "v2.csv")), loaded)


def test_a_version_1_header_without_a_format_line_loads_too(tmp_path):
    """Hand-written v1 files need not state their version: their column names say it."""
    text = "\n".join(ln for ln in V1_FILE.read_text().splitlines() if not ln.startswith("# tmskills"))
    bare = tmp_path / "bare.csv"
    bare.write_text(text + "\n")
    _same_skill(load_skill_csv(bare), load_skill_csv(V1_FILE))


def test_a_version_1_file_is_checked_in_its_own_names(tmp_path):
    """A v1 file missing qz is told so in v1's words, not the current ones."""
    lines = V1_FILE.read_text().splitlines()
    lines[3] = lines[3].replace(",qz,", ",q_z,")
    bad = tmp_path / "bad_v1.csv"
    bad.write_text("\n".join(lines) + "\n")
    _fails(bad, r"missing column\(s\) qz; unexpected column\(s\) q_z \(expected t_s,x_m,")


def test_an_unknown_format_version_is_refused(good_csv):
    """A file from a newer tmskills must not be read with today's names."""
    bad = _edit(good_csv, edit_text=lambda t: t.replace("# tmskills skill v2", "# tmskills skill v9"))
    _fails(bad, "line 1: unknown format 'tmskills skill v9'; this tmskills reads v1, v2")


def test_a_failed_write_leaves_the_old_file_intact(skill, good_csv, monkeypatch):
    """The writer goes through tmskills.io: interrupted before the rename, the previous file
    is untouched and no temporary file is left beside it."""
    import tmskills.io

    before = good_csv.read_bytes()
    longer = plan_on_surface("planar", "spiral", seed=2, duration_s=3.0)

    def interrupted(fd):
        raise KeyboardInterrupt

    monkeypatch.setattr(tmskills.io.os, "fsync", interrupted)
    with pytest.raises(KeyboardInterrupt):
        save_skill_csv(longer, good_csv)
    assert good_csv.read_bytes() == before
    assert [p.name for p in good_csv.parent.iterdir()] == [good_csv.name]


def test_plan_command_writes_loadable_skills_and_a_plot(tmp_path, capsys):
    """`tmskills plan --count 2 --out DIR/` writes seed-named files the loader accepts."""
    out = tmp_path / "skills"
    code = cli.main(
        [
            "plan",
            "--surface",
            "inclined",
            "--pattern",
            "zigzag",
            "--seed",
            "3",
            "--count",
            "2",
            "--duration",
            "2",
            "--out",
            f"{out}/",
            "--plot",
            str(tmp_path / "plan.png"),
        ]
    )
    assert code == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["inclined_zigzag_0003.csv", "inclined_zigzag_0004.csv"]
    assert load_skill_csv(out / names[0], surface="inclined").meta["seed"] == 3
    assert (tmp_path / "plan.png").stat().st_size > 10_000
    assert cli.main(["plan", "--check", str(out / names[1]), "--surface", "inclined"]) == 0
    assert "ok" in capsys.readouterr().out


# ------------------------------------------------------------------------- bad files, through the CLI
def test_cli_rejects_a_missing_column(good_csv, capsys):
    """Without qd_z the orientation is unknown."""

    def drop(header, rows):
        i = header.index("qd_z")
        return header[:i] + header[i + 1 :], np.delete(rows, i, axis=1)

    _cli_fails(capsys, ["plan", "--check", str(_edit(good_csv, drop))], "missing column(s) qd_z")


def test_cli_rejects_nan(good_csv, capsys):
    """A NaN position would send the controller anywhere."""
    _cli_fails(capsys, ["plan", "--check", str(_edit(good_csv, _set("xd_y", 5, np.nan)))], "NaN or inf")


def test_cli_rejects_a_skill_off_the_surface(good_csv, capsys):
    """3 cm above the planar scan the pad would wipe air."""
    bad = _edit(good_csv, _shift("xd_z", 0.03))
    _cli_fails(capsys, ["plan", "--check", str(bad), "--surface", "planar"], "mm from the scanned planar surface")


def test_cli_rejects_an_absurd_force(good_csv, capsys):
    """80 N would crush a car-door panel; 50 N is the limit."""
    _cli_fails(capsys, ["plan", "--check", str(_edit(good_csv, _shift("f_d_n", 75.0)))], "outside [0, 50] N")


def test_cli_rejects_an_absurd_planning_force(tmp_path, capsys):
    """The planner refuses the same force as the loader."""
    _cli_fails(capsys, ["plan", "--force", "80", "--out", str(tmp_path / "x.csv")], "--force must be")


def test_cli_rejects_several_skills_into_one_file(tmp_path, capsys):
    """--count 3 cannot go into one CSV."""
    _cli_fails(capsys, ["plan", "--count", "3", "--out", str(tmp_path / "x.csv")], "must be a directory")


def test_cli_rejects_an_unknown_pattern(tmp_path, capsys):
    """Only the four basic motions exist."""
    _cli_fails(capsys, ["plan", "--pattern", "figure8", "--out", str(tmp_path / "x.csv")], "--pattern must be")


# ------------------------------------------------------------------------- bad files, through the loader
def test_misnamed_column(good_csv):
    """q_w (the measured orientation's name) is not qd_w: a slip must not silently drop the
    desired rotation's scalar part."""
    bad = _edit(good_csv, edit_text=lambda t: t.replace(",qd_w,", ",q_w,"))
    _fails(bad, r"missing column\(s\) qd_w; unexpected column\(s\) q_w")


def test_no_header(good_csv):
    """A file with only comments has no skill in it."""
    bad = _edit(good_csv, edit_text=lambda t: "\n".join(ln for ln in t.splitlines() if ln.startswith("#")))
    _fails(bad, "no header line")


def test_inf(good_csv):
    """An infinite velocity is not a velocity."""
    _fails(_edit(good_csv, _set("vd_x", 3, np.inf)), "NaN or inf")


def test_not_a_number(good_csv):
    """A typo in a cell names the line and the column."""
    bad = _edit(good_csv, edit_text=lambda t: t.replace("\n0.05,", "\nabc,", 1))
    _fails(bad, "t_s = 'abc' is not a number")


def test_row_of_the_wrong_width(good_csv):
    """A truncated row would shift every later number into the wrong column."""
    lines = good_csv.read_text().splitlines()
    lines[10] = lines[10].rsplit(",", 1)[0]
    bad = _edit(good_csv, edit_text=lambda t: "\n".join(lines))
    _fails(bad, "14 values, the header has 15")


def test_time_not_starting_at_zero(good_csv):
    """A skill's clock starts at 0 s."""
    _fails(_edit(good_csv, _shift("t_s", 1.0)), "starts at")


def test_time_not_increasing(good_csv):
    """Time cannot run backwards."""
    _fails(_edit(good_csv, _set("t_s", 20, 0.1)), "does not increase")


def test_sampling_step_other_than_the_control_period(good_csv):
    """A skill sampled every 0.02 s would play at half speed on the 0.01 s controller."""

    def every_other(header, rows):
        rows = rows[::2].copy()
        rows[:, header.index("t_s")] = np.arange(len(rows)) * 0.02
        return header, rows

    _fails(_edit(good_csv, every_other), "time step 0.02 s")


def test_position_jump(good_csv):
    """A 5 cm step in 10 ms is 5 m/s, beyond the Panda's 1.7 m/s."""
    _fails(_edit(good_csv, _set("xd_x", 80, 0.55)), "position jumps .* beyond the Panda's Cartesian limit of 1.7 m/s")


def test_orientation_jump(good_csv):
    """A tool flipped about x between two rows turns at hundreds of rad/s, beyond 2.5 rad/s."""

    def flip(header, rows):
        i = header.index("qd_w")
        rows[90, i : i + 4] = [1.0, 0.0, 0.0, 0.0]
        return header, rows

    _fails(_edit(good_csv, flip), "orientation jumps .* limit of 2.5 rad/s")


def test_twist_beyond_the_speed_limit(good_csv):
    """A desired velocity of 2 m/s is beyond the Panda's 1.7 m/s."""
    _fails(_edit(good_csv, _set("vd_y", 70, 2.0)), "linear twist")


def test_angular_twist_beyond_the_limit(good_csv):
    """A desired rotation of 3 rad/s is beyond the Panda's 2.5 rad/s."""
    _fails(_edit(good_csv, _set("wd_z", 70, 3.0)), "angular twist")


def test_non_unit_quaternion(good_csv):
    """A quaternion of norm 1.1 is not a rotation."""

    def scale(header, rows):
        i = header.index("qd_w")
        rows[:, i : i + 4] *= 1.1
        return header, rows

    _fails(_edit(good_csv, scale), "not a unit quaternion")


def test_out_of_reach(good_csv):
    """0.6 m farther away the pad is > 0.85 m from the shoulder: the arm cannot get there."""
    _fails(_edit(good_csv, _shift("xd_x", 0.6)), "beyond the Panda's 0.85 m reach")


def test_below_the_workspace_floor(good_csv):
    """z = 0 m is the robot's mounting plane."""
    _fails(_edit(good_csv, _shift("xd_z", -0.29)), "below the workspace floor")


def test_outside_the_scanned_patch(good_csv):
    """30 cm to the left there is no surface to wipe."""
    _fails(_edit(good_csv, _shift("xd_y", 0.3)), "outside the scanned planar patch")


def test_surface_comes_from_meta_when_not_given(good_csv):
    """Without a surface argument, the file's own meta surface is checked."""
    with pytest.raises(UserError, match="from the scanned planar surface"):
        load_skill_csv(_edit(good_csv, _shift("xd_z", 0.03)))


def test_negative_force(good_csv):
    """A negative f_d would pull the pad off the surface."""
    _fails(_edit(good_csv, _shift("f_d_n", -6.0)), "-1 N is outside")


def test_varying_force(good_csv):
    """The paper's f_d is time-invariant: one value per skill."""
    _fails(_edit(good_csv, _set("f_d_n", 30, 7.0)), "f_d_n varies")


def test_contact_start_after_the_end(good_csv):
    """The contact phase must lie inside the skill."""
    bad = _edit(good_csv, edit_text=lambda t: t.replace("# contact_start_s: 0.6", "# contact_start_s: 99"))
    _fails(bad, "contact_start_s = 99 s is outside")


def test_meta_not_json(good_csv):
    """The description line must be one JSON object."""
    bad = _edit(good_csv, edit_text=lambda t: t.replace("# meta: {", "# meta: {oops", 1))
    _fails(bad, "meta is not valid JSON")


def test_missing_file(tmp_path):
    """A path that does not exist says so, in one line."""
    _fails(tmp_path / "nope.csv", "cannot read the skill file")


def test_expected_columns_are_documented():
    """The schema docs/csv_schema.md shows is the one the loader reads."""
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "csv_schema.md").read_text()
    assert ",".join(COLUMNS) in doc
