"""scripts/train_rl.py end to end on a tiny budget: the plumbing, not a learning target."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_train_rl_writes_tables_curves_and_models(tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "rl"
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "train_rl.py"), "--tasks", "dirt",
                           "--seeds", "0", "--dirt-steps", "64", "--eval-episodes", "1",
                           "--workers", "1", "--no-progress", "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    table = (out / "results.md").read_text()
    for row in ("| random |", "| zero |", "| zigzag |", "PPO (64 steps), mode action",
                "PPO (64 steps), sampled action"):
        assert row in table
    report = json.loads((out / "results.json").read_text())
    assert report["tasks"]["dirt"]["policies"]["zigzag"]["eval"][0]["episodes"] == 1
    assert (out / "curves_dirt.png").stat().st_size > 0
    assert (out / "dirt" / "ppo_seed0.zip").is_file()
