"""The felt pad (tmskills.cell.tool): it stays in contact while it slides."""

import numpy as np
import pytest

from tmskills.envs.wiping import WipingEnv
from tmskills.execute import execute_skill
from tmskills.skills.planner import line_across_centre, plan_on_surface

TOUCH_N = 1.0


def sliding_ticks(surface: str, friction: float, skill):
    env = WipingEnv(surface, friction, record_ticks=True)
    ticks = execute_skill(env, skill, tank_energy_j=200.0).ticks
    first = int(np.flatnonzero(ticks.touch_n >= TOUCH_N)[0]) + 500  # 0.5 s after the first touch
    return ticks.touch_n[first:], ticks.force_n[first:]


@pytest.mark.parametrize("surface", ["planar", "curved"])
def test_the_sliding_pad_never_loses_contact_for_a_tick(surface):
    """Friction on the cone pushes a sliding soft contact out of the surface; with MuJoCo's
    default impedance the pad's contacts rose from 0.6 mm deep to zero in a sawtooth and it read
    0 N for single ticks (up to 114 per 4 s at mu 0.5, the faster the more). The felt's
    impedance keeps them >= 0.26 mm deep: not one tick below 1 N at the worst case measured,
    mu 0.5 and 8 cm/s."""
    skill = (
        line_across_centre("planar", 5.0, 0.08, 0.16)
        if surface == "planar"
        else plan_on_surface("curved", "line", 1, 5.0, 0.08, 2.0)
    )
    touch, _ = sliding_ticks(surface, 0.5, skill)
    assert len(touch) > 1000 and touch.min() >= TOUCH_N


def test_the_force_the_controller_reads_on_the_box_is_steady():
    """At f_d = 5 N, 5 cm/s and mu 0.4 the F/T normal force varies by less than 0.2 N (std)."""
    _, force = sliding_ticks("planar", 0.4, line_across_centre("planar", 5.0, 0.05, 0.15))
    assert abs(force.mean() - 5.0) < 0.1 and force.std() < 0.2
