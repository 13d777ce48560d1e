"""`tmskills rollout`: the JSON summary a user reads, and the paper's low-energy case."""

import json

import pytest

from tmskills.cli import main

KEYS = {
    "mean_normal_force",
    "force_rmse",
    "contact_ratio",
    "energy_drawn_total",
    "energy_injected_total",
    "tank_initial",
    "tank_final",
    "accounting_error",
    "valve_closed_at",
    "sim_seconds",
    "wall_seconds",
}


def _rollout(capsys, *args):
    assert main(["rollout", "--surface", "planar", "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_ample_tank_wipe_tracks_the_force_and_accounts_exactly(capsys, tmp_path):
    s = _rollout(capsys, "--tank-energy", "200", "--plot", str(tmp_path / "wipe.png"))
    assert set(s) >= KEYS
    assert s["valve_closed_at"] is None
    assert abs(s["mean_normal_force"] - 5.0) < 0.5 and s["force_rmse"] < 1.0
    assert s["contact_ratio"] > 0.95
    assert abs(s["accounting_error"]) < 1e-9
    assert s["tank_initial"] - s["energy_drawn_total"] == pytest.approx(s["tank_final"], abs=1e-9)
    assert (tmp_path / "wipe.png").stat().st_size > 10_000


def test_low_tank_closes_the_valve_early_and_the_force_collapses(capsys):
    """The paper's 0.03 J case: the tank runs dry and the wipe is not completed."""
    s = _rollout(capsys, "--tank-energy", "0.03")
    assert s["valve_closed_at"] is not None and s["valve_closed_at"] < 0.5 * s["sim_seconds"]
    assert s["contact_ratio"] < 0.6
    assert s["tank_final"] < 0.03


def test_negative_tank_energy_is_one_line_error(capsys):
    assert main(["rollout", "--tank-energy", "-1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "tank-energy" in err


def _saved(tmp_path, skill, name="skill.csv"):
    from tmskills.skills.csv_io import save_skill_csv

    return str(save_skill_csv(skill, tmp_path / name))


def test_a_skill_longer_than_the_episode_is_refused_not_reported_complete(capsys, tmp_path):
    """A 33 s skill would be cut at 30 s and, before, reported with "completed": 1.0."""
    from tmskills.skills.planner import line_across_centre

    path = _saved(tmp_path, line_across_centre("planar", 5.0, 0.005, 0.16))
    assert main(["rollout", "--surface", "planar", "--skill", path, "--json"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "longer than a rollout's 30 s episode" in err


def test_an_upside_down_skill_is_refused_naming_its_line(capsys, tmp_path):
    """Its pad would press into the air; the rollout reported it done with no contact."""
    from dataclasses import replace

    import numpy as np

    from tmskills.skills.planner import line_across_centre

    skill = line_across_centre("planar", 5.0, 0.05, 0.1)
    w, x, y, z = skill.quat.T
    path = _saved(tmp_path, replace(skill, quat=np.stack([-x, w, z, -y], axis=1)))  # q * (0, 1, 0, 0)
    assert main(["rollout", "--surface", "planar", "--skill", path, "--json"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and " line " in err and "away from the surface" in err


def test_a_rollout_cut_short_reports_the_share_it_completed():
    """Through the Python API an environment may end the episode early (its max_episode_s):
    the summary says how much of the skill ran, never 1.0."""
    from tmskills.envs.wiping import WipingEnv
    from tmskills.execute import execute_skill, summarize
    from tmskills.skills.planner import line_across_centre

    skill = line_across_centre("planar", 5.0, 0.05, 0.12)
    s = summarize(execute_skill(WipingEnv("planar", max_episode_s=1.0), skill))
    assert s["sim_seconds"] == pytest.approx(1.0)
    assert s["completed"] == pytest.approx(1.0 / skill.duration_s)
