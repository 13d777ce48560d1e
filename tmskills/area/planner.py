"""Cover what remains of a region with straight strokes, priced by the energy heat map.

A plan is a sequence of **strokes** (one skill each): lanes along u or along v, ``spacing_m``
apart (below the pad's 40 mm, so neighbouring lanes overlap), cut where pad centres are not
admissible (:class:`tmskills.area.coverage.CoverageGrid`: outside the region, the scanned
margin, or a keep-out mark) and trimmed to where they would wipe a cell not wiped yet, so a
re-plan covers only the remainder. Neighbouring lanes whose ends line up are joined into one
zigzag stroke by a U-turn (up to ``max_stroke_s``), so the pad stays on the surface between
them; otherwise a transit (:mod:`tmskills.area.transit`) joins two strokes.

**Choosing with the map.** Every stroke's energy is the heat map's
(:mod:`tmskills.area.lane_map`): ``energy_at`` at points 1 cm apart along it, per metre; the
orientation ("auto") is the one whose whole plan -- strokes plus transits -- the map prices
lowest. No estimator runs here: planning a 40 x 40 cm panel takes milliseconds.

**Around defects.** Where the chosen lanes leave more than ``CROSS_PASS_SHARE`` of what
remains -- pieces between a hole (or a mark) and the region's edge too short for a lane, a
band beside a hole the evenly spread lanes pass at a distance -- more lanes cover them,
across the chosen ones and then along them, each placed where it wipes the most of what is
left (orientation "auto" only). Lanes are spread over each band of the region apart, and of
the plans along u and v the cheapest among those that cover (nearly) the most is taken. A
re-plan after a loss keeps to the cheapest plan (with any stroke) of lanes spread evenly over
the whole remainder: lanes pressed toward a loss mark would only find the same unseen hole
again.

**Order and losses.** Strokes are taken nearest first from where the pad is. A stroke starts
at the end farther from every mark when one end is within ``suspect_m`` of a mark (an
approach next to a loss would land in the same hole); a stroke with both ends that close is
*given up* (the job marks its band and reports it): the surface beyond a loss is unknown.

**Limits.** In order, each stroke is charged its calibrated bound ``(1 + margin) E_map`` and
the transit before it; the first stroke the remaining energy or time cannot pay for, and all
after it, are ``undone``: the plan says so, with their area, before any of them runs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from tmskills.area.coverage import CELL_M, REACH_RADIUS_M, WIPED_RADIUS_M, CoverageGrid, dilate, disc_offsets
from tmskills.area.lane_map import lane_key, map_speeds
from tmskills.area.transit import transit_bound_j, transit_duration_s
from tmskills.errors import UserError
from tmskills.learn.heatmap import EnergyMap
from tmskills.skills.patterns import PATH_STEP_M
from tmskills.skills.planner import APPROACH_S, RAMP_S

ORIENTATIONS = ("auto", "u", "v")
TURN_RADIUS_M = 0.004  # 0.6 m/s^2 at 5 cm/s
PRICE_STEP_M = 0.01
CROSS_PASS_SHARE = 0.01  # lanes across the chosen ones when these leave more than this share
COVER_SLACK = 0.02  # plans within this share of the best coverage compete on price


@dataclass(frozen=True)
class PlanSettings:
    """How strokes are drawn and timed. ``force_n`` is the map's; ``speed_m_s`` one of the
    map's speeds, or None to let the planner choose among them."""

    spacing_m: float = 0.034
    orientation: str = "auto"
    force_n: float = 5.0
    speed_m_s: float | None = None
    min_stroke_m: float = 0.03
    max_stroke_s: float = 120.0
    join_lanes: bool = True
    suspect_m: float = 0.01
    margin: float = 0.10  # the calibrated margin of the estimator (Calibration.margin)

    def __post_init__(self):
        if self.orientation not in ORIENTATIONS:
            raise UserError(f"orientation must be one of {ORIENTATIONS}, got {self.orientation!r}")
        if not 0.005 <= self.spacing_m <= 2 * WIPED_RADIUS_M:
            raise UserError(
                f"lane spacing must be in [0.005, {2 * WIPED_RADIUS_M:.3f}] m (the wiped "
                f"width) or lanes leave gaps, got {self.spacing_m}"
            )


