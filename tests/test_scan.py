"""The virtual depth sensor and the surface fitted to its cloud (skills/scan.py, skills/surface_model.py)."""

import mujoco
import numpy as np
import pytest

from tmskills.cell import robot
from tmskills.cell.scene import build_cell
from tmskills.cell.surfaces import Surface, get_surface
from tmskills.skills.scan import SENSOR_POS_M, scan_cell, scan_surface
from tmskills.skills.surface_model import fit_surface

SURFACES = ("planar", "inclined", "curved")
# A surface no planner has seen: 10 degrees of tilt and a 1 cm ripple.
WAVY = Surface(
    "wavy",
    height=lambda x, y: 0.01 * np.sin(2 * np.pi * x / 0.25) * np.cos(2 * np.pi * y / 0.3),
    tilt_rad=np.deg2rad(-10.0),
)


def _true_height_gap(surface, points):
    local = surface.world_to_local(points)
    return local[:, 2] - surface.height(local[:, 0], local[:, 1])


def _true_normal(surface, x, y, h=1e-5):
    n = np.cross(
        surface.surface_point(x + h, y) - surface.surface_point(x - h, y),
        surface.surface_point(x, y + h) - surface.surface_point(x, y - h),
    )
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def test_the_arm_at_home_would_block_the_sensor_but_is_not_seen():
    """At home the tool hangs between sensor and patch; the scan still sees only the surface."""
    cell = build_cell("planar")
    data = mujoco.MjData(cell.model)
    data.qpos[cell.arm_qpos] = robot.HOME_Q
    mujoco.mj_forward(cell.model, data)
    tcp = data.site_xpos[cell.tcp_site]
    ray = (tcp - SENSOR_POS_M) / np.linalg.norm(tcp - SENSOR_POS_M)
    geom = np.zeros(1, np.int32)
    mujoco.mj_ray(cell.model, data, np.array(SENSOR_POS_M), ray, None, 1, -1, geom)
    assert geom[0] not in cell.surface_geoms  # a plain ray would hit the arm
    points = scan_cell(cell, arm_q=robot.HOME_Q)
    assert np.abs(_true_height_gap(cell.surface, points)).max() < 1e-9


@pytest.mark.parametrize("name", SURFACES)
def test_scan_covers_the_whole_patch_and_lies_on_it(name):
    """Every point lies on the surface (the curved height field is ~0.1 mm off its formula),
    and the cloud spans the 0.4 x 0.4 m patch at ~5 mm spacing."""
    surface = get_surface(name)
    points = scan_surface(name)
    assert np.abs(_true_height_gap(surface, points)).max() < 1e-4
    local = surface.world_to_local(points)
    assert np.all(local[:, :2].min(axis=0) < -0.195) and np.all(local[:, :2].max(axis=0) > 0.195)
    assert len(points) > 5000


def test_range_noise_is_gaussian_of_the_given_size_and_seeded():
    """1 mm range noise scatters points ~1 mm off the surface; the same seed gives the same scan."""
    surface = get_surface("planar")
    a = scan_surface("planar", noise_m=0.001, seed=4)
    assert np.std(_true_height_gap(surface, a)) == pytest.approx(0.001, rel=0.1)
    assert np.array_equal(a, scan_surface("planar", noise_m=0.001, seed=4))
    assert not np.array_equal(a, scan_surface("planar", noise_m=0.001, seed=5))


@pytest.mark.parametrize(
    "surface, max_angle_deg",
    [(get_surface("inclined"), 1.0), (get_surface("curved"), 1.0), (WAVY, 2.0)],
    ids=["inclined", "curved", "unseen-wavy"],
)
def test_fitted_surface_matches_the_true_one(surface, max_angle_deg):
    """Fitted from the cloud alone, points are within 0.5 mm and normals within 1 degree of the
    true surface over the patch inside the pad margin; on a never-seen ripple with 14 degree
    slopes the 20 mm smoothing window costs up to 2 degrees."""
    model = fit_surface(scan_cell(build_cell(surface)))
    uc, vc = model.centre_uv
    u, v = np.meshgrid(np.linspace(-0.17, 0.17, 15) + uc, np.linspace(-0.17, 0.17, 15) + vc)
    points = model.point(u, v).reshape(-1, 3)
    assert np.abs(_true_height_gap(surface, points)).max() < 5e-4
    local = surface.world_to_local(points)
    true_n = _true_normal(surface, local[:, 0], local[:, 1])
    angle = np.degrees(np.arccos(np.clip(np.sum(model.normal(u, v).reshape(-1, 3) * true_n, 1), -1, 1)))
    assert angle.max() < max_angle_deg


def test_plane_frame_recovers_the_15_degree_incline():
    """The fitted frame's normal is tilted 15 degrees about world x; u stays along world x."""
    model = fit_surface(scan_surface("inclined"))
    normal = model.axes[:, 2]
    assert np.degrees(np.arccos(normal[2])) == pytest.approx(15.0, abs=0.01)
    assert model.axes[:, 0] == pytest.approx([1.0, 0.0, 0.0], abs=1e-6)
    (u0, u1), (v0, v1) = model.extent_uv
    assert u1 - u0 == pytest.approx(0.4, abs=0.006) and v1 - v0 == pytest.approx(0.4, abs=0.01)


def test_noisy_scan_is_smoothed_to_a_fraction_of_the_noise():
    """Under 1 mm range noise the fitted planar surface stays within 0.7 mm and 2 degrees."""
    model = fit_surface(scan_surface("planar", noise_m=0.001, seed=1))
    u, v = np.meshgrid(np.linspace(-0.17, 0.17, 20), np.linspace(-0.17, 0.17, 20))
    u, v = u + model.centre_uv[0], v + model.centre_uv[1]
    assert np.abs(model.point(u, v)[..., 2] - 0.30).max() < 7e-4
    assert np.degrees(np.arccos(model.normal(u, v)[..., 2])).max() < 2.0
