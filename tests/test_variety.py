"""Variety in simulation: procedural surfaces (tmskills.cell.procedural), dynamics drawn per skill
(tmskills.cell.variety), and collections that record each skill's draws (tmskills.data)."""

import dataclasses
import json
import pickle
from pathlib import Path

import mujoco
import numpy as np
import pytest

from tmskills.cell import procedural, variety
from tmskills.cell.scene import build_cell
from tmskills.cell.surfaces import Surface, get_surface
from tmskills.cli import main
from tmskills.data import COLUMNS, collect, load_dataset
from tmskills.data.collect import run_job
from tmskills.data.config import CollectConfig, ProceduralPlan, SurfacePlan, jobs_for, load_config, procedural_surfaces
from tmskills.data.record import draws_table
from tmskills.envs.wiping import WipingEnv
from tmskills.errors import UserError
from tmskills.execute import execute_skill, summarize
from tmskills.skills.planner import line_across_centre, plan_skill
from tmskills.skills.surface_model import scanned_surface

ROOT = Path(__file__).resolve().parents[1]
VARIED = ROOT / "configs" / "collect_varied.toml"


# --------------------------------------------------------------------------- surfaces
@pytest.mark.parametrize("family", procedural.FAMILIES)
def test_a_procedural_surface_is_its_name_and_smooth_within_the_stated_bounds(family):
    """Same name, same heights (the name is the whole description); slope and curvature checked
    on a grid twice as fine as the one that bounded them; tilt within its range."""
    for seed in range(4):
        name = procedural.surface_name(family, seed)
        a, b = procedural.procedural_surface(family, seed), get_surface(name)
        assert a.name == b.name == name
        za = a.height_grid()[2]
        assert np.array_equal(za, b.height_grid()[2])
        relief, slope, curvature = procedural.slope_and_curvature(a.height, grid_m=0.0025)
        assert slope <= procedural.MAX_SLOPE * 1.02 and curvature <= procedural.MAX_CURVATURE_1_M * 1.05
        assert 0.002 < relief < 0.08  # real relief, and no cliff
        params = procedural.describe(a)
        lo, hi = procedural.RANGES["tilt_deg"]
        assert lo <= np.degrees(a.tilt_rad) <= hi
        assert params["tilt_deg"] == pytest.approx(np.degrees(a.tilt_rad), rel=1e-5)
        assert 0 < params["scale"] <= 1
    # Plain numbers: a worker, a Ray task or an unpickled environment gets the same surface.
    assert np.array_equal(pickle.loads(pickle.dumps(a)).height_grid()[2], za)
    other = procedural.procedural_surface(family, 4).height_grid()[2]
    assert not np.allclose(other - other.mean(), za - za.mean(), atol=1e-4)


def test_the_tilt_axis_turns_the_tilt_and_leaves_the_old_surfaces_alone():
    old = Surface("x", tilt_rad=0.2)
    c, s = np.cos(0.2), np.sin(0.2)
    assert np.array_equal(old.rotation, np.array([[1, 0, 0], [0, c, -s], [0, s, c]]))
    turned = Surface("y", tilt_rad=0.2, tilt_axis_rad=np.pi / 2)  # about world y
    r = turned.rotation
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(r @ [0, 1, 0], [0, 1, 0], atol=1e-12)  # the axis stays
    np.testing.assert_allclose(r[:, 2], [np.sin(0.2), 0, np.cos(0.2)], atol=1e-12)


def test_an_unknown_surface_name_is_one_clear_error():
    for name in ("moon", "waves-12", "dunes-0001"):
        with pytest.raises(UserError, match="unknown surface.*FAMILY-SEED"):
            get_surface(name)