@dataclass
class Stroke:
    """One skill of a plan: a pad-centre path in (u, v), priced by the map."""

    path_uv: np.ndarray  # (M, 2) at PATH_STEP_M spacing
    axis: str  # "u" or "v": the lanes' direction
    speed_m_s: float
    lanes: int  # lanes joined into it
    predicted_j: float  # the map's price
    duration_s: float  # approach + wipe

    @property
    def length_m(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.path_uv, axis=0), axis=1)))


@dataclass
class AreaPlan:
    """Strokes to run, in order; what the limits leave undone; what was given up; the price."""

    strokes: list[Stroke]
    undone: list[Stroke] = field(default_factory=list)
    given_up: list[Stroke] = field(default_factory=list)
    left_cells: np.ndarray | None = None  # remaining cells no stroke of the plan covers
    orientation: str = "v"
    speed_m_s: float = 0.05
    predicted_j: float = 0.0  # the map's price of the strokes
    transit_bound_j: float = 0.0  # what the transits before them may spend
    bound_j: float = 0.0  # the calibrated bound: (1 + margin) strokes + transits
    time_s: float = 0.0
    undone_cm2: float = 0.0
    plan_s: float = 0.0  # wall time the planning took

    def to_dict(self) -> dict:
        return {
            "strokes": len(self.strokes),
            "undone_strokes": len(self.undone),
            "given_up_strokes": len(self.given_up),
            "orientation": self.orientation,
            "speed_m_s": self.speed_m_s,
            "predicted_j": self.predicted_j,
            "transit_bound_j": self.transit_bound_j,
            "bound_j": self.bound_j,
            "time_s": self.time_s,
            "undone_cm2": self.undone_cm2,
            "plan_ms": 1e3 * self.plan_s,
        }


def plan_area(
    grid: CoverageGrid,
    energy_map: EnergyMap,
    start_uv,
    settings: PlanSettings = PlanSettings(),
    *,
    energy_left_j: float = np.inf,
    time_left_s: float = np.inf,
) -> AreaPlan:
    """Plan strokes over ``grid.remaining`` from the pad at ``start_uv`` (see the module docstring)."""
    t0 = time.perf_counter()
    axes = ("u", "v") if settings.orientation == "auto" else (settings.orientation,)
    speeds = map_speeds(energy_map) if settings.speed_m_s is None else (settings.speed_m_s,)
    missing = [s for s in speeds if lane_key(axes[0], s) not in energy_map.energy_j]
    if missing or not speeds:
        raise UserError(
            f"the heat map has no strokes at {missing or 'any speed'} m/s; it was built "
            f"for {list(map_speeds(energy_map))} m/s"
        )
    # Pad centres from which something not yet wiped is within reach.
    useful = dilate(grid.remaining, disc_offsets(REACH_RADIUS_M)) & grid.admissible
    # Around what the scan shows: lanes per band, the plan that covers most, fill lanes. After
    # a loss the re-plan keeps to the cheapest plan of evenly spread lanes (lanes pressed toward
    # a loss mark only find the same unseen hole again: more halts, more energy).
    seen = not any(m.kind in ("loss", "miss") for m in grid.marks)
    plans = [
        p
        for a in axes
        for p in _plan_axis(grid, useful, energy_map, np.asarray(start_uv, float), settings, a, speeds, bands=seen)
    ]
    fitting = [p for p in plans if p.time_s <= time_left_s] or [min(plans, key=lambda p: p.time_s)]
    # The cheapest of the plans that cover (nearly) the most: lanes along one axis may find no
    # piece long enough between defects where the other axis does, and cost nothing for it.
    if seen:
        covers = [_covered(p, grid) for p in fitting]
        fitting = [p for p, n in zip(fitting, covers) if n >= max(covers) - COVER_SLACK * grid.remaining.sum()]
    else:  # after a loss as before, but never a plan of no strokes beside one that has some
        fitting = [p for p in fitting if p.strokes] or fitting
    plan = min(fitting, key=lambda p: (p.bound_j, len(p.strokes)))
    if settings.orientation == "auto" and seen:
        _fill_pass(plan, grid, energy_map, np.asarray(start_uv, float), settings)
    _apply_limits(plan, grid, np.asarray(start_uv, float), settings, energy_left_j, time_left_s)
    union = np.zeros(grid.uu.shape, bool)
    for s in plan.strokes + plan.undone:
        union |= grid.footprint_cells(s.path_uv[::10])
    plan.left_cells = grid.remaining & ~union
    plan.plan_s = time.perf_counter() - t0
    return plan


