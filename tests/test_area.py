"""Area wiping (tmskills.area): regions and limits, the planner, one continuous run with a
recovery, the retreat's energy rule, keep-out marks and extension."""

import numpy as np
import pytest

from tmskills.area import AreaJob, CoverageGrid, JobLimits, PlanSettings, Region, plan_area
from tmskills.area.lane_map import lane_key
from tmskills.errors import UserError
from tmskills.learn.heatmap import EnergyMap
from tmskills.skills.surface_model import scanned_surface

SPEED = 0.05


def _map(model, per_lane_j=(0.6, 0.5)) -> EnergyMap:
    """A synthetic stroke map: lanes along u cost 6 J/m, along v 5 J/m, everywhere."""
    u = np.linspace(*model.extent_uv[0], 5)
    v = np.linspace(*model.extent_uv[1], 5)
    ones = np.ones((5, 5))
    return EnergyMap(
        "planar",
        u,
        v,
        {lane_key("u", SPEED): per_lane_j[0] * ones, lane_key("v", SPEED): per_lane_j[1] * ones},
        model.origin_m,
        model.axes,
        {"length_m": 0.1, "speeds_m_s": [SPEED]},
    )


def _power(skill):
    return np.full(len(skill), 0.3)  # W: about what a planar wipe at 5 cm/s draws


@pytest.fixture(scope="module")
def planar():
    return scanned_surface("planar")


# ------------------------------------------------------------------ input
@pytest.mark.parametrize(
    "vertices, words",
    [
        ([[0, 0], [0.1, 0]], "at least 3"),
        ([[0, 0], [0.1, np.nan], [0, 0.1]], "finite"),
        ([[0, 0], [0.1, 0.1], [0.1, 0], [0, 0.1]], "crosses itself"),
        ([[0, 0], [0.001, 0], [0, 0.001]], "area"),
    ],
)
def test_bad_regions_are_one_line_errors(vertices, words):
    with pytest.raises(UserError, match=words) as err:
        Region(np.array(vertices, float))
    assert "\n" not in str(err.value)


def test_region_text_outside_the_patch_or_unreadable_is_refused(planar):
    with pytest.raises(UserError, match="outside the scanned patch"):
        Region.parse("1,1;1.1,1;1.1,1.1", planar.extent_uv)
    with pytest.raises(UserError, match="cannot read region"):
        Region.parse("0,0;a,b;1,1", planar.extent_uv)
    with pytest.raises(UserError, match="two numbers"):
        Region.parse("0,0,0;0.1,0;0,0.1", planar.extent_uv)
    r = Region.parse("-0.05,-0.05;0.05,-0.05;0.05,0.05;-0.05,0.05", planar.extent_uv)
    assert r.area_m2 == pytest.approx(0.01)
    assert r.contains(0.0, 0.0) and not r.contains(0.06, 0.0)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"energy_j": -1}, "energy limit must be > 0"),
        ({"time_s": 0}, "time limit must be > 0"),
        ({"energy_j": float("nan")}, "energy limit"),
        ({"time_s": "soon"}, "must be a number"),
    ],
)
def test_bad_limits_are_one_line_errors(kwargs, words):
    with pytest.raises(UserError, match=words) as err:
        JobLimits(**kwargs)
    assert "\n" not in str(err.value)


# ------------------------------------------------------------------ planner
def test_plan_covers_the_reachable_region_keeps_out_of_marks_and_prices_with_the_map(planar):
    grid = CoverageGrid.over(planar.extent_uv, [Region.whole(planar.extent_uv)])
    assert plan_area(grid, _map(planar), (-0.2, -0.2)).orientation == "v"  # the map's cheaper way
    assert plan_area(grid, _map(planar, (0.5, 0.6)), (-0.2, -0.2)).orientation == "u"
    grid.mark_disc((0.0, 0.02), 0.03, "loss")
    plan = plan_area(grid, _map(planar), (-0.2, -0.2), PlanSettings(join_lanes=False, orientation="v"))
    assert plan.plan_s < 2.0  # the whole 40 x 40 cm patch
    footprint = np.zeros_like(grid.covered)
    for s in plan.strokes:
        assert not grid.in_marks(s.path_uv).any()  # never into the keep-out disc
        assert s.predicted_j == pytest.approx(5.0 * s.length_m, rel=0.02)
        footprint |= grid.footprint_cells(s.path_uv)
    assert (footprint & grid.reachable).sum() >= 0.99 * grid.reachable.sum()


