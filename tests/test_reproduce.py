"""tmskills.reproduce: the pipeline runner, on tiny fake stages (python -c commands writing files).

Each fact: a stage whose inputs are unchanged is skipped; one whose config, source, command or
upstream output changed runs again, and says which; an interrupted or failed stage leaves the
earlier stages' outputs and stamps, names itself and its log, and the next run resumes there;
--skip lists a stage as missing; existing outputs are adopted (by hand or by their own record)
instead of remade; --dry-run and --list write nothing.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tmskills import docs_blocks, reproduce
from tmskills.errors import UserError
from tmskills.reproduce import Output, Stage

ROOT = Path(__file__).resolve().parents[1]


def _py(code: str) -> tuple[str, ...]:
    return ("{python}", "-c", code)


def _writer(out: str, text: str, count: str) -> tuple[str, ...]:
    """A command that writes ``text`` into ``out`` and appends a line to ``count`` (how often it ran)."""
    return _py(
        f"from pathlib import Path; Path({out!r}).parent.mkdir(parents=True, exist_ok=True); "
        f"Path({out!r}).write_text({text!r}); open({count!r}, 'a').write('x\\n')"
    )


def _runs(root: Path, count: str) -> int:
    path = root / count
    return len(path.read_text().splitlines()) if path.exists() else 0


@pytest.fixture
def tree(tmp_path):
    (tmp_path / "cfg.toml").write_text("a = 1\n")
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "code.py").write_text("X = 1\n")
    (tmp_path / "src" / "other.py").write_text("Y = 1\n")
    return tmp_path


def _stages(extra_first=(), **over) -> list[Stage]:
    first = Stage(
        "first",
        "writes a.txt from the config",
        commands=(
            _py(
                "from pathlib import Path; Path('out').mkdir(exist_ok=True); "
                "Path('out/a.txt').write_text(Path('cfg.toml').read_text()); open('n_first', 'a').write('x\\n')"
            ),
            *extra_first,
        ),
        outputs=(Output("out/a.txt"),),
        configs=("cfg.toml",),
        sources=("src/code.py",),
        **over,
    )
    second = Stage(
        "second",
        "reads a.txt, writes b.txt",
        commands=(
            _py(
                "from pathlib import Path; Path('out/b.txt').write_text(Path('out/a.txt').read_text() * 2); "
                "open('n_second', 'a').write('x\\n')"
            ),
        ),
        outputs=(Output("out/b.txt"),),
        after=("first",),
        sources=("src",),
    )
    third = Stage(
        "third", "independent", commands=(_writer("out/c.txt", "c", "n_third"),), outputs=(Output("out/c.txt"),)
    )
    return [first, second, third]


def _run(stages, root, **kw):
    notes = []
    status, results = reproduce.run(stages, root, note=notes.append, **kw)
    return status, {r.stage: r for r in results}, "\n".join(notes)


def test_a_second_run_regenerates_nothing_and_says_so(tree):
    status, r, _ = _run(_stages(), tree)
    assert status == 0 and {x.outcome for x in r.values()} == {"regenerated"}
    assert (tree / "out" / "b.txt").read_text() == "a = 1\n" * 2
    stamp = json.loads((tree / "runs/.reproduce/first.json").read_text())
    assert stamp["status"] == "regenerated" and stamp["outputs"]["out/a.txt"] == docs_blocks.digest(b"a = 1\n")
    status, r, notes = _run(_stages(), tree)
    assert status == 0 and {x.outcome for x in r.values()} == {"reused"}
    assert [_runs(tree, n) for n in ("n_first", "n_second", "n_third")] == [1, 1, 1]
    report = (tree / "runs/.reproduce/report.md").read_text()
    assert "Nothing regenerated" in report and "Nothing regenerated" in notes
    assert json.loads((tree / "runs/.reproduce/report.json").read_text())["stages"][0]["outcome"] == "reused"


def test_a_changed_config_reruns_the_stage_and_those_after_it_naming_the_input(tree):
    _run(_stages(), tree)
    (tree / "cfg.toml").write_text("a = 2\n")
    listing = reproduce.list_stages(_stages(), tree)
    assert "first" in listing and "cfg.toml changed" in listing
    status, r, _ = _run(_stages(), tree)
    assert (r["first"].outcome, r["second"].outcome, r["third"].outcome) == ("regenerated", "regenerated", "reused")
    assert "cfg.toml changed" in r["first"].reason and "input first: out/a.txt changed" in r["second"].reason
    assert (tree / "out" / "b.txt").read_text() == "a = 2\n" * 2


def test_an_upstream_rerun_with_the_same_output_leaves_the_stage_after_it_fresh(tree):
    _run(_stages(), tree)
    (tree / "src" / "code.py").write_text("X = 2\n")  # first's source changes, its output does not
    status, r, _ = _run(_stages(), tree)
    assert r["first"].outcome == "regenerated" and "source changed: src/code.py" in r["first"].reason
    assert r["second"].outcome == "regenerated"  # second's sources (src/) include code.py
    (tree / "src" / "other.py").write_text("Y = 2\n")
    status, r, _ = _run(_stages(), tree)
    assert (r["first"].outcome, r["second"].outcome) == ("reused", "regenerated")
    assert "source changed: src/other.py" in r["second"].reason


def test_an_output_changed_by_hand_or_a_changed_command_makes_the_stage_stale(tree):
    _run(_stages(), tree)
    (tree / "out" / "c.txt").write_text("edited")
    stages = _stages()
    stages[0] = Stage(**{**stages[0].__dict__, "commands": stages[0].commands + (_py("pass"),)})
    rows = dict((s.name, a) for s, a in reproduce.assess_all(stages, tree))
    assert rows["third"].state == "stale" and rows["third"].reasons == ["out/c.txt changed since its stamp"]
    assert rows["first"].state == "stale" and rows["first"].reasons == ["its commands changed"]


def test_an_interrupted_stage_keeps_the_earlier_ones_and_the_next_run_resumes_there(tree):
    interrupt = _py(
        "import os, signal, time\n"
        "from pathlib import Path\n"
        "if not Path('go_on').exists():\n"
        "    os.kill(os.getppid(), signal.SIGTERM); time.sleep(60)"
    )
    stages = _stages()
    stages[1] = Stage(**{**stages[1].__dict__, "commands": (interrupt, *stages[1].commands)})
    status, r, _ = _run(stages, tree)
    assert status == 130 and r["first"].outcome == "regenerated"
    assert r["second"].outcome == "interrupted" and "resume" in r["second"].reason
    assert r["third"].outcome == "missing" and "second interrupted" in r["third"].reason
    assert (tree / "runs/.reproduce/first.json").exists() and not (tree / "runs/.reproduce/second.json").exists()
    assert not (tree / "runs/.reproduce/.reproduce.lock").exists()  # an interrupted run ends cleanly: no lock left
    (tree / "go_on").write_text("")
    status, r, _ = _run(stages, tree)
    assert status == 0 and r["first"].outcome == "reused" and r["second"].outcome == "regenerated"
    assert _runs(tree, "n_first") == 1 and _runs(tree, "n_second") == 1


def test_a_failed_stage_names_itself_and_its_log_and_keeps_the_earlier_outputs(tree):
    fail = _py("import sys; print('the thing broke', file=sys.stderr); sys.exit(3)")
    stages = _stages()
    stages[1] = Stage(**{**stages[1].__dict__, "commands": (fail,)})
    status, r, notes = _run(stages, tree)
    assert status == 1
    assert r["second"].outcome == "failed" and "runs/.reproduce/logs/second.log" in r["second"].reason
    assert "the thing broke" in (tree / "runs/.reproduce/logs/second.log").read_text()
    assert r["third"].outcome == "missing" and (tree / "out" / "a.txt").exists()
    assert "Stage **second** failed" in (tree / "runs/.reproduce/report.md").read_text()
    assert "second: failed" in notes
    status, r, _ = _run(_stages(), tree)  # fixed: the next run resumes at second
    assert (r["first"].outcome, r["second"].outcome) == ("reused", "regenerated")


def test_a_stage_that_succeeds_without_writing_its_output_fails(tree):
    stages = [Stage("lazy", "writes nothing", commands=(_py("pass"),), outputs=(Output("out/never.txt"),))]
    status, r, _ = _run(stages, tree)
    assert status == 1 and r["lazy"].outcome == "failed" and "out/never.txt does not exist" in r["lazy"].reason
    assert not (tree / "runs/.reproduce/lazy.json").exists()


def test_skipped_stages_are_listed_missing_and_so_are_the_stages_that_need_them(tree):
    _run(_stages(), tree)  # everything exists and is fresh: a skip still says missing
    status, r, _ = _run(_stages(), tree, skip=["first"])
    assert status == 0
    assert r["first"].outcome == "missing" and "--skip" in r["first"].reason
    assert r["second"].outcome == "missing" and "needs first" in r["second"].reason
    assert r["third"].outcome == "reused"
    assert "| first | missing |" in (tree / "runs/.reproduce/report.md").read_text()


def test_only_and_until_run_the_chosen_stages(tree):
    status, r, _ = _run(_stages(), tree, until="second")
    assert (r["first"].outcome, r["second"].outcome, r["third"].outcome) == ("regenerated", "regenerated", "missing")
    status, r, _ = _run(_stages(), tree, only=["third"])
    assert r["third"].outcome == "regenerated" and r["first"].outcome == "reused"


def test_existing_outputs_are_adopted_by_hand_instead_of_remade(tree):
    (tree / "out").mkdir()
    (tree / "out" / "a.txt").write_text("made before\n")
    rows = dict((s.name, a) for s, a in reproduce.assess_all(_stages(), tree))
    assert rows["first"].state == "stale" and "--adopt first" in rows["first"].reasons[0]
    status, r, _ = _run(_stages(), tree, adopt=["first"])
    assert r["first"].outcome == "adopted" and r["second"].outcome == "regenerated"
    assert _runs(tree, "n_first") == 0 and (tree / "out" / "b.txt").read_text() == "made before\n" * 2
    assert json.loads((tree / "runs/.reproduce/first.json").read_text())["status"] == "adopted"
    status, r, _ = _run(_stages(), tree)
    assert r["first"].outcome == "reused" and r["second"].outcome == "reused"


def test_an_output_that_records_its_inputs_is_adopted_without_being_asked(tree):
    (tree / "out").mkdir()
    (tree / "out" / "a.txt").write_text("a = 1\n")

    def records_same(root):
        return (
            "out/a.txt holds the config"
            if (root / "out/a.txt").read_text() == (root / "cfg.toml").read_text()
            else None
        )

    status, r, _ = _run(_stages(adopt=records_same), tree)
    assert r["first"].outcome == "adopted" and r["first"].reason == "out/a.txt holds the config"
    assert _runs(tree, "n_first") == 0
    (tree / "runs/.reproduce/first.json").unlink()
    (tree / "out" / "a.txt").write_text("something else\n")
    status, r, _ = _run(_stages(adopt=records_same), tree)
    assert r["first"].outcome == "regenerated"


def test_adopting_a_stage_without_outputs_is_refused_before_anything_runs(tree):
    with pytest.raises(UserError, match=r"--adopt second: out/b.txt does not exist"):
        _run(_stages(), tree, adopt=["second"])
    with pytest.raises(UserError, match=r"--skip nope: no such stage \(the stages: first, second, third\)"):
        _run(_stages(), tree, skip=["nope"])
    assert not (tree / "out").exists() and not (tree / "runs").exists()


def test_a_dry_run_says_what_would_run_and_writes_nothing(tree):
    notes = []
    status, results = reproduce.run(_stages(), tree, dry_run=True, note=notes.append)
    assert status == 0 and [r.outcome for r in results] == ["would run", "would run", "would run"]
    assert any("$ python -c" in n for n in notes)
    assert not (tree / "out").exists() and not (tree / "runs").exists()


def test_stdout_of_a_stage_goes_to_its_file_only_when_it_succeeds(tree):
    ok = Stage(
        "bench", "prints", commands=(_py("print('{\"x\": 1}')"),), outputs=(Output("out/x.json"),), stdout="out/x.json"
    )
    status, r, _ = _run([ok], tree)
    assert status == 0 and json.loads((tree / "out/x.json").read_text()) == {"x": 1}
    bad = Stage(
        "bad",
        "prints, fails",
        commands=(_py("print(1); raise SystemExit(1)"),),
        outputs=(Output("out/y"),),
        stdout="out/y",
    )
    _run([bad], tree)
    assert not (tree / "out/y").exists() and not list((tree / "out").glob(".y*"))


def test_a_publishing_stage_writes_its_block_and_reports_the_figures_that_moved(tree):
    page = tree / "page.md"
    page.write_text("# Page\n\n<!-- gen:t:begin provenance=unknown -->\n| row | 1.00 |\n<!-- gen:t:end -->\n")

    def publish(root):
        old = docs_blocks.write_block(root / "page.md", "t", "| row | 1.25 |", {"commit": "abc", "labels": "x"})
        return {"page.md#t": docs_blocks.moved_figures(old, "| row | 1.25 |")}

    stage = Stage("docs", "writes the block", outputs=(Output("page.md#t", "block"),), publish=publish)
    rows = dict((s.name, a) for s, a in reproduce.assess_all([stage], tree))
    assert rows["docs"].state == "missing"  # unknown provenance is not an output
    status, r, _ = _run([stage], tree)
    assert r["docs"].outcome == "regenerated" and r["docs"].moved == {"page.md#t": ["row: 1.00 → 1.25"]}
    assert "row: 1.00 → 1.25" in (tree / "runs/.reproduce/report.md").read_text()
    status, r, _ = _run([stage], tree)
    assert r["docs"].outcome == "reused"


def test_the_command_line_refuses_bad_stages_in_one_line(tmp_path):
    env_cmd = [sys.executable, "-m", "tmskills.cli", "reproduce"]
    out = subprocess.run([*env_cmd, "--only", "nope"], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.strip().startswith("tmskills reproduce: error: --only nope: no such stage (the stages: collect,")
    out = subprocess.run([*env_cmd, "--list", "--root", str(tmp_path)], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 2 and "not a tmskills checkout" in out.stderr and len(out.stderr.splitlines()) == 1
    assert not (tmp_path / "runs").exists()


def test_the_real_stage_table_is_in_dependency_order_and_lists_every_stage():
    from tmskills.reproduce_stages import STAGES

    seen = set()
    for stage in STAGES:
        assert set(stage.after + stage.optional) <= seen, f"{stage.name} comes before {set(stage.after) - seen}"
        seen.add(stage.name)
    names = [s.name for s in STAGES]
    for must in ("collect", "train", "train-tcn_mu", "train-tcn_f64", "evaluate", "calibrate", "safety", "area", "rl"):
        assert must in names
    evaluate = next(s for s in STAGES if s.name == "evaluate")
    assert "--finetune" in evaluate.commands[0] and "--friction-model" in evaluate.commands[0]


def test_a_model_is_adopted_when_its_checkpoint_records_the_dataset_and_the_command_settings(tmp_path, monkeypatch):
    sys.path.insert(0, str(ROOT / "tests"))
    from synthetic_data import make_frame, save_dataset

    from tmskills import cli
    from tmskills.reproduce_stages import adopt_model

    save_dataset(make_frame(4, 120).assign(friction=0.4), tmp_path / "data" / "default")
    monkeypatch.chdir(tmp_path)
    flags = ("--model", "tcn", "--epochs", "1", "--filters", "8", "--batch-size", "32", "--quiet")
    command = ("{tmskills}", "train", "--data", "data/default", *flags, "--out", "runs/tiny", "--overwrite")
    assert cli.main(list(command[1:])) == 0
    assert "records the digest of data/default" in adopt_model(command)(tmp_path)
    other = tuple("2" if a == "1" else a for a in command)  # --epochs 2: other settings
    assert adopt_model(other)(tmp_path) is None
    save_dataset(make_frame(5, 120).assign(friction=0.4), tmp_path / "data" / "default")  # another dataset
    assert adopt_model(command)(tmp_path) is None


def test_a_stage_goes_without_an_optional_input_that_is_missing_and_reruns_once_it_exists(tree):
    def build(available):
        return (_writer("out/d.txt", "with c" if "third" in available else "alone", "n_fourth"),)

    fourth = Stage(
        "fourth", "uses c.txt when there is one", outputs=(Output("out/d.txt"),), optional=("third",), build=build
    )
    stages = [*_stages(), fourth]
    status, r, _ = _run(stages, tree, skip=["third"])
    assert r["third"].outcome == "missing" and r["fourth"].outcome == "regenerated"
    assert "without third (missing)" in r["fourth"].reason and (tree / "out/d.txt").read_text() == "alone"
    status, r, _ = _run(stages, tree)
    assert r["third"].outcome == "regenerated" and r["fourth"].outcome == "regenerated"
    assert (tree / "out/d.txt").read_text() == "with c"
    status, r, _ = _run(stages, tree)
    assert r["fourth"].outcome == "reused"


def test_a_dry_run_of_the_real_pipeline_lists_every_stage_and_writes_nothing():
    from tmskills.reproduce_stages import STAGES

    state = ROOT / reproduce.STATE_DIR
    before = sorted((p.name, p.stat().st_mtime_ns) for p in state.rglob("*")) if state.exists() else None
    out = subprocess.run(
        [sys.executable, "-m", "tmskills.cli", "reproduce", "--dry-run"], cwd=ROOT, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert [line.split(":")[0] for line in lines if not line.startswith(" ")][:-1] == [s.name for s in STAGES]
    assert lines[-1].startswith("dry run (nothing ran, nothing written): ")
    after = sorted((p.name, p.stat().st_mtime_ns) for p in state.rglob("*")) if state.exists() else None
    assert after == before
    out = subprocess.run(
        [sys.executable, "-m", "tmskills.cli", "reproduce", "--list", "--skip", "rl"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 2 and out.stderr.strip() == "tmskills reproduce: error: --list runs nothing: give it alone"


def test_the_figures_that_moved_in_a_block_a_command_writes_itself_are_reported(tree):
    (tree / "page.md").write_text("<!-- gen:t:begin provenance=unknown -->\n| row | 2.0 |\n<!-- gen:t:end -->\n")
    writes = _py(
        "from tmskills import docs_blocks; "
        "docs_blocks.write_block('page.md', 't', '| row | 2.5 |', {'commit': 'abc', 'labels': 'x'})"
    )
    stage = Stage("rl", "writes its own block", commands=(writes,), outputs=(Output("page.md#t", "block"),))
    status, r, _ = _run([stage], tree)
    assert status == 0 and r["rl"].moved == {"page.md#t": ["row: 2.0 → 2.5"]}