def _covered(plan: AreaPlan, grid) -> int:
    """How many remaining cells the plan's strokes would wipe."""
    union = np.zeros(grid.uu.shape, bool)
    for s in plan.strokes:
        union |= grid.footprint_cells(s.path_uv[::10])
    return int((union & grid.remaining).sum())


def _fill_pass(plan: AreaPlan, grid, energy_map, start_uv, settings) -> None:
    """Lanes for what the chosen ones leave: the pieces between a defect (or a mark) and the
    region's edge too short for a lane along the chosen axis, and bands beside a defect that
    the evenly spread lanes pass at a distance. Lanes across the chosen ones first, then along
    them, each lane placed where it wipes most of what is left (:func:`_greedy_lanes`). Only
    when more than ``CROSS_PASS_SHARE`` of what remains is left (an ordinary patch leaves its
    corners, ~0.4 %, and is planned as before)."""
    if not plan.strokes:
        return
    other = "v" if plan.orientation == "u" else "u"
    for axis in (other, plan.orientation):
        union = np.zeros(grid.uu.shape, bool)
        for s in plan.strokes:
            union |= grid.footprint_cells(s.path_uv[::10])
        left = grid.remaining & ~union
        if left.sum() <= CROSS_PASS_SHARE * grid.remaining.sum():
            return
        useful = dilate(left, disc_offsets(REACH_RADIUS_M)) & grid.admissible
        lanes = _greedy_lanes(left, useful, "uv".index(axis))
        if not lanes:
            continue
        extra = _plan_axis(
            grid, useful, energy_map, plan.strokes[-1].path_uv[-1], settings, axis, (plan.speed_m_s,), lanes=lanes
        )[0]
        new = [s for s in extra.strokes if (grid.footprint_cells(s.path_uv[::10]) & left).any()]
        if new:
            plan.strokes += new
            _price(plan, start_uv, settings)


def _greedy_lanes(left: np.ndarray, useful: np.ndarray, a: int, min_cells: int = 4, most: int = 40) -> list[int]:
    """Across-indices of lanes along axis ``a`` chosen one by one, each the lane whose useful
    pad centres would wipe the most ``left`` cells not yet claimed (a band of the reach on
    either side), until none would wipe ``min_cells``."""
    left = left.copy() if a == 0 else left.T.copy()
    use = useful if a == 0 else useful.T
    r = int(np.floor(REACH_RADIUS_M / CELL_M))
    reach = np.zeros_like(use)  # along-cells within r of a useful centre, per lane
    n = use.shape[0]
    for d in range(-r, r + 1):
        reach[max(d, 0) : n + min(d, 0)] |= use[max(-d, 0) : n + min(-d, 0)]
    m = use.shape[1]
    chosen = []
    for _ in range(most):
        gain = np.zeros(m, int)
        for d in range(-r, r + 1):
            ks = np.arange(max(-d, 0), m - max(d, 0))
            gain[ks] += (left[:, ks + d] & reach[:, ks]).sum(axis=0)
        k = int(np.argmax(gain))
        if gain[k] < min_cells:
            break
        chosen.append(k)
        left[:, max(k - r, 0) : k + r + 1] &= ~reach[:, [k]]
    return sorted(chosen)


