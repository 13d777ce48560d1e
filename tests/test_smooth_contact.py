"""The pad on a height field (tmskills.cell.smooth_contact): the label is physics, not the grid."""

import multiprocessing
import pickle
from dataclasses import replace

import mujoco
import numpy as np
import pytest

from tmskills import mujoco_c
from tmskills.cell import smooth_contact
from tmskills.cell.surfaces import Surface, flat, get_surface, register_surface
from tmskills.envs.wiping import WipingEnv
from tmskills.execute import execute_skill
from tmskills.skills.planner import line_across_centre, plan_on_surface


def energy_j(surface, skill, friction=0.4) -> float:
    return float(execute_skill(WipingEnv(surface, friction), skill).energy_drawn_j.sum())


def test_a_flat_height_field_of_any_grid_costs_what_the_box_costs():
    """A plane is a plane: on a flat height field the same plan costs what it costs on the box
    (prism by prism, the pad met the prisms' side walls and paid 6-28 % more, more the finer
    the grid), and every contact's normal is the plane's."""
    skill = line_across_centre("planar", 5.0, 0.05, 0.1)
    box = energy_j("planar", skill)
    for grid in (0.00625, 0.05):
        surface = register_surface(Surface(f"test_flat_{grid * 1000:g}mm", height=flat, grid_m=grid))
        assert energy_j(surface, skill) == pytest.approx(box, rel=0.005)
    env = WipingEnv("planar_hfield", 0.4)
    env.reset(options={"skill": skill, "tank_energy_j": 200.0})
    normals = []
    for _ in range(120):
        env.step(np.zeros(env.action_space.shape))
        normals += [abs(env.data.contact[i].frame[2]) for i in range(env.data.ncon)]
    assert normals and min(normals) > 0.999


def test_the_curved_panels_label_converges_as_its_grid_is_refined():
    """The door panel at 12.5 mm and at 6.25 mm is one surface: the same plan costs the same
    (prism by prism the finer grid cost 18 +- 16 % more)."""
    skill = plan_on_surface("curved", "line", 1, 5.0, 0.05, 1.5)
    fine = register_surface(replace(get_surface("curved"), name="test_curved_fine", grid_m=0.00625))
    assert energy_j(fine, skill) == pytest.approx(energy_j("curved", skill), rel=0.005)


def test_a_height_field_that_does_not_opt_in_keeps_mujocos_own_contact():
    """Only marked height fields change: an unmarked one gets exactly the contacts MuJoCo's own
    function computes (here with it put back into the table for the comparison)."""
    smooth_contact.install()
    spec = mujoco.MjSpec()
    field = spec.add_hfield(name="bumps", size=(0.1, 0.1, 0.02, 0.01), nrow=9, ncol=9)
    field.userdata = list(np.random.default_rng(0).uniform(0.0, 1.0, 81))
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="bumps")
    body = spec.worldbody.add_body(pos=(0.01, -0.02, 0.012))
    body.add_freejoint()
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=(0.02, 0.005, 0.0))
    model = spec.compile()

    def contacts():
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        return [(c.dist, *c.pos, *c.frame) for c in data.contact]

    ours = contacts()
    table = mujoco_c.collision_table()
    slot, installed = smooth_contact._SLOT, table[smooth_contact._SLOT]
    table[slot] = smooth_contact._installed["fallback"]
    try:
        theirs = contacts()
    finally:
        table[slot] = installed
    assert ours and ours == theirs


def _rollout(surface: str) -> np.ndarray:
    skill = plan_on_surface(surface, "line", 1, 5.0, 0.05, 1.0)
    trace = execute_skill(WipingEnv(surface, 0.4), skill)
    return np.concatenate([trace.pos.ravel(), trace.energy_drawn_j, trace.normal_force_n])


def _rollout_of_unpickled(surface: str) -> np.ndarray:
    env = pickle.loads(pickle.dumps(WipingEnv(surface, 0.4)))
    skill = plan_on_surface(surface, "line", 1, 5.0, 0.05, 1.0)
    trace = execute_skill(env, skill)
    return np.concatenate([trace.pos.ravel(), trace.energy_drawn_j, trace.normal_force_n])


def test_every_process_that_builds_a_cell_gets_the_smooth_contact():
    """Fork pools (collect), fresh interpreters (Ray workers, spawn) and unpickled environments
    (vector envs) all collide the curved panel the same way, bit for bit."""
    here = _rollout("curved")
    for method in ("fork", "spawn"):
        with multiprocessing.get_context(method).Pool(1) as pool:
            np.testing.assert_array_equal(pool.apply(_rollout, ("curved",)), here)
    np.testing.assert_array_equal(_rollout_of_unpickled("curved"), here)
