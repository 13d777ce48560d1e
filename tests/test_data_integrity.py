"""Dataset integrity: a shard that is missing, extra, altered or incomplete is refused by name,
``--resume`` re-collects what it can, and every bad ``collect`` input is one line, exit 2."""

import json
import shutil
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from test_data import shard_bytes, small_config

from tmskills.cli import main
from tmskills.data import collect, load_dataset
from tmskills.data.collect import exclusive
from tmskills.data.config import SurfacePlan
from tmskills.errors import UserError


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    """Two shards of two planar skills each, collected once for every case to copy."""
    out = tmp_path_factory.mktemp("integrity") / "ref"
    collect(small_config(out), progress=False)
    return out


# --------------------------------------------------------------------------- tampering
def _shard(d: Path, i: int, ext: str) -> Path:
    return d / "shards" / f"shard_{i:05d}.{ext}"


def _edit_json(path: Path, edit) -> None:
    obj = json.loads(path.read_text())
    edit(obj)
    path.write_text(json.dumps(obj))


def _flip_bit(fraction: float):
    def tamper(d):
        p = _shard(d, 0, "parquet")
        data = bytearray(p.read_bytes())
        at = int(fraction * (len(data) - 1))
        data[at] ^= 1 << (at % 8)
        p.write_bytes(bytes(data))

    return tamper


def _rewrite(d: Path, i: int, change, *, rehash: bool) -> None:
    """Rewrite shard i's table through ``change``; with ``rehash`` the record and manifest follow
    (a consistent forgery the hash cannot see, only the schema and skill checks)."""
    import hashlib

    table = change(pq.read_table(_shard(d, i, "parquet")))
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    payload = sink.getvalue().to_pybytes()
    _shard(d, i, "parquet").write_bytes(payload)
    if rehash:
        sha = hashlib.sha256(payload).hexdigest()
        _edit_json(
            _shard(d, i, "json"),
            lambda r: r.update(sha256=sha, rows=table.num_rows, kept=sorted(set(table.column("skill_id").to_pylist()))),
        )
        _edit_json(d / "manifest.json", lambda m: m["shard_sha256"].update({f"shard_{i:05d}": sha}))


def _labels_x10(d):
    _rewrite(
        d,
        1,
        lambda t: t.set_column(t.schema.get_field_index("power_w"), "power_w", pc.multiply(t["power_w"], 10.0)),
        rehash=False,
    )


def _without_power(d):
    _rewrite(d, 1, lambda t: t.drop_columns(["power_w"]), rehash=True)


def _power_as_text(d):
    _rewrite(
        d,
        1,
        lambda t: t.set_column(t.schema.get_field_index("power_w"), "power_w", pc.cast(t["power_w"], pa.string())),
        rehash=True,
    )


def _column(name, change):
    """Shard 1's column ``name`` through ``change``, every hash rewritten to fit."""

    def tamper(d):
        _rewrite(d, 1, lambda t: t.set_column(t.schema.get_field_index(name), name, change(t[name])), rehash=True)

    return tamper


def _rows_of_shard_0(d):
    _rewrite(d, 1, lambda t: pq.read_table(_shard(d, 0, "parquet")), rehash=True)


def _directory(d):
    _shard(d, 1, "parquet").unlink()
    _shard(d, 1, "parquet").mkdir()


