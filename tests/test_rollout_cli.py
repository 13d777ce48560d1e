"""`tmskills rollout`: the JSON summary a user reads, and the paper's low-energy case."""

import json

import pytest

from tmskills.cli import main

KEYS = {"mean_normal_force", "force_rmse", "contact_ratio", "energy_drawn_total",
        "energy_injected_total", "tank_initial", "tank_final", "accounting_error",
        "valve_closed_at", "sim_seconds", "wall_seconds"}


def _rollout(capsys, *args):
    assert main(["rollout", "--surface", "planar", "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_ample_tank_wipe_tracks_the_force_and_accounts_exactly(capsys, tmp_path):
    s = _rollout(capsys, "--tank-energy", "200", "--plot", str(tmp_path / "wipe.png"))
    assert KEYS <= set(s)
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