def _plan_axis(
    grid, useful, energy_map, start_uv, settings, axis: str, speeds, lanes=None, bands: bool = True
) -> list[AreaPlan]:
    """The plans of lanes along ``axis``, one per speed: the same strokes, timed and priced
    at each speed (joined so that the slowest stays within ``max_stroke_s``). ``lanes``:
    the lanes' across-indices (default: spread evenly, ``spacing_m`` at most, per band of
    across-indices with something to wipe, or over all of them without ``bands``)."""
    a = "uv".index(axis)  # along the lanes
    if not useful.any():
        return [AreaPlan([], orientation=axis, speed_m_s=speed) for speed in speeds]
    along = (grid.u_m, grid.v_m)[a]
    across = (grid.u_m, grid.v_m)[1 - a]
    step = max(int(np.floor(settings.spacing_m / CELL_M + 1e-9)), 1)
    # Lanes spread evenly over each band of across-indices with something to wipe (bands apart
    # when a defect spans the region: each its own first and last lane, none in the gap).
    if lanes is None:
        lanes = []
        across_useful = useful.any(axis=a)
        spans = _runs(across_useful) if bands else [tuple(np.flatnonzero(across_useful)[[0, -1]])]
        for c0, c1 in spans:
            n = int(np.ceil((c1 - c0) / step)) + 1
            lanes += np.round(np.linspace(c0, c1, n)).astype(int).tolist()
    lanes = np.unique(lanes)
    pieces = []  # (lane index, along start index, along end index)
    for k in lanes:
        adm = grid.admissible[:, k] if a == 0 else grid.admissible[k, :]
        use = useful[:, k] if a == 0 else useful[k, :]
        for i0, i1 in _runs(adm):
            hits = np.flatnonzero(use[i0 : i1 + 1])
            if hits.size and (hits[-1] - hits[0]) * CELL_M >= settings.min_stroke_m:
                pieces.append((int(k), i0 + int(hits[0]), i0 + int(hits[-1])))
            elif hits.size:  # too short a run: stretch it inside its admissible run if it can
                lo = max(i0, i0 + int(hits[0]) - int(np.ceil(settings.min_stroke_m / CELL_M)))
                hi = min(i1, lo + int(np.ceil(settings.min_stroke_m / CELL_M)))
                if (hi - lo) * CELL_M >= settings.min_stroke_m:
                    pieces.append((int(k), lo, hi))

    def endpoints(piece):
        k, i0, i1 = piece
        p0, p1 = np.empty(2), np.empty(2)
        p0[a], p0[1 - a] = along[i0], across[k]
        p1[a], p1[1 - a] = along[i1], across[k]
        return p0, p1

    # Nearest first, each piece either way round, starting away from marks.
    order, given_up, here = [], [], start_uv
    left = [(piece, endpoints(piece)) for piece in pieces]
    clear = grid.distances_to_marks_m(np.array([e for _, ends in left for e in ends]).reshape(-1, 2))
    safe = [
        [bool(clear[2 * i] >= settings.suspect_m), bool(clear[2 * i + 1] >= settings.suspect_m)]
        for i in range(len(left))
    ]
    while left:
        best = None
        for idx, (_piece, ends) in enumerate(left):
            ok = safe[idx]
            for d in (0, 1):
                if not ok[d] and ok[1 - d]:
                    continue
                cost = float(np.hypot(*(ends[d] - here))) + (0.0 if ok[d] else 1e3)
                if best is None or cost < best[0]:
                    best = (cost, idx, d, not (ok[0] or ok[1]))
        assert best is not None  # each piece can be taken one way round at least
        _, idx, d, hopeless = best
        piece, ends = left.pop(idx)
        safe.pop(idx)
        if hopeless:
            given_up.append(_line(ends[0], ends[1]))
            continue
        order.append((piece, ends[d], ends[1 - d]))
        here = ends[1 - d]
    slowest = min(speeds)
    paths = [(_resample(parts), lanes) for parts, lanes in _join(order, slowest, a, across, grid, settings)]
    given_up = [_resample([g]) for g in given_up]
    plans = []
    for speed in speeds:
        strokes = [_stroke(path, axis, speed, energy_map, lanes) for path, lanes in paths]
        plan = AreaPlan(
            strokes, given_up=[_stroke(g, axis, speed, energy_map) for g in given_up], orientation=axis, speed_m_s=speed
        )
        _price(plan, start_uv, settings)
        plans.append(plan)
    return plans