# name, tamper, what load_dataset says (None: loads), what --resume does ("same": repairs it)
CASES = [
    *[
        (f"bit flip at {f:.0%}", _flip_bit(f), "shard_00000.parquet: sha256", "same")
        for f in (0.0, 0.1, 0.3, 0.5, 0.7, 0.9, 1.0)
    ],
    ("labels x10", _labels_x10, "shard_00001.parquet: sha256", "same"),
    ("deleted shard", lambda d: _shard(d, 1, "parquet").unlink(), "shard_00001.parquet is missing", "same"),
    ("deleted record", lambda d: _shard(d, 1, "json").unlink(), "shard_00001.json is missing", "same"),
    (
        "deleted shard and record",
        lambda d: [_shard(d, 1, e).unlink() for e in ("json", "parquet")],
        "shard_00001.json is missing",
        "same",
    ),
    (
        "duplicate shard",
        lambda d: shutil.copy(_shard(d, 0, "parquet"), _shard(d, 2, "parquet")),
        "shard_00002.parquet is not part of this dataset",
        "not part of this dataset",
    ),
    (
        "copy beside a shard",
        lambda d: shutil.copy(_shard(d, 0, "parquet"), d / "shards" / "shard_00000 (copy).parquet"),
        "shard_00000 (copy).parquet is not part",
        "not part of this dataset",
    ),
    (
        "marked incomplete",
        lambda d: _edit_json(d / "manifest.json", lambda m: m.update(complete=False)),
        "incomplete collection",
        "same",
    ),
    ("power_w missing", _without_power, "shard_00001.parquet: columns differ", "same"),
    ("power_w as text", _power_as_text, "shard_00001.parquet: column power_w has type string", "same"),
    ("skills of another shard", _rows_of_shard_0, "shard_00001 repeats skill", "same"),
    ("shard is a directory", _directory, "shard_00001.parquet is not a file", "is not a file"),
    (
        "record rows altered",
        lambda d: _edit_json(_shard(d, 0, "json"), lambda r: r.update(rows=1)),
        "shard_00000.parquet: ",
        "same",
    ),
    ("record not JSON", lambda d: _shard(d, 0, "json").write_text("{"), "shard_00000.json is not valid JSON", "same"),
    (
        "manifest hash altered",
        lambda d: _edit_json(d / "manifest.json", lambda m: m["shard_sha256"].update(shard_00000="0" * 64)),
        "shard_00000: the manifest and shard_00000.json disagree",
        "same",
    ),
    (
        "manifest count altered",
        lambda d: _edit_json(d / "manifest.json", lambda m: m.update(skills_kept=3)),
        "disagree with the manifest",
        "same",
    ),
    (
        "manifest not JSON",
        lambda d: (d / "manifest.json").write_text("{"),
        "manifest.json: not valid JSON",
        "manifest.json: not valid JSON",
    ),
    (
        "manifest a JSON list",
        lambda d: (d / "manifest.json").write_text("[]"),
        "manifest.json: not a tmskills manifest",
        "manifest.json: not a tmskills manifest",
    ),
    (
        "temporary of a write in progress",
        lambda d: (d / "shards" / ".shard_00000.parquet.x1.tmp").write_bytes(b"x"),
        None,
        "same",
    ),
    # Forgeries that pass every hash: only what the rows say gives them away.
    (
        "labels of 1e30 W, rehashed",
        _column("power_w", lambda c: pc.add(pc.multiply(c, 1e30), 1e30)),
        "shard_00001.parquet: a power label of ",
        "same",
    ),
    (
        "NaN labels, rehashed",
        _column("power_w", lambda c: pc.divide(c, pa.scalar(0.0))),
        "shard_00001.parquet: power labels hold NaN or inf",
        "same",
    ),
    (
        "time running backwards, rehashed",
        _column("t_s", lambda c: pc.negate(c)),
        "shard_00001.parquet: t_s does not increase within a skill",
        "same",
    ),
    (
        "an unknown split, rehashed",
        _column("split", lambda c: pc.replace_substring(c, "train", "trian")),
        "shard_00001.parquet: column split holds 'trian' for skill(s) ",
        "same",
    ),
    (
        "NaN friction, rehashed",
        _column("friction", lambda c: pc.divide(c, pa.scalar(0.0))),
        "shard_00001.parquet: column friction holds NaN, inf or a value <= 0 for skill(s) ",
        "same",
    ),
    (
        "manifest config block edited",
        lambda d: _edit_json(d / "manifest.json", lambda m: m["config"].update(frictions=[0.9])),
        "manifest.json: the config block does not match its config_hash",
        "same",
    ),
    (
        "a user's file in shards/",
        lambda d: (d / "shards" / "notes.tmp").write_text("mine"),
        "shards/notes.tmp is not part of this dataset",
        "notes.tmp is not part of this dataset",
    ),
]


@pytest.mark.parametrize("name, tamper, refusal, resumed", CASES, ids=[c[0] for c in CASES])
def test_a_tampered_dataset_is_refused_by_name_and_resume_repairs_it(
    pristine, tmp_path, name, tamper, refusal, resumed
):
    d = tmp_path / "d"
    shutil.copytree(pristine, d)
    tamper(d)
    if refusal is None:
        assert load_dataset(d)["skill_id"].nunique() == 4
    else:
        with pytest.raises(UserError, match=_escaped(refusal)):
            load_dataset(d)
    config = small_config(d)
    if resumed == "same":
        collect(config, resume=True, progress=False)
        assert shard_bytes(d) == shard_bytes(pristine)
        assert load_dataset(d)["skill_id"].nunique() == 4
    else:
        with pytest.raises(UserError, match=_escaped(resumed)):
            collect(config, resume=True, progress=False)


def _escaped(text: str) -> str:
    import re

    return re.escape(text)