def test_an_energy_limit_leaves_strokes_undone_and_says_so_before_they_run(planar):
    grid = CoverageGrid.over(planar.extent_uv, [Region.whole(planar.extent_uv)])
    full = plan_area(grid, _map(planar), (-0.2, -0.2))
    cut = plan_area(grid, _map(planar), (-0.2, -0.2), energy_left_j=0.5 * full.bound_j)
    assert cut.undone and cut.undone_cm2 > 0 and cut.bound_j <= 0.5 * full.bound_j
    assert len(cut.strokes) + len(cut.undone) == len(full.strokes)


# ------------------------------------------------------------------ running
class _ScriptedHalt(AreaJob):
    """Halts the controller once, ``at_s`` into the run, while a stroke presses."""

    at_s = 3.0

    def _advance(self, pos, quat, twist, force, inject, account):
        if account == "wipe_j" and not getattr(self, "_fired", False) and self._sim_s >= self.at_s:
            self._fired = True
            self.env.controller.halt()
        return super()._advance(pos, quat, twist, force, inject, account)


@pytest.fixture(scope="module")
def halted_job(planar):
    region = Region.rectangle(-0.06, 0.04, -0.06, 0.06)
    job = _ScriptedHalt("planar", planar, _map(planar), _power, region, settings=PlanSettings(speed_m_s=SPEED))
    job.run()
    return job


def test_a_halt_mid_run_is_recovered_and_the_run_completes(halted_job):
    s = halted_job.summary()
    assert s["halts"] == 1 and s["recoveries"] == 1 and s["ended_by"] == "done"
    assert s["hits"] == 0 and s["fault"] is None
    assert s["coverage"]["coverage_of_reachable"] >= 0.95
    assert [e.kind for e in halted_job.events].count("replan") == 1
    assert s["energy"]["used_j"] <= s["energy"]["plan_bound_j"]
    # One continuous run: the pad never jumps between two control periods.
    trail = np.array(halted_job.trail.uv)
    assert np.max(np.linalg.norm(np.diff(trail, axis=0), axis=1)) < 0.005


def test_the_keep_out_region_is_never_reentered(halted_job):
    loss = next(e for e in halted_job.events if e.kind == "loss")
    mark = halted_job.grid.marks[0]
    trail = np.array(halted_job.trail.uv)
    phases = np.array(halted_job.trail.phase)
    after = np.arange(len(trail)) * halted_job.env.control_period_s > loss.time_s + 1.0
    on_surface = np.isin(phases, ("wipe", "approach")) & after
    d = np.linalg.norm(trail[on_surface] - mark.points_uv[0], axis=1)
    assert on_surface.any() and d.min() >= mark.radius_m - 0.003


def test_the_retreat_never_pushes_toward_the_surface(halted_job):
    """Every period of the retreat: the controller's force has no inward-normal component and the
    reference stays outside the pad; it spends no more than its allowance."""
    log = np.array(halted_job.retreat_log)
    height, outward_force, lead = log.T
    assert np.all(outward_force >= 0.0) and np.all(lead > 0.0)
    assert height[-1] >= 0.029
    assert halted_job.energy["retreat_j"] <= 0.3 + 1e-9


def test_extension_replans_only_the_remainder(planar):
    first = Region.rectangle(-0.08, 0.0, -0.06, 0.02)
    job = AreaJob(
        "planar", planar, _map(planar), _power, first, settings=PlanSettings(speed_m_s=SPEED, join_lanes=False)
    )
    job.run(until_s=2.0)  # stopped after its first stroke
    assert job.plan.strokes and job.summary()["ended_by"] is None
    extra = Region.rectangle(0.04, 0.12, -0.06, 0.06)
    plan = job.extend(extra, time_s=300.0)
    assert job.limits.time_s == 300.0 and job.events[-1].detail["reason"] == "extension"
    remaining = job.grid.remaining
    assert plan.strokes
    idle = total = 0
    for s in plan.strokes:  # every stroke wipes what is left; hardly a sample goes over wiped ground only
        assert (job.grid.footprint_cells(s.path_uv) & remaining).any()
        points = s.path_uv[::20]
        idle += sum(not (job.grid.footprint_cells(p) & remaining).any() for p in points)
        total += len(points)
    assert idle <= 0.1 * total
    union = np.zeros_like(remaining)
    for s in plan.strokes:
        union |= job.grid.footprint_cells(s.path_uv)
    assert (union & remaining).sum() >= 0.95 * remaining.sum()
    s = job.run()
    assert s["ended_by"] == "done" and s["coverage"]["coverage_of_reachable"] >= 0.95
    assert (job.grid.covered & extra.contains(job.grid.uu, job.grid.vv)).any()