def _join(order, speed, a, across, grid, settings) -> list[tuple[list[np.ndarray], int]]:
    """Consecutive neighbouring lanes whose facing ends line up become one zigzag stroke;
    returns each stroke's path parts and lane count."""
    strokes, duration = [], 0.0
    chain: list[tuple[int, np.ndarray, np.ndarray]] = []
    for (k, _, _), p_start, p_end in order:
        seg = (k, np.array(p_start), np.array(p_end))
        if chain and settings.join_lanes:
            pk, ps, pe = chain[-1]
            gap = abs(across[k] - across[pk])
            seg_s = (np.linalg.norm(p_end - p_start) + 2 * gap) / speed
            aligned = (
                abs(pe[a] - p_start[a]) <= 2 * CELL_M + 1e-9
                and gap <= settings.spacing_m + 1e-9
                and np.sign(pe[a] - ps[a]) == -np.sign(p_end[a] - p_start[a])
            )
            if aligned and duration + seg_s <= settings.max_stroke_s and _turn_ok(chain[-1], seg, a, grid):
                chain.append(seg)
                duration += seg_s
                continue
        if chain:
            strokes.append(_chain_parts(chain, a))
        chain, duration = [seg], np.linalg.norm(p_end - p_start) / speed
    if chain:
        strokes.append(_chain_parts(chain, a))
    return strokes


def _turn_points(prev, seg, a) -> np.ndarray:
    """The turn from the end of ``prev`` to the start of ``seg``: a quarter circle of
    ``TURN_RADIUS_M``, a straight step across and another quarter circle, its outer edge at the
    lanes' common (inner) end, so the lanes run almost to the end and leave no corner unwiped."""
    (_, ps, pe), (_, ss, _) = prev, seg
    gap = ss[1 - a] - pe[1 - a]
    r = min(TURN_RADIUS_M, abs(gap) / 2)
    out, side = np.sign(pe[a] - ps[a]), np.sign(gap)
    end_a = out * min(out * pe[a], out * ss[a])  # the inner of the two ends
    phi = np.linspace(0.0, np.pi / 2, 12)
    first = np.empty((len(phi), 2))  # turning from "out" to "side"
    first[:, a] = end_a - out * r + out * r * np.sin(phi)
    first[:, 1 - a] = pe[1 - a] + side * r * (1 - np.cos(phi))
    second = np.empty((len(phi), 2))  # turning from "side" to "back"
    second[:, a] = end_a - out * r + out * r * np.cos(phi)
    second[:, 1 - a] = ss[1 - a] - side * r * (1 - np.sin(phi))
    return np.concatenate([first, second])


def _turn_ok(prev, seg, a, grid) -> bool:
    return bool(np.all(grid.is_admissible(_turn_points(prev, seg, a))))


def _chain_parts(chain, a) -> tuple[list[np.ndarray], int]:
    if len(chain) == 1:
        _, s, e = chain[0]
        return [_line(s, e)], 1
    parts = []
    for i, (_k, s, e) in enumerate(chain):
        s, e = s.copy(), e.copy()
        if i > 0:
            turn = _turn_points(chain[i - 1], chain[i], a)
            parts.append(turn)
            s = turn[-1].copy()
        if i + 1 < len(chain):
            e = _turn_points(chain[i], chain[i + 1], a)[0].copy()
        parts.append(_line(s, e))
    return parts, len(chain)


def _line(p0, p1) -> np.ndarray:
    n = max(int(np.ceil(np.linalg.norm(p1 - p0) / PATH_STEP_M)), 1)
    return p0 + np.linspace(0.0, 1.0, n + 1)[:, None] * (p1 - p0)


