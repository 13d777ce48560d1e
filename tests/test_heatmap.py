"""The energy heat map and its query API (tmskills.learn.heatmap; tmskills heatmap)."""

import argparse
import time

import numpy as np
import pytest
import torch
from synthetic_data import make_frame

from tmskills.learn import TrainConfig, train
from tmskills.learn.heatmap import EnergyMap, _fitting

torch.set_num_threads(2)


def _plane_map() -> EnergyMap:
    """A map over a level plane at z = 0.1 m whose energy is E = 1 + 2u + 3v + 10uv (J)."""
    u, v = np.linspace(-0.1, 0.1, 5), np.linspace(-0.2, 0.2, 9)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    return EnergyMap(
        "planar",
        u,
        v,
        {"random": 1 + 2 * uu + 3 * vv + 10 * uu * vv},
        origin_m=np.array([0.5, 0.0, 0.1]),
        axes=np.eye(3),
        settings={"seed": 0},
    )


def test_energy_at_returns_the_grid_value_at_every_grid_point():
    m = _plane_map()
    for i, j in np.ndindex(m.energy_j["random"].shape):
        assert m.energy_at((m.u_m[i], m.v_m[j])) == pytest.approx(m.energy_j["random"][i, j], abs=1e-12)


def test_energy_at_is_bilinear_between_grid_points():
    """Bilinear interpolation reproduces 1 + 2u + 3v + 10uv exactly, and is linear along each axis."""
    m = _plane_map()
    rng = np.random.default_rng(0)
    for u, v in rng.uniform([-0.1, -0.2], [0.1, 0.2], (50, 2)):
        assert m.energy_at((u, v)) == pytest.approx(1 + 2 * u + 3 * v + 10 * u * v, abs=1e-12)
    a, b = m.energy_at((m.u_m[1], m.v_m[2])), m.energy_at((m.u_m[2], m.v_m[2]))
    assert m.energy_at((0.3 * m.u_m[1] + 0.7 * m.u_m[2], m.v_m[2])) == pytest.approx(0.3 * a + 0.7 * b)


def test_world_points_are_projected_onto_the_plane_and_outside_is_nan():
    m = _plane_map()
    assert m.energy_at([0.55, 0.1, 0.13]) == pytest.approx(m.energy_at((0.05, 0.1)))  # height ignored
    assert np.isnan(m.energy_at((0.2, 0.0))) and np.isnan(m.energy_at([0.5, 0.3, 0.1]))
    uu, vv = np.meshgrid(np.linspace(-0.12, 0.1, 7), np.linspace(-0.2, 0.2, 5), indexing="ij")
    grid = m.energy_on(uu, vv)
    expected = [[m.energy_at((a, b)) for a, b in zip(ru, rv)] for ru, rv in zip(uu, vv)]
    np.testing.assert_allclose(grid, expected, atol=1e-12)


def test_energy_at_answers_in_well_under_a_millisecond():
    """The planner queries the map inside its loop: a generous bound of 0.2 ms per call."""
    m = _plane_map()
    m.energy_at((0.01, 0.02))
    start = time.perf_counter()
    for k in range(2000):
        m.energy_at((0.0001 * (k % 100), 0.02))
    assert (time.perf_counter() - start) / 2000 < 2e-4


def test_save_and_load_give_the_same_map(tmp_path):
    m = _plane_map()
    m.save(tmp_path / "map.npz")
    back = EnergyMap.load(tmp_path / "map.npz")
    assert back.surface == "planar" and back.settings == {"seed": 0}
    np.testing.assert_array_equal(back.energy_j["random"], m.energy_j["random"])
    assert back.energy_at([0.52, -0.03, 0.1]) == m.energy_at([0.52, -0.03, 0.1])


def test_each_skill_starts_at_its_grid_point_inside_the_patch():
    """A shape leaving the patch from a corner is turned until it fits, still starting there."""
    bounds = np.array([[0.0, 0.1], [0.0, 0.1]])
    shape = np.stack([np.linspace(0, -0.05, 20), np.linspace(0, 0.03, 20)], axis=1)
    (uv,) = _fitting((0.0, 0.0), [shape], bounds, 1)
    np.testing.assert_allclose(uv[0], (0.0, 0.0))
    assert np.all(uv >= -1e-12) and np.all(uv <= 0.1)
    assert _fitting((0.05, 0.05), [shape * 10], bounds, 1) == []  # too big anywhere


@pytest.fixture(scope="module")
def estimator():
    cfg = TrainConfig(
        epochs=1, batch_size=32, lr=1e-3, device="cpu", filters=16, decoder_hidden=16, train_friction=None
    )
    return train(make_frame(6, 150).assign(friction=0.4), cfg, progress=False).estimator


def test_built_map_holds_the_predicted_budget_of_the_skills_at_each_point(estimator):
    m = EnergyMap.build(estimator, "curved", "line", grid=(2, 2), duration_s=1.5, skills_per_point=1)
    assert m.energy_j["line"].shape == (2, 2) and np.all(np.isfinite(m.energy_j["line"]))
    assert m.energy_at((m.u_m[1], m.v_m[0]), "line") == pytest.approx(m.energy_j["line"][1, 0])


def test_heatmap_command_writes_the_picture_and_the_map(estimator, tmp_path, capsys):
    from tmskills.commands import heatmap as command

    estimator.save(tmp_path / "model.pt")
    parser = argparse.ArgumentParser()
    command.add_arguments(parser)
    args = parser.parse_args(
        [
            "--model",
            str(tmp_path),
            "--surface",
            "curved",
            "--out",
            str(tmp_path / "heat.png"),
            "--grid",
            "2",
            "2",
            "--skills-per-point",
            "1",
            "--duration",
            "1.5",
        ]
    )
    assert command.run(args) == 0
    assert (tmp_path / "heat.png").stat().st_size > 0
    assert EnergyMap.load(tmp_path / "heat.npz").energy_j["random"].shape == (2, 2)
    assert "curved, random" in capsys.readouterr().out
