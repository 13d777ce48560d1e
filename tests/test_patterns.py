"""Wiping patterns and the planner that times them into skills (tmskills/skills/patterns.py, planner.py)."""

import numpy as np
import pytest

from tmskills.cell.geometry import quat_to_mat
from tmskills.envs.wiping import WipingEnv
from tmskills.execute import execute_skill, summarize
from tmskills.skills.patterns import MARGIN_M, PATTERNS, sample_path
from tmskills.skills.planner import APPROACH_HEIGHT_M, APPROACH_S, line_across_centre, plan_on_surface, plan_skill
from tmskills.skills.surface_model import scanned_surface

SURFACES = ("planar", "inclined", "curved")
BOUNDS = ((-0.175, 0.175), (-0.15, 0.18))


@pytest.mark.parametrize("pattern", PATTERNS)
def test_paths_stay_in_bounds_with_exact_length_and_a_smooth_turn(pattern):
    """For 40 seeds each path lies inside the bounds, travels exactly the asked length, and
    never turns tighter than a 9 mm radius (no corners the arm would have to stop at)."""
    for seed in range(40):
        path = sample_path(pattern, np.random.default_rng(seed), BOUNDS, 0.25)
        uv = path.uv
        low, high = np.array(BOUNDS).T
        assert np.all(uv.min(axis=0) >= low) and np.all(uv.max(axis=0) <= high)
        steps = np.diff(uv, axis=0)
        assert np.linalg.norm(steps, axis=1).sum() == pytest.approx(0.25, abs=1e-4)
        heading = np.arctan2(steps[:, 1], steps[:, 0])
        turn = np.abs(np.angle(np.exp(1j * np.diff(heading))))
        assert np.linalg.norm(steps[1:], axis=1).min() / max(turn.max(), 1e-12) > 0.009


@pytest.mark.parametrize("pattern", PATTERNS)
def test_a_seed_reproduces_its_path_and_another_seed_does_not(pattern):
    """Skills are data: a seed must give back the very same path."""
    a = sample_path(pattern, np.random.default_rng(7), BOUNDS, 0.2)
    assert np.array_equal(a.uv, sample_path(pattern, np.random.default_rng(7), BOUNDS, 0.2).uv)
    assert not np.allclose(a.uv, sample_path(pattern, np.random.default_rng(8), BOUNDS, 0.2).uv)


def test_a_path_too_long_for_the_patch_is_refused():
    """A 1 m straight stroke does not fit a 0.35 m patch: say so rather than leave it."""
    with pytest.raises(ValueError, match="does not fit"):
        sample_path("line", np.random.default_rng(0), BOUNDS, 1.0)


@pytest.mark.parametrize("surface", SURFACES)
@pytest.mark.parametrize("pattern", PATTERNS)
def test_planned_skill_geometry_and_timing(surface, pattern):
    """The pad starts 3 mm above the first wipe point along the normal, at rest; the wipe runs
    on the fitted surface with the tool axis along the inward normal, inside the pad margin,
    no faster than the asked speed; the skill ends at rest; samples are 0.01 s apart."""
    model = scanned_surface(surface)
    skill = plan_skill(model, pattern, seed=11, speed_m_s=0.08, duration_s=4.0, surface_name=surface)
    assert np.allclose(np.diff(skill.time_s), 0.01) and skill.contact_start_s == APPROACH_S
    k0 = int(round(APPROACH_S / 0.01))
    uvw = model.to_uvw(skill.position_m[k0:])
    assert np.all(model.contains(uvw[:, 0], uvw[:, 1], MARGIN_M - 1e-9))
    assert np.allclose(model.point(uvw[:, 0], uvw[:, 1]), skill.position_m[k0:], atol=1e-9)
    tool_z = np.array([quat_to_mat(q)[:, 2] for q in skill.quat[k0:]])
    assert np.allclose(tool_z, -model.normal(uvw[:, 0], uvw[:, 1]), atol=1e-9)
    lift = skill.position_m[0] - skill.position_m[k0]
    assert lift == pytest.approx(APPROACH_HEIGHT_M * model.normal(uvw[0, 0], uvw[0, 1]), abs=1e-9)
    speed = np.linalg.norm(skill.twist[:, :3], axis=1)
    assert speed.max() < 0.08 * 1.05 and speed[[0, -1]].tolist() == [0.0, 0.0]
    assert np.all(skill.twist[[0, -1]] == 0.0)
    assert skill.meta["surface"] == surface and skill.meta["pattern"] == pattern and skill.meta["seed"] == 11


