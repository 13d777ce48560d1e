"""scripts/train_rl.py end to end on a tiny budget: the plumbing, not a learning target."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _train_rl(out: Path) -> subprocess.CompletedProcess:
    done = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts" / "train_rl.py"),
            "--tasks",
            "dirt",
            "--seeds",
            "0",
            "--dirt-steps",
            "64",
            "--eval-episodes",
            "1",
            "--workers",
            "1",
            "--randomise",
            "--no-progress",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return done


def test_train_rl_writes_tables_curves_and_models_and_a_rerun_reuses_them(tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "rl"
    _train_rl(out)
    table = (out / "results.md").read_text()
    for row in (
        "| random |",
        "| zero |",
        "| zigzag |",
        "| area planner |",
        "PPO (64 steps), mode action",
        "PPO (64 steps), sampled action",
        "PPO trained randomised (64 steps), mode action, on the plain task",
        "PPO trained randomised (64 steps), mode action, on the randomised task",
    ):
        assert row in table
    report = json.loads((out / "results.json").read_text())
    assert report["tasks"]["dirt"]["policies"]["zigzag"]["eval"][0]["episodes"] == 1
    assert (out / "curves_dirt.png").stat().st_size > 0
    assert (out / "dirt" / "ppo_seed0.zip").is_file()
    assert (out / "dirt" / "ppo_randomised_seed0.zip").is_file()
    # A second run (as after an interruption) evaluates the finished trainings instead of
    # training again, and reports the same figures.
    (out / "dirt" / "ppo_seed0.zip").unlink()  # ... except where the model is missing
    again = _train_rl(out)
    assert again.stdout.count("reusing the finished training") == 1
    assert "ppo_randomised_seed0: reusing" in again.stdout
    rerun = json.loads((out / "results.json").read_text())
    name = "PPO trained randomised (64 steps), mode action, on the plain task"
    assert rerun["tasks"]["dirt"]["policies"][name]["eval"] == report["tasks"]["dirt"]["policies"][name]["eval"]


def _train_rl_module():
    """scripts/train_rl.py as a module (its thread settings must not leak into the tests)."""
    import importlib.util
    import os
    from unittest import mock

    spec = importlib.util.spec_from_file_location("train_rl", ROOT / "scripts" / "train_rl.py")
    module = importlib.util.module_from_spec(spec)
    with mock.patch.dict(os.environ), mock.patch.dict(sys.modules, {"train_rl": module}):
        spec.loader.exec_module(module)
    return module


def test_update_readme_writes_between_the_markers_of_the_rl_page(tmp_path):
    module = _train_rl_module()
    begin, end = module.RESULTS_BEGIN, module.RESULTS_END
    assert module.RESULTS_PAGE == ROOT / "docs" / "rl.md"
    text = module.RESULTS_PAGE.read_text()
    assert text.count(begin) == 1 and text.count(end) == 1 and text.index(begin) < text.index(end)
    page = tmp_path / "docs" / "rl.md"
    page.parent.mkdir()
    page.write_text(text)
    curve = tmp_path / "curves_dirt.png"
    curve.write_bytes(b"png")
    module.update_results_page("| new table |", [curve], page)
    written = page.read_text()
    assert written.split(begin)[0] == text.split(begin)[0]  # the page around it is kept
    assert written.split(end)[1] == text.split(end)[1]
    assert "| new table |\n![curves_dirt](img/rl_curves_dirt.png)\n" + end in written
    (block,) = module.docs_blocks.read_blocks(page)  # stamped: the content hash matches, no provenance unknown
    assert block.name == "rl-results" and module.docs_blocks.check_block(block) == []
    assert (page.parent / "img" / "rl_curves_dirt.png").read_bytes() == b"png"