def _resample(parts) -> np.ndarray:
    """A stroke's parts joined and resampled at ``PATH_STEP_M``."""
    uv = np.concatenate(parts)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(uv, axis=0), axis=1))])
    keep = np.concatenate([[True], np.diff(s) > 1e-12])
    uv, s = uv[keep], s[keep]
    targets = np.append(np.arange(0.0, s[-1], PATH_STEP_M), s[-1])
    return np.stack([np.interp(targets, s, uv[:, 0]), np.interp(targets, s, uv[:, 1])], axis=1)


def _stroke(path: np.ndarray, axis, speed, energy_map, lanes: int = 1) -> Stroke:
    """A resampled path timed at ``speed`` and priced on the map."""
    s = _arc_length(path)
    return Stroke(
        path,
        axis,
        speed,
        lanes,
        price_path_j(energy_map, path, axis, speed, s),
        APPROACH_S + float(s[-1]) / speed + RAMP_S,
    )


def _arc_length(path: np.ndarray) -> np.ndarray:
    d = np.diff(path, axis=0)
    return np.concatenate([[0.0], np.cumsum(np.hypot(d[:, 0], d[:, 1]))])


def price_path_j(
    energy_map: EnergyMap, path_uv: np.ndarray, axis: str, speed_m_s: float, arc_length_m: np.ndarray | None = None
) -> float:
    """The map's energy of a pad-centre path: ``energy_at`` per metre, every ``PRICE_STEP_M``."""
    s = _arc_length(path_uv) if arc_length_m is None else arc_length_m
    if s[-1] <= 0:
        return 0.0
    probe = np.append(np.arange(0.0, s[-1], PRICE_STEP_M), s[-1])
    u = np.clip(np.interp(probe, s, path_uv[:, 0]), energy_map.u_m[0], energy_map.u_m[-1])
    v = np.clip(np.interp(probe, s, path_uv[:, 1]), energy_map.v_m[0], energy_map.v_m[-1])
    per_m = energy_map.energy_on(u, v, lane_key(axis, speed_m_s)) / energy_map.settings.get("length_m", 0.1)
    weights = np.diff(probe, prepend=probe[0], append=probe[-1])
    weights = 0.5 * (weights[:-1] + weights[1:])
    return float(np.sum(per_m * weights))


def _price(plan: AreaPlan, start_uv, settings) -> None:
    here, predicted, transit_j, t = start_uv, 0.0, 0.0, 0.0
    for s in plan.strokes:
        d = float(np.linalg.norm(s.path_uv[0] - here))
        transit_j += transit_bound_j(d)
        t += transit_duration_s(d) + s.duration_s
        predicted += s.predicted_j
        here = s.path_uv[-1]
    plan.predicted_j, plan.transit_bound_j, plan.time_s = predicted, transit_j, t
    plan.bound_j = (1 + max(settings.margin, 0.0)) * predicted + transit_j


def _apply_limits(plan, grid, start_uv, settings, energy_left_j, time_left_s) -> None:
    """Cut the plan where the remaining energy or time runs out (module docstring)."""
    here, spent_j, spent_s = start_uv, 0.0, 0.0
    for i, s in enumerate(plan.strokes):
        d = float(np.linalg.norm(s.path_uv[0] - here))
        cost_j = (1 + max(settings.margin, 0.0)) * s.predicted_j + transit_bound_j(d)
        cost_s = transit_duration_s(d) + s.duration_s
        if spent_j + cost_j > energy_left_j or spent_s + cost_s > time_left_s:
            plan.undone = plan.strokes[i:]
            plan.strokes = plan.strokes[:i]
            break
        spent_j, spent_s, here = spent_j + cost_j, spent_s + cost_s, s.path_uv[-1]
    if plan.undone:
        _price(plan, start_uv, settings)
        done = np.zeros(grid.uu.shape, bool)
        for s in plan.strokes:
            done |= grid.footprint_cells(s.path_uv[::4])
        left = np.zeros_like(done)
        for s in plan.undone:
            left |= grid.footprint_cells(s.path_uv[::4])
        plan.undone_cm2 = float((left & ~done & grid.remaining).sum() * (CELL_M * 100) ** 2)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of each run of True."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))