def test_the_scan_of_a_procedural_surface_matches_its_geometry():
    """The planner's fitted model of the (noise-free) scan lies on the true surface within 0.3 mm
    inside the patch's margins, and its normals within 2 degrees."""
    surface = get_surface("bumps-0002")
    model = scanned_surface(surface.name)
    (u0, u1), (v0, v1) = model.extent_uv
    u, v = np.meshgrid(np.linspace(u0 + 0.04, u1 - 0.04, 9), np.linspace(v0 + 0.04, v1 - 0.04, 9))
    points = model.point(u.ravel(), v.ravel())
    local = surface.world_to_local(points)
    err = local[:, 2] - surface.height(local[:, 0], local[:, 1])
    assert np.abs(err).max() < 3e-4
    h = 1e-4
    x, y = local[:, 0], local[:, 1]
    gx = (surface.height(x + h, y) - surface.height(x - h, y)) / (2 * h)
    gy = (surface.height(x, y + h) - surface.height(x, y - h)) / (2 * h)
    true_n = np.stack([-gx, -gy, np.ones_like(gx)], 1) @ surface.rotation.T
    true_n /= np.linalg.norm(true_n, axis=1, keepdims=True)
    cos = np.sum(model.normal(u.ravel(), v.ravel()) * true_n, axis=1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 2.0


def test_a_skill_planned_on_a_procedural_surface_runs_in_contact_on_a_drawn_plant():
    """Planned on the scan, executed on a tilted wavy surface with drawn dynamics: in contact
    through the wipe at about f_d, no fault, and the tank pays for it."""
    name = "waves-0002"
    env = WipingEnv(name, 0.4)
    nominal = variety.nominal_of(env.model)
    plant = variety.draw_dynamics(np.random.default_rng(11))
    plant.apply(env.model, nominal)
    env.ft_noise_n = plant.ft_noise_n
    skill = plan_skill(scanned_surface(name, 0.0005, 0), "zigzag", 3, 5.0, 0.05, 2.0, surface_name=name)
    trace = execute_skill(env, skill, tank_energy_j=200.0, seed=3)
    summary = summarize(trace)
    assert not trace.unstable and summary["contact_ratio"] > 0.95
    wipe = trace.contact[: trace.steps].astype(bool)
    assert abs(np.median(trace.normal_force_n[: trace.steps][wipe]) - 5.0) < 0.5
    assert summary["energy_drawn_total"] > 0


# --------------------------------------------------------------------------- dynamics
def test_a_draw_lies_in_its_ranges_and_is_written_into_the_model_from_nominal():
    cell = build_cell("planar", 0.4)
    model = cell.model
    nominal = variety.nominal_of(model)
    draws = [variety.draw_dynamics(np.random.default_rng(s)) for s in range(20)]
    ranges = variety.ranges()
    for d in draws:
        for key, bounds in ranges.items():
            value = getattr(d, key)
            if isinstance(value, tuple):
                assert all(lo <= x <= hi for x, (lo, hi) in zip(value, bounds)), key
            else:
                assert bounds[0] <= value <= bounds[1], key
        assert abs(d.ft_bias_n) <= 0.05 * variety.GRAVITY_M_S2 + 1e-12
    # Each published source lies inside its joint's friction range.
    for j, (lo, hi) in enumerate(variety.COULOMB_RANGE_N_M):
        assert lo < variety.COULOMB_OSI[j] < hi and lo < variety.COULOMB_SIGMOID_HALF_SPAN[j] < hi
    first, second = draws[0], draws[1]
    first.apply(model, nominal)
    after_first = {k: getattr(model, k).copy() for k in ("dof_damping", "body_mass", "dof_invweight0")}
    np.testing.assert_array_equal(model.dof_frictionloss[:7], first.joint_frictionloss_n_m)
    assert model.jnt_stiffness[model.joint("pad_spring").id] == first.pad_stiffness_n_m
    link3 = model.body("link3").id
    assert model.body_mass[link3] == nominal["body_mass"][link3] * first.link_scale[2]
    second.apply(model, nominal)
    first.apply(model, nominal)
    for key, value in after_first.items():  # what ran before does not matter
        np.testing.assert_array_equal(getattr(model, key), value)
    # The tool load the controller compensates stays nominal: the drawn mass is its F/T bias.
    mujoco.mj_setConst(model, mujoco.MjData(model))
    assert model.body_mass[model.body("tool").id] == first.tool_mass_kg


def test_dynamics_draws_are_reproducible_per_skill_and_the_same_at_every_friction():
    config = load_config(VARIED, preset="quick")
    jobs, again = jobs_for(config), jobs_for(load_config(VARIED, preset="quick"))
    assert [j.dynamics for j in jobs] == [j.dynamics for j in again]
    assert all(j.dynamics is not None for j in jobs)
    by_plan = {}
    for j in jobs:
        by_plan.setdefault((j.surface, j.pattern, j.seed), set()).add(j.dynamics)
    assert all(len(plants) == 1 for plants in by_plan.values())
    assert any(len({j.friction for j in jobs if (j.surface, j.pattern, j.seed) == key}) > 1 for key in by_plan)
    # Each plan its own plant; the boxes' height-field twins share their plans' seeds, and so
    # their plants (a paired comparison, as in configs/collect.toml).
    assert len({j.dynamics for j in jobs}) == len({(j.pattern, j.seed) for j in jobs})
    # The draws without dynamics are those of the paper's protocol.
    plain = jobs_for(dataclasses.replace(config, dynamics="none"))
    assert [dataclasses.replace(j, dynamics=None) for j in jobs] == plain


# --------------------------------------------------------------------------- configs
def test_the_paper_preset_hashes_as_the_earlier_default_and_variety_changes_the_hash():
    paper = load_config(ROOT / "configs" / "collect.toml", preset="paper")
    assert paper.data_hash() == "7bdf795be07cc6c1"  # the earlier default dataset's config_hash
    assert "dynamics" not in paper.to_dict() and "procedural" not in paper.to_dict()
    assert not paper.varied and all(j.dynamics is None for j in jobs_for(paper))
    default = load_config(ROOT / "configs" / "collect.toml")
    assert "dynamics" not in default.to_dict() and all(j.dynamics is None for j in jobs_for(default))
    hashes = {paper.data_hash(), default.data_hash(), dataclasses.replace(default, dynamics="published").data_hash()}
    varied = load_config(VARIED)
    quick = load_config(VARIED, preset="quick")
    hashes |= {varied.data_hash(), quick.data_hash()}
    assert len(hashes) == 5 and varied.varied
    # One more procedural surface is another dataset.
    table = dict(varied.procedural)
    table["train"] = dataclasses.replace(table["train"], count=table["train"].count + 1)
    assert dataclasses.replace(varied, procedural=table).data_hash() != varied.data_hash()


def test_a_preset_changes_procedural_tables_and_repeats_and_names_only_what_exists(tmp_path):
    quick, full = load_config(VARIED, preset="quick"), load_config(VARIED)
    assert quick.procedural["train"].count == 2 and full.procedural["train"].count == 50
    assert quick.surfaces["curved"].repeats == 1 and full.surfaces["curved"].repeats == 25
    assert sum(procedural.is_procedural(n) for n in quick.surfaces) == 4
    path = tmp_path / "c.toml"
    path.write_text(
        VARIED.read_text().replace("repeats_per_pattern = { curved = 1 }", "repeats_per_pattern = { door = 1 }")
    )
    with pytest.raises(UserError, match="presets.quick.repeats_per_pattern: no surface 'door'"):
        load_config(path)


def test_procedural_tables_split_whole_surfaces_and_give_each_its_own_seeds():
    plans = procedural_surfaces(
        {"t": ProceduralPlan(("waves", "bumps"), 10, 0, 3, 1, "train_val_test", 500)}, 0, 0.15, 0.15
    )
    assert len(plans) == 20 and list(plans)[:2] == ["waves-0000", "waves-0001"]
    splits = [p.split for p in plans.values()]
    assert splits.count("val") == 3 and splits.count("test") == 3 and splits.count("train") == 14
    offsets = [p.seed_offset for p in plans.values()]
    assert offsets == [500 + 3 * i for i in range(20)]
    held = load_config(ROOT / "configs" / "collect_heldout.toml")
    trained = load_config(VARIED)
    assert not set(held.surfaces) & {n for n in trained.surfaces if procedural.is_procedural(n)}
    assert {j.seed for j in jobs_for(held)}.isdisjoint({j.seed for j in jobs_for(trained)})
    assert {j.split for j in jobs_for(held)} == {"zeroshot"}


def test_the_surface_variety_configs_share_the_default_skills_and_hold_out_the_heldout_surfaces():
    """configs/collect_surfaces.toml is the default dataset at its main friction, and its curved
    panel and boxes are the paper preset's: the same skills, same splits, one plant; the held-out
    twin is configs/collect_heldout.toml on the nominal plant."""
    default = [j for j in jobs_for(load_config(ROOT / "configs" / "collect.toml")) if j.friction == 0.4]
    paper = [j for j in jobs_for(load_config(ROOT / "configs" / "collect.toml", preset="paper")) if j.friction == 0.4]
    surfaces = load_config(ROOT / "configs" / "collect_surfaces.toml")
    mine = jobs_for(surfaces)
    assert mine == default
    assert surfaces.dynamics == "none" and all(j.dynamics is None for j in mine)
    named = [j for j in mine if not procedural.is_procedural(j.surface)]
    assert named == paper
    assert {j.surface for j in mine if procedural.is_procedural(j.surface)} == {
        procedural.surface_name(family, seed) for family in ("waves", "bumps") for seed in range(50)
    }
    held_out, varied_held_out = (
        load_config(ROOT / "configs" / name) for name in ("collect_heldout_surfaces.toml", "collect_heldout.toml")
    )
    held = jobs_for(held_out)
    assert held_out.dynamics == "none" and {j.split for j in held} == {"zeroshot"}
    assert [dataclasses.replace(j, dynamics=None) for j in jobs_for(varied_held_out)] == held
    trained = {j.surface for j in mine if j.split == "train"}
    assert not trained & {j.surface for j in held if procedural.is_procedural(j.surface)}
    assert {j.seed for j in held}.isdisjoint({j.seed for j in mine})


@pytest.mark.parametrize(
    "old, new, words",
    [
        ('families = ["waves", "bumps"]', 'families = ["dunes"]', "procedural.train.families: unknown family 'dunes'"),
        ('dynamics = "published"', 'dynamics = "fitted"', "dynamics must be one of"),
        ("train = { count = 2,", "train = { count = -1,", "procedural.train.count"),
        (
            "train = { count = 2,",
            'train = { count = "2",',
            "presets.quick.procedural.train.count must be a whole number",
        ),
        ("procedural = { train = {", "procedural = { other = {", "presets.quick.procedural: no table 'other'"),
    ],
)
def test_a_bad_variety_setting_is_one_line_and_writes_nothing(tmp_path, capsys, old, new, words):
    text = VARIED.read_text()
    assert old in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new, 1))
    out = tmp_path / "out"
    status = main(["collect", "--config", str(path), "--quick", "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert status == 2 and len(err.splitlines()) == 1 and words in err and "bad.toml" in err
    assert not out.exists()


# --------------------------------------------------------------------------- collection
def _tiny_varied(out) -> CollectConfig:
    return CollectConfig(
        out=str(out),
        workers=1,
        shard_size=1,
        patterns=("line",),
        frictions=(0.4,),
        duration_s=(1.5, 1.5),
        dynamics="published",
        surfaces={"planar": SurfacePlan(1, "train", 700), "ridges-0001": SurfacePlan(1, "train", 800)},
    ).validate()


def test_each_skills_draws_are_recorded_and_survive_resume(tmp_path):
    config = _tiny_varied(tmp_path / "d")
    manifest = collect(config, progress=False)
    assert manifest["skills_kept"] == 2 and manifest["config"]["dynamics"] == "published"
    frame = load_dataset(config.out)
    jobs = {j.skill_id: j for j in jobs_for(config)}
    for skill_id, rows in frame.groupby("skill_id"):
        assert rows["draws"].nunique() == 1
        draws = json.loads(rows["draws"].iloc[0])
        assert draws["dynamics"] == jobs[skill_id].dynamics.to_dict()
        surface = get_surface(jobs[skill_id].surface)
        assert draws["surface"] == procedural.describe(surface)
    assert json.loads(frame[frame.surface == "planar"]["draws"].iloc[0])["surface"] is None
    table = draws_table(frame)
    ridge = next(j for j in jobs.values() if j.surface == "ridges-0001")
    assert table.loc[ridge.skill_id, "surface_family"] == "ridges"
    assert table.loc[ridge.skill_id, "joint_damping_n_m_s_j4"] == pytest.approx(
        ridge.dynamics.joint_damping_n_m_s[3], rel=1e-5
    )
    assert table.loc[ridge.skill_id, "ft_bias_n"] == pytest.approx(ridge.dynamics.ft_bias_n, rel=1e-5)
    with pytest.raises(UserError, match="records no draws"):
        draws_table(frame.drop(columns="draws"))
    # Resume: a shard lost is collected again to the same bytes.
    shards = Path(config.out) / "shards"
    before = {p.name: p.read_bytes() for p in shards.iterdir()}
    (shards / "shard_00001.json").unlink()
    (shards / "shard_00001.parquet").unlink()
    collect(config, resume=True, progress=False)
    assert {p.name: p.read_bytes() for p in shards.iterdir()} == before


def test_a_drawn_plant_never_leaks_into_the_skills_of_the_nominal_one():
    """In one worker, a skill on the nominal plant gives the same rows (no draws column)
    before and after skills on drawn plants of the same surface and friction ran there."""
    plain = CollectConfig(
        out="unused",
        patterns=("line",),
        frictions=(0.4,),
        duration_s=(1.5, 1.5),
        surfaces={"planar": SurfacePlan(1, "train", 900)},
    ).validate()
    drawn = dataclasses.replace(plain, dynamics="published").validate()
    (job,) = jobs_for(plain)
    before, _, _ = run_job(job, plain)
    (varied_job,) = jobs_for(drawn)
    varied_rows, _, _ = run_job(varied_job, drawn)
    after, _, _ = run_job(job, plain)
    assert list(before.columns) == list(COLUMNS)
    assert before.equals(after)
    assert not np.array_equal(varied_rows["power_w"], before["power_w"])  # the draw did change the plant


def test_the_drawn_tool_mass_is_the_force_bias_the_controller_does_not_see():
    """The controller compensates the nominal tool load: on a tool 50 g heavier (lighter) the pad
    presses ft_bias_n = 0.49 N harder (softer) than the F/T reading the force loop holds at f_d."""
    env = WipingEnv("planar", 0.4, record_ticks=True)
    nominal = variety.nominal_of(env.model)
    base = variety.draw_dynamics(np.random.default_rng(0))
    skill = line_across_centre("planar", 5.0, 0.05, 0.1)
    for mass in variety.TOOL_MASS_RANGE_KG:
        plant = dataclasses.replace(base, tool_mass_kg=mass, ft_noise_n=0.0)
        plant.apply(env.model, nominal)
        ticks = execute_skill(env, skill, tank_energy_j=200.0).ticks
        steady = slice(int(np.flatnonzero(ticks.touch_n > 1.0)[0]) + 800, None)
        read, true = ticks.force_n[steady].mean(), ticks.touch_n[steady].mean()
        assert abs(read - 5.0) < 0.05
        assert abs((true - read) - plant.ft_bias_n) < 0.03 and abs(plant.ft_bias_n) > 0.48


def test_the_drawn_ft_noise_reaches_the_force_loop_of_a_collected_skill():
    """A collection's environment steps without tick records (the compiled step): the noise set
    per skill changes what the force loop does, and the same seed repeats it exactly."""
    env = WipingEnv("planar", 0.4)
    skill = line_across_centre("planar", 5.0, 0.05, 0.1)
    labels = []
    for noise in (0.0, 0.2, 0.2, 0.0):
        env.ft_noise_n = noise
        labels.append(execute_skill(env, skill, tank_energy_j=200.0, seed=1).power_w)
    assert np.array_equal(labels[0], labels[3]) and np.array_equal(labels[1], labels[2])
    assert not np.array_equal(labels[0], labels[1])
