"""The expert estimate integrates mu |f_d| |v_d| exactly on a skill with a known answer."""

import numpy as np
import pytest

from tmskills.expert import expert_energy_j, expert_power_w
from tmskills.skill import Skill


def test_constant_speed_line_gives_mu_f_times_length():
    """0.2 m at 0.05 m/s pressed with 5 N at mu = 0.4: E = 0.4 * 5 N * 0.2 m = 0.4 J."""
    dt, v = 0.01, 0.05
    t = np.arange(0, 4.0 + dt / 2, dt)
    twist = np.zeros((len(t), 6))
    twist[:, 1] = v
    pos = np.stack([np.full_like(t, 0.5), v * t, np.full_like(t, 0.3)], axis=1)
    quat = np.tile([0.0, 1.0, 0.0, 0.0], (len(t), 1))
    skill = Skill(t, pos, quat, twist, force_n=5.0)
    assert expert_energy_j(skill, 0.4) == pytest.approx(0.4 * 5.0 * v * 4.0, rel=1e-12)
    assert expert_power_w(skill, 0.4)[0] == 0.0
    assert expert_power_w(skill, 0.4)[1] == pytest.approx(0.4 * 5.0 * v)


def test_rotation_and_sideways_force_do_not_count():
    """Only the linear speed and |f_d| enter: turning in place costs the expert nothing."""
    t = np.arange(0, 1.0, 0.01)
    twist = np.zeros((len(t), 6))
    twist[:, 5] = 1.0
    skill = Skill(t, np.zeros((len(t), 3)), np.tile([1.0, 0, 0, 0], (len(t), 1)), twist, force_n=5.0)
    assert expert_energy_j(skill, 0.5) == 0.0
