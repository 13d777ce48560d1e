"""The expert's energy estimate of a skill: ``E_est = integral of mu |f_d| |xdot_d| dt``.

The paper's baseline (its expert estimate): the work of Coulomb friction along the
planned path, the only energy an ideal wiping robot would spend. It can only give a
total (and a per-step profile with the same form), never the robot's real demand:
joint friction, damping and reorientation are invisible to it.
"""

from __future__ import annotations

import numpy as np

from tmskills.schema import energy_from_power
from tmskills.skill import Skill


def expert_power_w(skill: Skill, friction: float) -> np.ndarray:
    """mu |f_d| |v_d| per skill row (W), the label's layout (:mod:`tmskills.schema`): row 0 is 0."""
    speed = np.linalg.norm(skill.twist[:, :3], axis=1)
    power = friction * abs(skill.force_n) * speed
    power[0] = 0.0
    return power


def expert_energy_j(skill: Skill, friction: float) -> float:
    """The expert's total (J): its power integrated as the label is."""
    return float(energy_from_power(expert_power_w(skill, friction), skill.time_s)[-1])