def test_resume_deletes_only_the_temporaries_it_wrote(pristine, tmp_path):
    """An interrupted write's temporary goes; a user's hidden *.tmp beside it stays."""
    d = tmp_path / "d"
    shutil.copytree(pristine, d)
    ours = d / "shards" / ".shard_00000.parquet.ab12cd_9.tmp"
    mine = [d / "shards" / ".notes.tmp", d / "shards" / ".shard_notes.tmp", d / ".manifest.json.tmp"]
    for path in (ours, *mine):
        path.write_bytes(b"x")
    collect(small_config(d), resume=True, progress=False)
    assert not ours.exists() and all(path.read_bytes() == b"x" for path in mine)


def test_verify_false_is_the_documented_escape(pristine, tmp_path):
    """A dataset marked incomplete still loads, unchecked, for who asks for it."""
    d = tmp_path / "d"
    shutil.copytree(pristine, d)
    _edit_json(d / "manifest.json", lambda m: m.update(complete=False))
    assert load_dataset(d, verify=False)["skill_id"].nunique() == 4


def test_verified_frame_equals_the_unchecked_one(pristine):
    import pandas as pd

    pd.testing.assert_frame_equal(load_dataset(pristine), load_dataset(pristine, verify=False))


def test_a_dataset_of_rejected_skills_only_has_no_rows(tmp_path):
    out = tmp_path / "dry"
    collect(
        small_config(out, tank_energy_j=0.02, patterns=("line",), surfaces={"planar": SurfacePlan(1, "zeroshot")}),
        progress=False,
    )
    with pytest.raises(UserError, match="every skill was rejected"):
        load_dataset(out)
    shutil.copy(__file__, _shard(out, 0, "parquet"))  # a shard where the record says none
    with pytest.raises(UserError, match="shard_00000.parquet is not part"):
        load_dataset(out)


def test_a_second_collector_of_the_same_folder_is_refused(tmp_path):
    out = tmp_path / "busy"
    with exclusive(out), pytest.raises(UserError, match="being written by another tmskills collect"):
        collect(small_config(out), progress=False)
    assert not (out / "manifest.json").exists()


# --------------------------------------------------------------------------- command line
BAD_ARGS = [
    (["--workers", "1000"], "use at most"),
    (["--workers", "-1"], "--workers"),
    (["--tank-energy", "nan"], "--tank-energy"),
    (["--tank-energy", "0"], "--tank-energy"),
    (["--min-contact-ratio", "nan"], "--min-contact-ratio"),
    (["--min-contact-ratio", "1.5"], "--min-contact-ratio"),
    (["--seed", "-1"], "--seed"),
    (["--shard-size", "0"], "--shard-size"),
    (["--skills-per-pattern", "-1"], "skills_per_pattern"),
    (["--frictions", "nan"], "--frictions"),
    (["--frictions", "0.4", "0.4"], "0.40 is given twice"),
    (["--frictions", "0.4", "0.4001"], "0.40 is given twice"),
    (["--patterns", "line", "line"], "line is given twice"),
    (["--surfaces", "planar", "planar"], "planar is given twice"),
    (["--surfaces", "nowhere"], "--surfaces nowhere"),
    (["--force", "nan"], "force_n"),
    (["--speed", "inf"], "speed_m_s"),
    (["--duration", "4", "5", "6"], "LOW HIGH"),
    (["--address", "auto"], "--address needs --backend ray"),
]


@pytest.mark.parametrize("argv, message", BAD_ARGS, ids=[" ".join(a) for a, _ in BAD_ARGS])
def test_bad_collect_arguments_are_one_line_and_exit_2_before_any_work(tmp_path, capsys, argv, message):
    out = tmp_path / "never"
    assert main(["collect", "--quick", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err
    assert not out.exists()


def test_backend_ray_without_ray_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    assert main(["collect", "--quick", "--out", str(tmp_path / "x"), "--backend", "ray"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and 'pip install -e ".[ray]"' in err


@pytest.mark.parametrize("text, message", [("[1, 2]", "not a tmskills manifest"), ("{'a': 1", "not valid JSON")])
def test_a_broken_manifest_is_one_line_naming_the_file(tmp_path, capsys, text, message):
    out = tmp_path / "d"
    out.mkdir()
    (out / "manifest.json").write_text(text)
    assert main(["collect", "--quick", "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{out / 'manifest.json'}: {message}" in err
    assert main(["train", "--data", str(out), "--out", str(tmp_path / "run")]) == 2
    assert f"{out / 'manifest.json'}: {message}" in capsys.readouterr().err
