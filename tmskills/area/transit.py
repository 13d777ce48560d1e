"""Transit between two skills: lift off, move, approach -- under the same controller and tank.

A transit is a :class:`tmskills.skill.Skill` with ``force_n = 0`` from the pad's measured pose
at the end of one skill to the first (hover) pose of the next: up ``LIFT_M`` along the
surface normal, across at that height (orientation turned on the way), and down to the hover
pose, each phase a minimum-jerk move at rest at both ends. Off the surface the tool axis is
not force-controlled, so the run holds it with ``TRANSIT_STIFFNESS_N_M``
(:meth:`tmskills.control.UficController.set_tool_axis_stiffness`).

**What a transit may spend.** The TCN knows wipes, not free motion, so a transit is paid by
an :class:`tmskills.morph.EnergySchedule` over an analytic estimate: the damping feed-forward
``D xdot_d`` the tank pays does ``D |xdot_d|^2`` of work per second when the pad tracks,
plus ``TRANSIT_FLOOR_W`` for the posture and tracking errors, with ``TRANSIT_MARGIN``.
"""

from __future__ import annotations

import numpy as np

from tmskills.cell.geometry import unwrap_quats
from tmskills.control import UficGains
from tmskills.limits import CONTROL_PERIOD_S as DT_S
from tmskills.morph.schedule import EnergySchedule
from tmskills.skill import Skill
from tmskills.skills.planner import angular_velocity, linear_velocity, smoothstep

LIFT_M = 0.02
LIFT_S = 0.4
PEAK_SPEED_M_S = 0.15  # the move's peak speed (min-jerk: 1.875 x its mean)
MIN_MOVE_S = 0.4
TRANSIT_STIFFNESS_N_M = 1000.0  # as the gains' other translational axes: isotropic off the surface
TRANSIT_FLOOR_W = 0.2
TRANSIT_MARGIN = 0.5
_GAINS = UficGains()


def move_duration_s(distance_m: float) -> float:
    return max(MIN_MOVE_S, 1.875 * distance_m / PEAK_SPEED_M_S)


def transit_duration_s(distance_m: float) -> float:
    """Lift, move over ``distance_m``, descend (s): what the planner prices a transit at."""
    return 2 * LIFT_S + move_duration_s(distance_m)


def transit_skill(p0, q0, n0, p1, q1, n1, *, lift_m: float = LIFT_M, slow: float = 1.0) -> Skill:
    """From pose (p0, q0) to (p1, q1) through points ``lift_m`` out along the outward normals
    n0 at the start and n1 at the end; at rest at both ends. ``slow`` stretches every phase's
    time (a turn the executability check finds too fast is tried again slower)."""
    p0, p1, n0, n1 = (np.asarray(x, float) for x in (p0, p1, n0, n1))
    a, b = p0 + lift_m * n0, p1 + lift_m * n1
    q0 = np.asarray(q0, float)
    q1 = np.asarray(q1, float) * (1.0 if np.dot(q0, q1) >= 0 else -1.0)
    # (from, to, duration, orientation at the phase's start and end): turning on the move only.
    phases = [
        (p0, a, slow * LIFT_S, q0, q0),
        (a, b, slow * move_duration_s(float(np.linalg.norm(b - a))), q0, q1),
        (b, p1, slow * LIFT_S, q1, q1),
    ]
    pos, quats = [p0[None]], [q0[None]]
    for start, end, duration, qa, qb in phases:
        n = max(int(round(duration / DT_S)), 1)
        s = smoothstep(np.arange(1, n + 1) / n)[:, None]
        pos.append(start + s * (end - start))
        q = qa + s * (qb - qa)
        quats.append(q / np.linalg.norm(q, axis=1, keepdims=True))
    position, quat = np.concatenate(pos), unwrap_quats(np.concatenate(quats))
    t = np.round(np.arange(len(position)) * DT_S, 9)
    twist = np.hstack([linear_velocity(position, DT_S), angular_velocity(quat, DT_S)])
    return Skill(
        time_s=t,
        position_m=position,
        quat=quat,
        twist=twist,
        force_n=0.0,
        contact_start_s=0.0,
        meta={"pattern": "transit"},
    )


def transit_schedule(skill: Skill, gains: UficGains | None = None) -> EnergySchedule:
    """The analytic schedule of a transit (module docstring); no contact watch (no contact)."""
    damping = np.asarray((gains or _GAINS).damping_trans, float)
    power = np.sum(damping * skill.twist[:, :3] ** 2, axis=1) + TRANSIT_FLOOR_W
    return EnergySchedule.from_power(
        power, skill.dt_s, margin=TRANSIT_MARGIN, refill_in_contact_only=False, contact_watch=None
    )


def transit_bound_j(distance_m: float, gains: UficGains | None = None) -> float:
    """What the planner sets aside for a transit over ``distance_m`` (J): the schedule's plan,
    ``(1 + margin) * (floor * T + D v^2 integrated)`` for a min-jerk move, without building it."""
    d = float(np.mean((gains or _GAINS).damping_trans))
    move = move_duration_s(distance_m)
    # A min-jerk move of length L in T: integral of v^2 dt = (10/7) L^2 / T; lift and descent too.
    work = d * (10 / 7) * (distance_m**2 / move + 2 * LIFT_M**2 / LIFT_S)
    return (1 + TRANSIT_MARGIN) * (work + TRANSIT_FLOOR_W * transit_duration_s(distance_m))