def test_twist_is_the_derivative_of_the_poses():
    """Integrating the planned twist over one step reproduces the next pose (curved surface:
    the tool tilts as it goes)."""
    skill = plan_on_surface("curved", "random", seed=2, duration_s=4.0)
    dt = skill.dt_s
    mid = slice(1, -1)
    central = (skill.position_m[2:] - skill.position_m[:-2]) / (2 * dt)
    assert np.allclose(skill.twist[mid, :3], central, atol=1e-12)
    rot_next = np.array([quat_to_mat(q) for q in skill.quat[2:]])
    rot_prev = np.array([quat_to_mat(q) for q in skill.quat[:-2]])
    omega = skill.twist[mid, 3:]
    assert np.abs(omega).max() > 0.01  # the tool does turn
    # R_next ~ (I + [w]x 2dt) R_prev to first order.
    skew = np.zeros((len(omega), 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -omega[:, 2], omega[:, 1], -omega[:, 0]
    skew -= skew.transpose(0, 2, 1)
    predicted = rot_prev + 2 * dt * skew @ rot_prev
    assert np.abs(predicted - rot_next).max() < 1e-4


def test_line_across_centre_runs_left_to_right_through_the_patch_centre():
    """The rollout's default wipe: 0.2 m along world +y through the patch centre (x = 0.52 m)."""
    skill = line_across_centre("inclined", length_m=0.2)
    wipe = skill.position_m[skill.time_s >= skill.contact_start_s]
    assert wipe[-1, 1] - wipe[0, 1] == pytest.approx(0.2 * np.cos(np.deg2rad(15)), abs=0.005)
    assert np.allclose(wipe[:, 0], 0.52, atol=0.002) and abs(wipe[:, 1].mean()) < 0.01


def test_planning_on_a_noisy_scan_stays_within_a_few_mm_of_a_clean_one():
    """A 1 mm-noise scan moves the planned pad path by under 2 mm and its tool axis by under 2 degrees."""
    for surface in ("inclined", "curved"):
        clean = plan_skill(scanned_surface(surface), "zigzag", seed=5)
        noisy = plan_skill(scanned_surface(surface, 0.001, 9), "zigzag", seed=5)
        assert np.linalg.norm(clean.position_m - noisy.position_m, axis=1).max() < 0.002
        cos = np.sum(clean.quat * noisy.quat, axis=1)
        assert np.degrees(2 * np.arccos(np.clip(np.abs(cos), 0, 1))).max() < 2.0


@pytest.fixture(scope="module")
def envs():
    """One environment per surface, built on first use (the curved one is the slowest)."""
    cache = {}

    def get(surface):
        if surface not in cache:
            cache[surface] = WipingEnv(surface=surface, friction=0.4)
        return cache[surface]

    return get


@pytest.mark.parametrize("surface", SURFACES)
@pytest.mark.parametrize("pattern", PATTERNS)
def test_each_pattern_keeps_the_pad_in_contact_at_the_desired_force(envs, surface, pattern):
    """Executed under UFIC at f_d = 5 N and mu = 0.4, the pad touches the surface in >= 95 %
    of the contact phase and presses with 5 +- 1 N on average."""
    skill = plan_on_surface(surface, pattern, seed=0, force_n=5.0, duration_s=4.0)
    summary = summarize(execute_skill(envs(surface), skill))
    assert not summary["unstable"]
    assert summary["contact_ratio"] >= 0.95, summary
    assert summary["mean_normal_force"] == pytest.approx(5.0, abs=1.0), summary
