"""The docs' generated blocks carry their provenance, and a stale or hand-edited one is caught.

Reads stamps only (tmskills.docs_blocks), runs nothing heavy. A block fails when its content no
longer matches its stamp's content hash (edited by hand), when its stamp says its provenance is
unknown, when its label-sources hash is not the current code's, or when blocks that must come
from the same dataset and model (docs_blocks.GROUPS) carry different stamps.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tmskills import docs_blocks
from tmskills.errors import UserError

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

# The blocks whose figures are not yet of this version's generation: `make reproduce` rewrites
# them (stamped) from its result files. Remove an entry once its block is regenerated.
AWAITING: dict[str, str] = {}


def _blocks():
    return [b for page in PAGES for b in docs_blocks.read_blocks(page)]


def _params():
    out = []
    for block in _blocks():
        marks = ()
        if block.name in AWAITING:
            marks = pytest.mark.xfail(strict=False, reason=f"awaiting regeneration: {AWAITING[block.name]}")
        out.append(pytest.param(block, marks=marks, id=f"{Path(block.page).name}:{block.name}"))
    return out


@pytest.mark.parametrize("block", _params())
def test_each_generated_block_of_the_docs_is_current_and_untouched(block):
    problems = docs_blocks.check_block(block, docs_blocks.label_sources_hash(ROOT))
    assert not problems, "\n".join(problems)


def test_the_blocks_that_share_a_dataset_and_model_carry_the_same_stamps():
    current = [b for b in _blocks() if b.name not in AWAITING]
    problems = docs_blocks.check_groups(current)
    assert not problems, "\n".join(problems)


def test_the_docs_hold_every_block_of_the_groups_and_of_the_awaiting_list():
    names = [b.name for b in _blocks()]
    assert len(names) == len(set(names)), "two pages hold a block of the same name"
    grouped = {n for members in docs_blocks.GROUPS.values() for n in members}
    absent = (grouped | set(AWAITING)) - set(names)
    assert not absent, f"GROUPS or AWAITING name blocks no page holds: {sorted(absent)}"


def test_no_hand_edit_inside_a_block_goes_unnoticed_in_todays_docs():
    """Even awaiting blocks must match their own content hash: the unknown stamp says what they are."""
    edited = [p for b in _blocks() for p in docs_blocks.check_block(b) if "edited by hand" in p]
    assert not edited, "\n".join(edited)


# --------------------------------------------------------------------------- each failure mode fires


STAMP = {"dataset_config": "7bdf795be07cc6c1", "dataset": "a" * 16, "model": "b" * 16, "commit": "abc1234"}


def _page(tmp_path, name="page.md", blocks=(("t1", "| a | 1.00 |"),)):
    page = tmp_path / name
    markers = "".join(f"<!-- gen:{n}:begin -->\nold\n<!-- gen:{n}:end -->\n\n" for n, _ in blocks)
    page.write_text("# A page\n\ntext before\n\n" + markers + "text after\n")
    return page


def test_a_fresh_block_passes_and_the_page_around_it_is_kept(tmp_path):
    page = _page(tmp_path)
    old = docs_blocks.write_block(page, "t1", "| a | 1.00 |\n", {**STAMP, "labels": "c" * 16})
    assert old == "old"
    text = page.read_text()
    assert text.startswith("# A page\n\ntext before\n\n<!-- gen:t1:begin dataset_config=7bdf795be07cc6c1 ")
    assert text.endswith("| a | 1.00 |\n<!-- gen:t1:end -->\n\ntext after\n")
    (block,) = docs_blocks.read_blocks(page)
    assert block.stamp["content"] == docs_blocks.content_hash("| a | 1.00 |")
    assert docs_blocks.check_blocks([block], labels="c" * 16) == []


def test_a_hand_edit_inside_a_block_is_reported_in_one_line_naming_the_page_and_block(tmp_path):
    page = _page(tmp_path)
    docs_blocks.write_block(page, "t1", "| a | 1.00 |", {**STAMP, "labels": "c" * 16})
    page.write_text(page.read_text().replace("| a | 1.00 |", "| a | 0.99 |"))
    (problem,) = docs_blocks.check_blocks(docs_blocks.read_blocks(page), labels="c" * 16)
    assert "\n" not in problem and problem.startswith("page.md: block 't1' was edited by hand")


def test_a_stamp_of_other_label_sources_is_stale(tmp_path):
    page = _page(tmp_path)
    docs_blocks.write_block(page, "t1", "| a | 1.00 |", {**STAMP, "labels": "c" * 16})
    (problem,) = docs_blocks.check_blocks(docs_blocks.read_blocks(page), labels="d" * 16)
    assert "other label-affecting sources" in problem and "another generation" in problem


def test_the_label_sources_hash_follows_the_code(tmp_path):
    for rel in docs_blocks.LABEL_SOURCES[:2]:
        (tmp_path / rel).mkdir(parents=True)
        (tmp_path / rel / "a.py").write_text("X = 1\n")
    before = docs_blocks.label_sources_hash(tmp_path)
    (tmp_path / docs_blocks.LABEL_SOURCES[0] / "a.py").write_text("X = 2\n")
    assert docs_blocks.label_sources_hash(tmp_path) != before
    assert docs_blocks.label_sources_hash(ROOT) == docs_blocks.label_sources_hash(ROOT)


def test_an_unknown_provenance_fails_saying_what_is_known(tmp_path):
    page = _page(tmp_path)
    docs_blocks.write_block(page, "t1", "| a | 1 |", docs_blocks.unknown_stamp("| a | 1 |", "an old run"))
    (problem,) = docs_blocks.check_blocks(docs_blocks.read_blocks(page), labels="c" * 16)
    assert problem == "page.md: block 't1' has unknown provenance (an old run)"


def test_blocks_of_one_group_from_different_models_fail(tmp_path):
    page = _page(tmp_path, blocks=(("t1", ""), ("t2", "")))
    docs_blocks.write_block(page, "t1", "| a | 1 |", {**STAMP, "labels": "c" * 16})
    docs_blocks.write_block(page, "t2", "| b | 2 |", {**STAMP, "model": "e" * 16, "labels": "c" * 16})
    groups = {"the default model": ("t1", "t2")}
    (problem,) = docs_blocks.check_blocks(docs_blocks.read_blocks(page), labels="c" * 16, groups=groups)
    assert problem.startswith("the default model: the blocks carry different model (")
    assert "page.md:t1" in problem and "page.md:t2" in problem
    docs_blocks.write_block(page, "t2", "| b | 2 |", {**STAMP, "commit": "later", "labels": "c" * 16})
    assert docs_blocks.check_blocks(docs_blocks.read_blocks(page), labels="c" * 16, groups=groups) == []


def test_broken_markers_and_a_missing_block_are_one_line_errors(tmp_path):
    page = tmp_path / "p.md"
    page.write_text("a\n<!-- gen:t1:begin -->\n| x |\n")
    with pytest.raises(UserError, match=r"p.md: line 2: block 't1' has no <!-- gen:t1:end -->"):
        docs_blocks.read_blocks(page)
    page.write_text("a\n<!-- gen:t1:end -->\n")
    with pytest.raises(UserError, match=r"line 2: <!-- gen:t1:end --> has no begin marker"):
        docs_blocks.read_blocks(page)
    page.write_text("<!-- gen:t1:begin -->\n<!-- gen:t2:begin -->\n<!-- gen:t2:end -->\n<!-- gen:t1:end -->\n")
    with pytest.raises(UserError, match=r"block 't2' inside block 't1'"):
        docs_blocks.read_blocks(page)
    page = _page(tmp_path)
    before = page.read_text()
    with pytest.raises(UserError, match=r"no generated block 'nope' \(add the markers"):
        docs_blocks.write_block(page, "nope", "| x |", STAMP)
    assert page.read_text() == before


def test_moved_figures_name_the_rows_whose_numbers_changed():
    old = "| set | a | b |\n|---|---|---|\n| test | 1.06 ± 0.96 | 4.98 |\n| planar | 4.04 | 8.07 |"
    new = "| set | a | b |\n|---|---|---|\n| test | 1.10 ± 0.96 | 4.98 |\n| planar | 4.04 | 8.07 |\n| x | 1 | 2 |"
    assert docs_blocks.moved_figures(old, new) == ["test: a 1.06 → 1.10", "x: new row (1 / 2)"]
    assert docs_blocks.moved_figures(new, new) == []


def test_a_row_whose_label_holds_a_count_or_a_fitted_scale_is_compared_with_its_old_self():
    head = "| s | e | m |\n|---|---|---|\n"
    old = head + "| planar (120) | TCN | 4.04 |\n| planar | GRU | 3.4 |\n| planar | TCN × 0.964, fitted | 2.54 |"
    new = head + "| planar (118) | TCN | 4.64 |\n| planar | GRU | 3.4 |\n| planar | TCN × 0.945, fitted | 2.54 |"
    assert docs_blocks.moved_figures(old, new) == [
        "planar (118): was “planar (120)”; m 4.04 → 4.64",
        "planar | TCN × 0.945, fitted: was “planar | TCN × 0.964, fitted”",
    ]
