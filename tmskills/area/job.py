"""Wipe an area as one continuous run: plan, execute, recover, re-plan, extend.

:class:`AreaJob` owns one :class:`tmskills.envs.wiping.WipingEnv` (reset once, at the first
stroke's start; then only :meth:`WipingEnv.advance`, the simulator's explicit-reference
entry: no reset, no teleport) and runs, in turn:

* a **stroke** (:mod:`tmskills.area.planner`) as a planned skill
  (:func:`tmskills.skills.planner.skill_from_path`), paid by the TCN's
  :class:`tmskills.morph.EnergySchedule` over its predicted power, with its contact watch;
* a **transit** to the next stroke (:mod:`tmskills.area.transit`), tool axis stiff;
* on a halt -- the watch's, or an approach that went ``SEARCH_M`` below the scanned surface
  without touching it (a *miss*) -- a **recovery**: the retreat of :mod:`tmskills.area.retreat`,
  a keep-out disc of ``mark_radius_m`` around where the pad lost the surface, and a re-plan of
  what remains (the latency of every re-plan is kept). Without recovery (``recover=False``, the
  baseline) the first halt ends the job.

Between skills :meth:`tmskills.control.UficController.resume` begins a new contact phase (the
force loop's guarded approach, the watch disarmed); the tank carries over. :meth:`extend` adds
area, time or energy while the job runs; the remainder is re-planned.

**Hits** are counted as in :mod:`tmskills.morph.experiments`: a 1 kHz tick on which the pad
touches the board under a drop-off or hole, or touches anything more than ``HIT_BELOW_M``
below where the current stroke found the surface (the scanned surface, before it touched).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from tmskills.area.coverage import CELL_M, REACH_RADIUS_M, CoverageGrid, dilate, disc_offsets
from tmskills.area.joints import JointCheck
from tmskills.area.limits import JobLimits
from tmskills.area.planner import AreaPlan, PlanSettings, Stroke, plan_area
from tmskills.area.region import Region
from tmskills.area.retreat import Retreat
from tmskills.area.scan_view import CLEARANCE_M, ScanView, read_scan
from tmskills.area.transit import LIFT_M, TRANSIT_STIFFNESS_N_M, transit_bound_j, transit_schedule, transit_skill
from tmskills.cell.ik import solve_ik
from tmskills.envs.wiping import WipingEnv
from tmskills.errors import UserError
from tmskills.learn.heatmap import EnergyMap
from tmskills.morph.schedule import EnergySchedule
from tmskills.skill import Skill, SkillError, tool_axes
from tmskills.skills.patterns import PatternPath
from tmskills.skills.planner import skill_from_path
from tmskills.skills.surface_model import SurfaceModel

SEARCH_M = 0.04  # an approach that goes this far below the scanned surface found nothing
APPROACH_TIMEOUT_S = 2.0  # ... or that has not touched this long after its approach phase ended
MARK_RADIUS_M = 0.03
HIT_BELOW_M = 0.01
WIPING_FORCE_FRACTION = 0.5  # a period counts as wiping when the mean force reaches this x f_d
REFUSED_RADIUS_M = 0.01  # pad centres keep out of this disc around a sample the check refused
MAX_REFUSALS = 100  # a plan that keeps making refused strokes is given up, with a summary


@dataclass
class Event:
    """Something the job did that is not a plain stroke: a halt, a miss, a re-plan, an extension."""

    kind: str
    time_s: float
    uv: tuple[float, float] | None = None
    detail: dict = field(default_factory=dict)


@dataclass
class Trail:
    """The pad-centre path in (u, v), one point per control period, with what it was doing."""

    uv: list = field(default_factory=list)
    phase: list = field(default_factory=list)  # "wipe", "approach", "transit", "retreat"


class AreaJob:
    """One area-wiping job on ``surface`` (executed; ``model`` is the scan it was planned on)."""

    def __init__(
        self,
        surface,
        model: SurfaceModel,
        energy_map: EnergyMap,
        predict_power,
        regions: list[Region] | Region | None = None,
        *,
        limits: JobLimits = JobLimits(),
        settings: PlanSettings = PlanSettings(),
        calibration=None,
        friction: float = 0.4,
        recover: bool = True,
        mark_radius_m: float = MARK_RADIUS_M,
        video_every: int = 0,
        width: int = 320,
        height: int = 240,
    ):
        if calibration is not None:
            settings = PlanSettings(**{**settings.__dict__, "margin": calibration.margin})
        if regions is None:
            regions = [Region.whole(model.extent_uv)]
        regions = [regions] if isinstance(regions, Region) else list(regions)
        for r in regions:
            r.check_inside(model.extent_uv)
        if not isinstance(limits, JobLimits):
            raise UserError(f"limits must be a JobLimits, got {type(limits).__name__}")
        self.grid, self.scan = self.see(model, regions)
        model = self.scan.model
        self.model, self.energy_map, self.predict_power = model, energy_map, predict_power
        self.settings, self.limits, self.calibration = settings, limits, calibration
        self.friction, self.recover, self.mark_radius_m = float(friction), bool(recover), float(mark_radius_m)
        self.env = WipingEnv(
            surface,
            friction,
            record_ticks=True,
            max_episode_s=np.inf,
            render_mode="rgb_array" if video_every else None,
            width=width,
            height=height,
        )
        self.present = self._present_cells()
        self.events: list[Event] = []
        if self.scan.defects:
            self.events.append(Event("scan", 0.0, None, self.scan.to_dict()))
        self.refusals: list[dict] = []
        self.trail = Trail()
        self.frames: list[np.ndarray] = []
        self.video_every = int(video_every)
        self.replan_s: list[float] = []
        self.plan_history: list[tuple[str, list[np.ndarray]]] = []  # (why, stroke paths) per plan
        self.executed: list[Stroke] = []
        self.energy = {
            "wipe_j": 0.0,
            "transit_j": 0.0,
            "retreat_j": 0.0,
            "injected_j": 0.0,
            "schedule_bound_j": 0.0,
            "plan_bound_j": 0.0,
            "map_bound_j": 0.0,
            "map_predicted_j": 0.0,
            "tcn_predicted_j": 0.0,
        }
        self.hits = 0
        self.halts = 0
        self.misses = 0
        self.recoveries = 0
        self.fault: str | None = None
        self.ended_by: str | None = None
        self._started = False
        self._allow_m = 0.0
        self._sim_s = 0.0
        # The first stroke starts where the env is reset: plan from the region's near corner.
        (u0, _), (v0, _) = regions[0].bounds_uv
        self._here_uv = np.array([u0, v0])
        self.plan = self._replan("start")
        self.initial_plan = self.plan.to_dict()

    # ------------------------------------------------------------------ planning
    @staticmethod
    def see(model: SurfaceModel, regions: list[Region]) -> tuple[CoverageGrid, ScanView]:
        """The coverage grid of ``regions`` with what the scan shows absent made its boundary
        (:mod:`tmskills.area.scan_view`), and the scan's reading (its model: the one to plan on)."""
        grid = CoverageGrid.over(model.extent_uv, regions)
        scan = read_scan(model, grid.u_m, grid.v_m)
        if scan.absent.any():
            grid.set_absent(scan.absent, CLEARANCE_M)
        if not grid.reachable.any():
            raise UserError(
                "the region leaves the pad nowhere to press on the surface the scan shows "
                "(it lies in or next to a hole, a pocket or a step, or is narrower than the "
                "pad); give a region on the surface"
            )
        return grid, scan

    @staticmethod
    def plan_only(
        model: SurfaceModel,
        energy_map: EnergyMap,
        region: Region,
        settings: PlanSettings = PlanSettings(),
        limits: JobLimits = JobLimits(),
    ) -> AreaPlan:
        """The plan a job would start with, without a simulator (for a look, or a benchmark)."""
        grid, _ = AreaJob.see(model, [region.check_inside(model.extent_uv)])
        (u0, _), (v0, _) = region.bounds_uv
        return plan_area(grid, energy_map, (u0, v0), settings, energy_left_j=limits.energy_j, time_left_s=limits.time_s)

    def _replan(self, reason: str) -> AreaPlan:
        energy_left = self.limits.energy_j - self.energy_used_j
        time_left = self.limits.time_s - self._sim_s
        plan = plan_area(
            self.grid, self.energy_map, self._here_uv, self.settings, energy_left_j=energy_left, time_left_s=time_left
        )
        for stroke in plan.given_up:  # the band is left alone from now on, and shown as such
            self.grid.mark_path(stroke.path_uv[::10], self.settings.spacing_m / 2, "given up")
        if plan.left_cells is not None and self.grid.marks:  # leftovers among losses
            self.grid.give_up_near_marks(plan.left_cells, self.settings.suspect_m + REACH_RADIUS_M)
        if reason != "start":
            self.replan_s.append(plan.plan_s)
        self.events.append(
            Event("plan" if reason == "start" else "replan", self._sim_s, None, {"reason": reason, **plan.to_dict()})
        )
        self.plan = plan
        self.plan_history.append((reason, [st.path_uv for st in plan.strokes]))
        if getattr(self, "_bar", None) is not None:
            self._show_progress()
        return plan

    def extend(
        self, region: Region | None = None, *, energy_j: float | None = None, time_s: float | None = None
    ) -> AreaPlan:
        """More area, a new energy or time limit: re-plan what remains (what was wiped stays)."""
        if region is not None:
            self.grid.add_region(region.check_inside(self.model.extent_uv))
        self.limits = JobLimits(
            self.limits.energy_j if energy_j is None else energy_j, self.limits.time_s if time_s is None else time_s
        )
        plan = self._replan("extension")
        if plan.strokes and self.ended_by == "done":
            self.ended_by = None  # a finished job takes up the new work
        return plan

    @staticmethod
    def energy_predicted(power_w: np.ndarray, skill: Skill) -> float:
        """What the schedule plans to pay for, before its margin: the sum of max(e_k, 0) (J)."""
        return float(np.sum(np.maximum(power_w[1:], 0.0)) * skill.dt_s)

    @property
    def energy_used_j(self) -> float:
        e = self.energy
        return e["wipe_j"] + e["transit_j"] + e["retreat_j"]

    # ------------------------------------------------------------------ running
    def run(self, *, until_s: float | None = None, progress: bool = False) -> dict:
        """Run strokes until the plan is done (or, checked between strokes, the robot time
        reaches ``until_s``; or a halt ends a job without recovery); returns :meth:`summary`.
        Call again to go on (after :meth:`extend`, say)."""
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(
                total=int(self.grid.reachable.sum()),
                unit="cell",
                desc="wipe-area",
                initial=self.grid.wiped_reachable_cells(),
            )
        self._bar = bar
        wall = time.perf_counter()
        try:
            while self.plan.strokes and self.ended_by is None:
                if until_s is not None and self._sim_s >= until_s:
                    break
                stroke = self.plan.strokes.pop(0)
                self._run_stroke(stroke)
            if not self.plan.strokes and self.ended_by is None and self._started:
                self._finish()
        finally:
            if bar is not None:
                self._show_progress()
                bar.close()
            self._bar = None
        self._wall_s = getattr(self, "_wall_s", 0.0) + time.perf_counter() - wall
        return self.summary()

    def _skill(self, stroke: Stroke) -> Skill:
        path = PatternPath("line" if stroke.lanes == 1 else "zigzag", stroke.path_uv, stroke.length_m, {})
        return skill_from_path(
            self.model,
            path,
            self.settings.force_n,
            stroke.speed_m_s,
            meta={"surface": "area", "friction": self.friction},
        )

    def _joint_check(self) -> JointCheck:
        return JointCheck(self.env.cell, self.env.controller.q_posture)

    def _run_stroke(self, stroke: Stroke) -> None:
        try:
            skill = self._skill(stroke).check_executable(self.env.control_period_s)
            if self._started:
                self._joint_check().follow(skill, self._joints())
            else:  # the reset's start joints (the env's IK from home) are the posture
                q0 = solve_ik(self.env.cell, skill.position_m[0], skill.quat[0])[0]
                JointCheck(self.env.cell, q0).follow(skill, q0)
        except SkillError as err:
            self._refuse(stroke, err)
            return
        power = np.asarray(self.predict_power(skill), float)
        # settings.margin is the calibration's where the job has one (see __init__).
        schedule = EnergySchedule.from_power(power, skill.dt_s, margin=self.settings.margin)
        if not self._started:
            self.env.reset(seed=0, options={"skill": skill, "tank_energy_j": schedule.tank_initial_j})
            self._started = True
        else:
            refused = self._transit_to(skill)
            if refused is not None:
                self._refuse(stroke, refused, row=0)
                return
            if self.ended_by is not None:
                return
        predicted_j = self.energy_predicted(power, skill)
        factor = 1 + max(self.settings.margin, 0.0)
        self.energy["tcn_predicted_j"] += predicted_j
        self.energy["map_predicted_j"] += stroke.predicted_j
        # The calibrated bound of the chosen skill: (1 + margin) x the TCN's prediction.
        self.energy["plan_bound_j"] += factor * predicted_j
        self.energy["map_bound_j"] += factor * stroke.predicted_j
        self.energy["schedule_bound_j"] += float(sum(schedule.bound_j(k) for k in range(1, len(skill))))
        self.executed.append(stroke)
        c = self.env.controller
        c.resume()
        c.set_tool_axis_stiffness(self.env.controller.gains.stiffness_trans[2])
        c.set_watch(schedule.contact_watch)
        lost = self._drive(skill, schedule, "wipe")
        if lost is not None:
            self._recover(*lost)

    def _refuse(self, stroke: Stroke, err: SkillError, row: int | None = None) -> None:
        """A stroke the executability check refuses is not run: the pad keeps out of a small
        disc around the refused sample (or, without one, the stroke's band), the rest is
        re-planned around it (so the stroke is split where it can be), and the report says so.
        After ``MAX_REFUSALS`` the job ends, with its summary."""
        path = stroke.path_uv
        at = None
        row = err.row if row is None else row
        if row is not None:
            skill = self._skill(stroke)
            row = min(max(int(row), 0), len(skill) - 1)
            uv = self.model.to_uvw(skill.position_m[row][None])[0, :2]
            at = path[int(np.argmin(np.linalg.norm(path - uv, axis=1)))]
        refusal = {
            "reason": str(err),
            "uv": None if at is None else [float(at[0]), float(at[1])],
            "stroke_start_uv": path[0].tolist(),
            "stroke_end_uv": path[-1].tolist(),
            "length_m": stroke.length_m,
        }
        self.refusals.append(refusal)
        self.events.append(Event("refused", self._sim_s, None if at is None else tuple(refusal["uv"]), refusal))
        if at is None:
            self.grid.mark_path(path[::10], self.settings.spacing_m / 2, "refused")
        else:
            self.grid.mark_disc(at, REFUSED_RADIUS_M, "refused")
        if len(self.refusals) >= MAX_REFUSALS:
            self.ended_by = f"{len(self.refusals)} strokes refused"
            return
        self._replan("refused")

    def _show_progress(self) -> None:
        """The bar counts wiped reachable cells of the reachable total (both as they are now)."""
        if self._bar is not None:
            self._bar.total = int(self.grid.reachable.sum())
            self._bar.n = self.grid.wiped_reachable_cells()
            self._bar.update(0)  # shown at tqdm's own pace

    def _drive(self, skill: Skill, budget: EnergySchedule, phase: str):
        """Run a skill's steps; returns (kind, uv) when the pad lost the surface, else None."""
        env, c, n = self.env, self.env.controller, self.env.substeps
        _, pos, quat, twist = skill.resample(float(env.model.opt.timestep))
        force = np.full(n, skill.force_n)
        budget.reset()
        info = {"tank_energy": c.tank_energy_j, "halted": False, "contact": False}
        touched = False
        if phase != "transit":
            self._allow_m = 0.0
        for k in range(1, len(skill)):
            i0 = (k - 1) * n + 1
            inject = budget.inject_j(k, info)
            stats = self._advance(
                pos[i0 : i0 + n],
                quat[i0 : i0 + n],
                twist[i0 : i0 + n],
                force,
                inject,
                "transit_j" if phase == "transit" else "wipe_j",
            )
            if stats is None:
                return None
            info = {
                "tank_energy": stats.tank_energy_j,
                "energy_drawn": stats.energy_drawn_j,
                "valve_closed_steps": stats.valve_closed_steps,
                "contact": stats.in_contact,
                "halted": stats.halted,
            }
            tcp = self._tcp()
            uv, depth = self._uv_depth(tcp)
            if phase == "transit":
                self._count_hits()
                self._trail(uv, "transit")
                continue
            if not touched and stats.in_contact:
                touched, self._allow_m = True, max(depth, 0.0)  # where this stroke found the surface
            elif not touched and c.last_ticks is not None and c.last_ticks.touch_n.max() > 0.0:
                # The approach's first light touch (a period not yet "in contact") is where it
                # finds the surface too, not a hit: a surface that sank 3 cm was counted as one.
                self._allow_m = max(self._allow_m, depth)
            pressing = touched and not stats.halted
            self._count_hits()
            wiping = pressing and stats.mean_normal_force_n >= WIPING_FORCE_FRACTION * skill.force_n
            self._trail(uv, "wipe" if wiping else "approach")
            if wiping and self.grid.wipe(uv):
                self._show_progress()
            if stats.halted:
                self.halts += 1
                return "loss", uv
            t = k * skill.dt_s
            if not touched and (depth > SEARCH_M or t > skill.contact_start_s + APPROACH_TIMEOUT_S):
                c.halt()
                self.misses += 1
                return "miss", uv
        return None

    def _advance(self, pos, quat, twist, force, inject, account):
        stats, fault = self.env.advance(pos, quat, twist, force, inject)
        self._sim_s += self.env.control_period_s
        self.energy[account] += stats.energy_drawn_j
        self.energy["injected_j"] += stats.energy_injected_j
        if self.video_every and len(self.trail.uv) % self.video_every == 0:
            self.frames.append(self.env.render())
        if fault is not None:
            self.fault, self.ended_by = fault, "fault"
            return None
        return stats

    def _transit_to(self, skill: Skill) -> SkillError | None:
        """Move to ``skill``'s hover pose; a transit the executability check refuses is tried
        at half and a quarter of its pace, and if still refused not run (returned)."""
        tcp, q = self._tcp(), self._quat()
        n0 = -tool_axes(q)
        n1 = -tool_axes(skill.quat[0])
        ends = self.model.to_uvw(np.stack([tcp, skill.position_m[0]]))
        lift_m = self.scan.transit_lift_m(ends[0], ends[1], LIFT_M)  # over a step the scan shows
        for slow in (1.0, 2.0, 4.0):
            transit = transit_skill(tcp, q, n0, skill.position_m[0], skill.quat[0], n1, lift_m=lift_m, slow=slow)
            try:
                transit.check_executable(self.env.control_period_s)
                self._joint_check().follow(transit, self._joints())
                break
            except SkillError as err:
                refused = SkillError(f"the transit to it: {err}", None)
        else:
            return refused
        c = self.env.controller
        c.set_watch(None)
        c.resume()
        c.set_tool_axis_stiffness(TRANSIT_STIFFNESS_N_M)
        allowance_j = transit_bound_j(float(np.linalg.norm(skill.position_m[0] - tcp)))
        self.energy["plan_bound_j"] += allowance_j
        self.energy["map_bound_j"] += allowance_j
        budget = transit_schedule(transit, c.gains)
        self.energy["schedule_bound_j"] += float(sum(budget.bound_j(k) for k in range(1, len(transit))))
        self._drive(transit, budget, "transit")
        return None

    def _finish(self) -> None:
        """Lift the pad off the surface at the end (a transit straight up)."""
        tcp, q = self._tcp(), self._quat()
        n0 = -tool_axes(q)
        lift = transit_skill(tcp, q, n0, tcp + 0.03 * n0, q, n0, lift_m=0.0)
        c = self.env.controller
        c.set_watch(None)
        c.resume()
        c.set_tool_axis_stiffness(TRANSIT_STIFFNESS_N_M)
        self.energy["plan_bound_j"] += transit_bound_j(0.03)
        self.energy["map_bound_j"] += transit_bound_j(0.03)
        self._drive(lift, transit_schedule(lift, c.gains), "transit")
        self.ended_by = self.ended_by or "done"

    def _recover(self, kind: str, uv) -> None:
        self.events.append(Event(kind, self._sim_s, (float(uv[0]), float(uv[1]))))
        if not self.recover:
            self.ended_by = f"first {kind} (no recovery)"
            return
        c, n = self.env.controller, self.env.substeps
        normal = self.model.normal(uv[0], uv[1])
        retreat = Retreat(self._tcp(), self._quat(), normal)
        c.set_watch(None)
        c.resume()
        c.set_tool_axis_stiffness(Retreat.stiffness_n_m)
        self.energy["plan_bound_j"] += retreat.allowance_j
        self.energy["map_bound_j"] += retreat.allowance_j
        self.energy["schedule_bound_j"] += retreat.allowance_j
        self.retreat_log = []
        steps = int(round(3.0 / self.env.control_period_s))
        done = False
        for _ in range(steps):
            tcp = self._tcp()
            if retreat.done(tcp):
                done = True
                break
            ref = retreat.reference(tcp, n)
            stats = self._advance(*ref, retreat.inject_j(c.tank_energy_j), "retreat_j")
            if stats is None:
                return
            w = c.last_wrench[:3]
            self.retreat_log.append(
                (
                    retreat.height(self._tcp()),
                    float(np.dot(w, retreat.normal)),
                    float(np.dot(ref[0][-1] - self._tcp(), retreat.normal)),
                )
            )
            self._count_hits()
            self._trail(self._uv_depth(self._tcp())[0], "retreat")
        self.recoveries += int(done)
        self.events[-1].detail = {
            "retreat_completed": done,
            "retreat_height_m": retreat.height(self._tcp()),
            "retreat_injected_j": retreat.injected_j,
        }
        self.grid.mark_disc(uv, self.mark_radius_m, kind)
        self._here_uv = np.asarray(uv, float)
        self._replan(kind)

    # ------------------------------------------------------------------ measurements
    def _joints(self) -> np.ndarray:
        return self.env.data.qpos[self.env.cell.arm_qpos].copy()

    def _tcp(self) -> np.ndarray:
        return self.env.data.site_xpos[self.env.cell.tcp_site].copy()

    def _quat(self) -> np.ndarray:
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, self.env.data.site_xmat[self.env.cell.tcp_site])
        return quat

    def _uv_depth(self, tcp):
        """(u, v) of the pad centre and how far it is below the scanned surface (m)."""
        u, v, w = self.model.to_uvw(tcp[None])[0]
        h = float(self.model.height(u, v)[0])
        return np.array([u, v]), h - float(w)

    def _count_hits(self) -> None:
        """A period is a hit if the pad touched the board, or anything ``HIT_BELOW_M`` deeper
        than where the current stroke found the surface (the scanned surface before that)."""
        ticks = self.env.controller.last_ticks
        if ticks is None:
            return
        hit = ticks.on_board.any()
        if not hit and ticks.touch_n.max() > 0.0:
            _, depth = self._uv_depth(self._tcp())
            hit = depth > self._allow_m + HIT_BELOW_M
        self.hits += int(hit)

    def _trail(self, uv, phase: str) -> None:
        self.trail.uv.append((float(uv[0]), float(uv[1])))
        self.trail.phase.append(phase)
        self._here_uv = np.asarray(uv, float)

    def _present_cells(self) -> np.ndarray:
        """Ground truth, for the report only: cells within the pad's reach without any mark
        where the executed surface is really there (not in its hole, not past its edge);
        ``self.there``: every cell where it is there. The job never reads either."""
        g, surface = self.grid, self.env.surface
        local = surface.world_to_local(self.model.point(g.uu.ravel(), g.vv.ravel()))
        self.there = np.array([surface.covers(x, y) for x, y, _ in local]).reshape(g.uu.shape)
        return self.there & dilate(g.in_region & g.inside_margin, disc_offsets(REACH_RADIUS_M))

    # ------------------------------------------------------------------ report
    def summary(self) -> dict:
        cov = self.grid.coverage()
        g, truth = self.grid, self.present & self.grid.in_region
        cov["present_cm2"] = float(truth.sum() * (100 * CELL_M) ** 2)
        cov["coverage_of_present"] = float((g.covered & truth).sum() / max(int(truth.sum()), 1))
        cell_cm2 = (100 * CELL_M) ** 2
        cov["wiped_absent_cm2"] = float((g.covered & g.in_region & ~self.there).sum() * cell_cm2)
        wiped = max(cov["wiped_cm2"], 1e-9)
        left = {
            "unwiped_reachable_cm2": cov["reachable_cm2"] - cov["wiped_cm2"],
            "undone_by_limits_cm2": float(self.plan.undone_cm2),
            "absent_in_scan_cm2": cov["absent_cm2"],
            "kept_out_cm2": float((g.in_region & ~g.reachable & ~g.absent).sum() * cell_cm2),
            "refused_strokes": len(self.refusals),
        }
        lat = np.array(self.replan_s) * 1e3
        e: dict[str, Any] = dict(self.energy)  # and the ratios (None where undefined) and a bool
        e["used_j"] = self.energy_used_j
        e["per_cm2_mj"] = 1e3 * self.energy_used_j / wiped
        e["map_per_cm2_mj"] = 1e3 * (e["map_predicted_j"]) / wiped
        e["wipe_over_map"] = e["wipe_j"] / e["map_predicted_j"] if e["map_predicted_j"] > 0 else None
        e["within_plan_bound"] = bool(self.energy_used_j <= e["plan_bound_j"])
        return {
            "coverage": cov,
            "energy": e,
            "halts": self.halts,
            "misses": self.misses,
            "recoveries": self.recoveries,
            "hits": self.hits,
            "ended_by": self.ended_by,
            "fault": self.fault,
            "strokes_run": len(self.executed),
            "left": left,
            "scan": self.scan.to_dict(),
            "refusals": self.refusals,
            "marks": [
                {"kind": m.kind, "uv": m.points_uv[0].tolist(), "radius_m": m.radius_m, "points": len(m.points_uv)}
                for m in self.grid.marks
            ],
            "plan": self.initial_plan,
            "remaining_plan": self.plan.to_dict(),
            "replans": len(self.replan_s),
            "replan_ms_p50": float(np.percentile(lat, 50)) if lat.size else None,
            "replan_ms_p95": float(np.percentile(lat, 95)) if lat.size else None,
            "sim_s": self._sim_s,
            "wall_s": getattr(self, "_wall_s", 0.0),
            "limits": self.limits.to_dict(),
        }