@pytest.mark.parametrize(
    "flags, words",
    [
        (["--region", "0,0;0.1,0"], "at least 3"),
        (["--energy-j", "-5"], "energy limit must be > 0"),
        (["--spacing", "0.5"], "lane spacing"),
        (["--surface", "moon"], "unknown surface"),
    ],
)
def test_wipe_area_refuses_bad_input_in_one_line(flags, words, tmp_path, capsys):
    from tmskills.cli import main

    code = main(
        [
            "wipe-area",
            "--model",
            str(tmp_path / "no_model"),
            "--out",
            str(tmp_path / "o"),
            "--surface",
            "planar_hole",  # planned on the ordinary surface's scan (a later --surface wins)
            "--plan-on",
            "planar",
            *flags,
        ]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2 and words in err and "\n" not in err


def test_resume_lifts_a_halt_and_keeps_the_tank():
    from tmskills.control import ufic
    from tmskills.envs.wiping import WipingEnv

    env = WipingEnv("planar")
    env.reset(seed=0, options={"tank_energy_j": 1.5})
    c = env.controller
    c.halt()
    assert c.halted and not c.valve_open
    c.resume()
    assert not c.halted and c.valve_open and c.tank_energy_j == 1.5
    assert c.state[ufic.S_TCONTACT] == -1.0 and c.state[ufic.S_WATCH_ARMED] == 0.0
    c.set_tool_axis_stiffness(1000.0)
    assert c.params[ufic.P_K + 2] == 1000.0
    with pytest.raises(ValueError):
        c.set_tool_axis_stiffness(-1.0)


def test_the_dirt_map_planner_cleans_as_much_as_the_zigzag_on_less_energy():
    """WipeDirt's scripted baseline from the area planner: it wipes only the dirty blocks, so
    it pays less than the dirt-blind zigzag for the same cleaning (measured, seeds 0-9: 9.49
    against 12.43 J, 96.0 against 96.3 % cleaned)."""
    import gymnasium as gym

    import tmskills  # noqa: F401  (registers the environments)
    from tmskills.area.dirt_policy import DirtPlanPolicy
    from tmskills.tasks.policies import ZigzagPolicy, run_episode

    env = gym.make("tmskills/WipeDirt-v1")
    plan = run_episode(env, DirtPlanPolicy(), seed=0)["last_info"]
    zigzag = run_episode(env, ZigzagPolicy(), seed=0)["last_info"]
    assert plan["cleaned_fraction"] >= 0.9
    assert plan["cleaned_fraction"] >= zigzag["cleaned_fraction"] - 0.02
    assert plan["energy_total"] < zigzag["energy_total"]


# ------------------------------------------------------------------ what the scan shows
def test_the_scan_shows_the_hole_and_the_pocket_and_nothing_on_ordinary_surfaces():
    """Absent cells are where the surface is not (the hole's 16 x 8 cm, the pocket's 8 x 6 cm,
    to a cell); an ordinary surface's scan shows none and keeps its model as it was."""
    import tmskills.area.surfaces  # noqa: F401  (registers curved_pocket)
    from tmskills.area.job import AreaJob
    from tmskills.cell.surfaces import get_surface

    for name in ("planar", "curved", "inclined", "planar_dropoff"):
        model = scanned_surface(name)
        grid, scan = AreaJob.see(model, [Region.whole(model.extent_uv)])
        assert not scan.absent.any() and scan.model is model and not grid.off_surface.any(), name
    for name, kind, area_cm2 in (("planar_hole", "unseen", 128.0), ("curved_pocket", "below", 48.0)):
        model = scanned_surface(name)
        grid, scan = AreaJob.see(model, [Region.whole(model.extent_uv)])
        surface = get_surface(name)
        local = surface.world_to_local(model.point(grid.uu.ravel(), grid.vv.ravel()))
        there = np.array([surface.covers(x, y) for x, y, _ in local]).reshape(grid.uu.shape)
        if name == "curved_pocket":
            from tmskills.area.surfaces import panel_with_pocket
            from tmskills.cell.surfaces import door_panel

            there = np.isclose(
                panel_with_pocket(local[:, 0], local[:, 1]), door_panel(local[:, 0], local[:, 1])
            ).reshape(grid.uu.shape)
        assert [d["kind"] for d in scan.defects] == [kind]
        assert 0.8 * area_cm2 <= scan.to_dict()["absent_cm2"] <= area_cm2
        from tmskills.area.coverage import CELL_M, dilate, disc_offsets

        assert not (scan.absent & ~dilate(~there, disc_offsets(CELL_M))).any()  # to a cell
        assert not (grid.reachable & ~there).any()  # nothing reachable is missing
        assert len(scan.model.points_uvw) < len(model.points_uvw)


def test_strokes_planned_on_the_scan_of_a_hole_stay_on_the_surface_and_are_executable():
    """The whole planar_hole patch: the plan the command refused before (the fitted surface
    dipped into the hole: 'position jumps at 1.75 m/s') keeps every pad centre 25 mm from the
    hole (the pad's rim 5 mm from its edge) and every stroke passes the executability check."""
    from tmskills.area.job import AreaJob

    model = scanned_surface("planar_hole")
    region = Region.whole(model.extent_uv)
    plan = AreaJob.plan_only(model, _map(model), region, PlanSettings(speed_m_s=SPEED))
    _, scan = AreaJob.see(model, [region])
    job = AreaJob.__new__(AreaJob)
    job.model, job.settings, job.friction = scan.model, PlanSettings(speed_m_s=SPEED), 0.4
    x0, x1, y0, y1 = (-0.08, 0.08, 0.0, 0.08)  # the hole, surface-local (u, v) up to the origin
    for stroke in plan.strokes:
        skill = job._skill(stroke).check_executable()
        u, v = stroke.path_uv.T
        local = model.origin_m[:2] + u[:, None] * model.axes[:2, 0] + v[:, None] * model.axes[:2, 1]
        x, y = local[:, 0] - 0.52, local[:, 1]
        dx = np.maximum(np.maximum(x0 - x, x - x1), 0.0)
        dy = np.maximum(np.maximum(y0 - y, y - y1), 0.0)
        assert np.all(np.hypot(dx, dy) >= 0.025 - 1e-3)
        assert np.ptp(skill.position_m[:, 2]) < 0.01  # a flat patch: no dip
    assert sum(s.length_m for s in plan.strokes) > 2.0


class _RefusedOnce(AreaJob):
    """Its first stroke's skill jumps 5 cm at one sample: the check refuses it."""

    def _skill(self, stroke):
        skill = super()._skill(stroke)
        if not getattr(self, "_spoiled", False):
            self._spoiled = True
            skill.position_m[len(skill) // 2, 2] += 0.05
        return skill


def test_a_refused_stroke_is_planned_around_reported_and_the_job_completes(planar, capsys):
    region = Region.rectangle(-0.06, 0.04, -0.06, 0.06)
    job = _RefusedOnce("planar", planar, _map(planar), _power, region, settings=PlanSettings(speed_m_s=SPEED))
    s = job.run(progress=True)
    assert s["ended_by"] == "done" and s["fault"] is None and s["hits"] == 0
    assert len(s["refusals"]) == 1 and "position jumps" in s["refusals"][0]["reason"]
    assert s["left"]["refused_strokes"] == 1 and any(m["kind"] == "refused" for m in s["marks"])
    assert [e.kind for e in job.events].count("replan") == 1
    c = s["coverage"]
    assert c["wiped_cm2"] <= c["reachable_cm2"] and c["coverage_of_reachable"] >= 0.9
    assert c["coverage_of_reachable"] == pytest.approx(c["wiped_cm2"] / c["reachable_cm2"])
    # The bar ends at what the summary counts: wiped reachable cells of the reachable ones.
    import re

    last = re.findall(r"(\d+)/(\d+) \[", capsys.readouterr().err)[-1]
    cell_cm2 = 0.25
    assert (int(last[0]) * cell_cm2, int(last[1]) * cell_cm2) == (c["wiped_cm2"], c["reachable_cm2"])


def test_a_transit_the_check_refuses_is_run_slower_and_never_refused_silently(planar, monkeypatch):
    """A transit whose turn is too fast at its own pace is tried at half of it; one refused at
    every pace is not run: its stroke is refused and reported, and the job goes on."""
    import tmskills.area.job as job_module

    real = job_module.transit_skill
    paces = []

    def fast_at_first(*args, slow=1.0, **kwargs):
        paces.append(slow)
        skill = real(*args, slow=slow, **kwargs)
        if slow < 2.0 or never_ok:
            skill.position_m[len(skill) // 2] += 0.05  # a jump: 5 m/s for one period
        return skill

    monkeypatch.setattr(job_module, "transit_skill", fast_at_first)
    region = Region.rectangle(-0.08, 0.0, -0.06, 0.02)
    settings = PlanSettings(speed_m_s=SPEED, join_lanes=False)
    never_ok = False
    s = AreaJob("planar", planar, _map(planar), _power, region, settings=settings).run()
    assert s["ended_by"] == "done" and not s["refusals"] and 2.0 in paces and s["strokes_run"] >= 2
    never_ok = True
    s = AreaJob("planar", planar, _map(planar), _power, region, settings=settings).run()
    assert s["refusals"] and all("the transit to it" in r["reason"] for r in s["refusals"])
    assert s["ended_by"] in ("done", "100 strokes refused") and s["strokes_run"] >= 1 and s["hits"] == 0


def test_a_step_the_scan_shows_is_kept_off_and_transits_pass_over_it(monkeypatch):
    """A 6 x 6 cm block 3 cm high on a flat patch: the scan shows it above the surface, the pad
    keeps off it, and a transit across it goes 1 cm over its top (beside it: 2 cm, as always)."""
    from tmskills.area.job import AreaJob
    from tmskills.area.transit import LIFT_M
    from tmskills.cell.surfaces import SURFACES, Surface

    def block(x, y):
        return 0.03 * ((np.abs(x) < 0.03) & (np.abs(y) < 0.03))

    monkeypatch.setitem(SURFACES, "area_test_step", Surface("area_test_step", height=block, grid_m=0.005))
    model = scanned_surface("area_test_step")
    grid, scan = AreaJob.see(model, [Region.whole(model.extent_uv)])
    assert [d["kind"] for d in scan.defects] == ["above"] and 30 <= scan.to_dict()["absent_cm2"] <= 40
    centre = model.to_uvw(np.array([[0.52, 0.0, 0.3]]))[0]  # the patch centre, world (x, y)
    assert not grid.admissible[np.hypot(grid.uu - centre[0], grid.vv - centre[1]) < 0.03 + 0.025].any()
    w = float(np.median(scan.model.points_uvw[:, 2]))
    across = scan.transit_lift_m([centre[0] - 0.1, centre[1], w], [centre[0] + 0.1, centre[1], w], LIFT_M)
    beside = scan.transit_lift_m([centre[0] - 0.1, centre[1] + 0.1, w], [centre[0] + 0.1, centre[1] + 0.1, w], LIFT_M)
    assert across == pytest.approx(0.04, abs=0.002) and beside == LIFT_M


def _turn_about_the_tool_axis(skill, rate_rad_s=2.3, span_s=1.0):
    """The skill turned about its own tool axis at ``rate_rad_s`` for ``span_s`` up to its middle
    and back: within the Cartesian limit (2.5 rad/s), but joint 7 alone does the turn."""
    import mujoco

    from tmskills.skills.planner import angular_velocity

    t = skill.time_s
    mid = t[len(skill) // 2]
    angle = -rate_rad_s * (np.clip(t - (mid - span_s), 0, span_s) - np.clip(t - mid, 0, span_s))
    for k in range(len(skill)):
        out = np.zeros(4)
        mujoco.mju_mulQuat(out, skill.quat[k], np.array([np.cos(angle[k] / 2), 0, 0, np.sin(angle[k] / 2)]))
        skill.quat[k] = out
    skill.twist[:, 3:] = angular_velocity(skill.quat, skill.dt_s)
    return skill


class _JointFastOnce(AreaJob):
    """Its first stroke turns about the tool axis at 2.3 rad/s: Cartesian-executable, too fast for joint 7."""

    def _skill(self, stroke):
        skill = super()._skill(stroke)
        if not getattr(self, "_spoiled", False):
            self._spoiled = True
            _turn_about_the_tool_axis(skill)
        return skill


def test_a_stroke_too_fast_for_a_joint_is_refused_before_it_runs_and_planned_around(planar):
    """The Panda's joint 7 turns at most 2.61 rad/s; the joint check follows the stroke's poses
    with the arm's IK and refuses one that asks for more than 80 % of it (a fault mid-job
    otherwise), naming the joint; the job plans around it and ends done, without a fault."""
    from tmskills.area.joints import JointCheck
    from tmskills.cell.ik import solve_ik
    from tmskills.skill import SkillError

    region = Region.rectangle(-0.06, 0.04, -0.06, 0.06)
    job = _JointFastOnce("planar", planar, _map(planar), _power, region, settings=PlanSettings(speed_m_s=SPEED))
    plain = AreaJob._skill(job, job.plan.strokes[0])
    q0 = solve_ik(job.env.cell, plain.position_m[0], plain.quat[0])[0]
    end = JointCheck(job.env.cell, q0).follow(plain, q0)  # the plain stroke passes, within the limits
    assert np.all(end > -2.9) and np.all(end < 3.8)
    fast = _turn_about_the_tool_axis(plain)
    fast.check_executable()  # the Cartesian check lets it through
    with pytest.raises(SkillError, match="joint 7 would turn at 2.[2-4]. rad/s") as err:
        JointCheck(job.env.cell, q0).follow(fast, q0)
    assert fast.time_s[err.value.row] > fast.time_s[len(fast) // 2] - 1.0
    s = job.run()
    assert s["ended_by"] == "done" and s["fault"] is None and s["hits"] == 0
    assert len(s["refusals"]) == 1 and "joint 7 would turn" in s["refusals"][0]["reason"]
    assert s["coverage"]["coverage_of_reachable"] >= 0.9


def test_a_transit_too_fast_for_a_joint_is_run_slower_or_refused_never_run(planar, monkeypatch):
    """A transit whose poses ask joint 7 for 2.3 rad/s at its own pace (Cartesian-executable) is
    run at half of it; one that asks for it at every pace is not run: its stroke is refused."""
    import tmskills.area.job as job_module

    real = job_module.transit_skill
    paces = []

    def turning(*args, slow=1.0, **kwargs):
        paces.append(slow)
        skill = real(*args, slow=slow, **kwargs)
        if slow < 2.0 or always:
            _turn_about_the_tool_axis(skill, span_s=0.3)
        return skill

    monkeypatch.setattr(job_module, "transit_skill", turning)
    region = Region.rectangle(-0.08, 0.0, -0.06, 0.02)
    settings = PlanSettings(speed_m_s=SPEED, join_lanes=False)
    always = False
    s = AreaJob("planar", planar, _map(planar), _power, region, settings=settings).run()
    assert s["ended_by"] == "done" and not s["refusals"] and 2.0 in paces and s["fault"] is None
    always = True
    s = AreaJob("planar", planar, _map(planar), _power, region, settings=settings).run()
    assert s["refusals"] and all("joint 7 would turn" in r["reason"] for r in s["refusals"])
    assert s["fault"] is None and s["hits"] == 0


def test_an_approach_that_finds_a_sunken_surface_is_not_a_hit(planar):
    """planar_sinking drops 3 cm at 2 s: the watch halts, the job recovers, and the next stroke's
    approach finds the surface 3 cm below the scan. Its first touch, however light, is where the
    stroke found the surface (the approach searches 4 cm), not a hit."""
    region = Region.rectangle(-0.06, 0.04, -0.06, 0.06)
    s = AreaJob("planar_sinking", planar, _map(planar), _power, region, settings=PlanSettings(speed_m_s=SPEED)).run()
    assert s["halts"] == 1 and s["recoveries"] == 1 and s["ended_by"] == "done" and s["fault"] is None
    assert s["hits"] == 0 and s["coverage"]["coverage_of_reachable"] >= 0.9
