"""A skill checks itself, whatever its source (tmskills/skill.py): the CSV rules in one place.

A skill built in Python and handed to the environment must be refused exactly as the same
skill in a CSV file would be, before the robot moves.
"""

from dataclasses import replace

import numpy as np
import pytest

from tmskills.envs.wiping import WipingEnv
from tmskills.skill import SkillError
from tmskills.skills.planner import line_across_centre


@pytest.fixture(scope="module")
def skill():
    return line_across_centre("planar", length_m=0.1)


def _with(skill, **arrays):
    """A copy of ``skill`` with some arrays replaced (copied, so the fixture stays intact)."""
    fields = {name: getattr(skill, name).copy() for name in ("time_s", "position_m", "quat", "twist")}
    fields.update(arrays)
    return replace(skill, **fields)


def test_impossible_values_are_refused_on_construction(skill):
    twist = skill.twist.copy()
    twist[3, 0] = np.nan
    with pytest.raises(SkillError, match="NaN") as info:
        _with(skill, twist=twist)
    assert info.value.row == 3
    for force in (1e6, -1.0, np.nan):
        with pytest.raises(SkillError, match="f_d"):
            replace(skill, force_n=force)
    with pytest.raises(SkillError, match="not a unit quaternion"):
        _with(skill, quat=skill.quat * 1.1)
    with pytest.raises(SkillError, match="does not increase"):
        _with(skill, time_s=np.zeros(len(skill)))


def test_a_twist_beyond_the_panda_is_refused_by_the_environment_not_executed(skill):
    """A Python skill with twist 1e6 (it would draw ~11,000 J in its first step) is refused."""
    env = WipingEnv("planar")
    twist = skill.twist.copy()
    twist[10, 1] = 1e6
    fast = _with(skill, twist=twist)
    with pytest.raises(SkillError, match="linear twist .* beyond the Panda's Cartesian limit"):
        env.reset(options={"skill": fast})
    with pytest.raises(SkillError, match="time step"):
        env.reset(options={"skill": _with(skill, time_s=skill.time_s * 2)})


def test_a_failed_reset_leaves_the_environment_as_it_was(skill):
    """A bad option after a good skill must not install the skill half-way."""
    env = WipingEnv("planar")
    env.reset(options={"skill": skill})
    before = env.skill
    far = _with(skill, position_m=skill.position_m + [0.0, 0.0, 0.3])
    with pytest.raises(ValueError):
        env.reset(options={"skill": far, "tank_energy_j": -1.0})
    with pytest.raises(ValueError, match="out of reach|reach"):
        env.reset(options={"skill": _with(skill, position_m=skill.position_m + [0.3, 0.0, 0.0])})
    assert env.skill is before
