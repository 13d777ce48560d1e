"""Plan a timed tactile skill on a fitted surface: pattern path -> poses, twists and force.

The skill has two phases (sampled at the control rate, 0.01 s):

* **approach** (``APPROACH_S``): the pad starts ``APPROACH_HEIGHT_M`` above the first
  point along the normal and descends onto it. The controller's normal axis is force
  controlled (zero stiffness along the tool axis), so what makes contact is its guarded
  approach (2 N until first touch, then a 0.3 s ramp to f_d); ``contact_start_s`` marks
  the end of this phase.
* **wipe**: the path is travelled at ``speed_m_s`` with minimum-jerk speed-up and
  slow-down (``RAMP_S``), so the skill starts and ends at rest.

Positions are points of the fitted surface (the TCP is the pad face centre), the tool z
axis is the inward normal (``tool_rotation``), and the twist is differentiated from the
trajectory (central differences) and zero at both ends.
"""

from __future__ import annotations

import mujoco
import numpy as np

from tmskills.cell.geometry import mat_to_quat, tool_rotation, unwrap_quats
from tmskills.errors import UserError
from tmskills.limits import CONTROL_PERIOD_S as DT_S
from tmskills.limits import FORCE_N, SPEED_M_S, WIPE_DURATION_S, check_range
from tmskills.skill import Skill
from tmskills.skills.patterns import MARGIN_M, PATH_STEP_M, PatternPath, sample_path
from tmskills.skills.surface_model import SurfaceModel, fit_surface, scanned_surface

APPROACH_S = 0.6
APPROACH_HEIGHT_M = 0.003
RAMP_S = 0.5  # minimum-jerk speed-up (and slow-down) of the wipe
SPEED_RANGE_M_S = (0.02, 0.1)
DURATION_RANGE_S = (4.0, 8.0)


def plan_skill(
    model_or_cloud: SurfaceModel | np.ndarray,
    pattern: str,
    seed: int,
    force_n: float = 5.0,
    speed_m_s: float | None = 0.05,
    duration_s: float | None = 5.0,
    *,
    surface_name: str | None = None,
) -> Skill:
    """Draw a ``pattern`` path from ``seed`` and time it into a :class:`Skill`.

    ``duration_s`` is the wipe's length in time (the approach comes on top); with
    ``speed_m_s`` it fixes the path length, ``speed_m_s * (duration_s - RAMP_S)``.
    ``None`` for either draws it from ``SPEED_RANGE_M_S`` / ``DURATION_RANGE_S`` with the
    same seed.
    """
    model = _as_model(model_or_cloud)
    rng = np.random.default_rng(seed)
    if speed_m_s is None:
        speed_m_s = float(rng.uniform(*SPEED_RANGE_M_S))
    if duration_s is None:
        duration_s = float(rng.uniform(*DURATION_RANGE_S))
    _check_timing(speed_m_s, duration_s, force_n)
    (u0, u1), (v0, v1) = model.extent_uv
    bounds = ((u0 + MARGIN_M, u1 - MARGIN_M), (v0 + MARGIN_M, v1 - MARGIN_M))
    path = sample_path(pattern, rng, bounds, speed_m_s * (duration_s - RAMP_S))
    meta = {"surface": surface_name, "pattern": pattern, "seed": int(seed)}
    return skill_from_path(model, path, force_n, speed_m_s, meta=meta)


def skill_from_path(
    model: SurfaceModel, path: PatternPath, force_n: float, speed_m_s: float, *, meta: dict | None = None
) -> Skill:
    """Time ``path`` at ``speed_m_s`` on ``model``, after an approach, pressing with ``force_n``."""
    wipe_s = path.length_m / speed_m_s + RAMP_S
    if wipe_s < 2 * RAMP_S:
        raise UserError(
            f"a {path.length_m:.4f} m path is too short to speed up to {speed_m_s} m/s "
            f"and stop again; it needs at least {speed_m_s * RAMP_S:.4f} m"
        )
    n_approach = int(round(APPROACH_S / DT_S))
    # Rounded so the CSV shows 0.03, not 0.030000000000000002; steps stay 0.01 s to 1e-12.
    t = np.round(np.arange(n_approach + int(np.ceil(wipe_s / DT_S)) + 1) * DT_S, 9)
    tw = np.clip(t - APPROACH_S, 0.0, wipe_s)
    s = _arc_length(tw, wipe_s, path.length_m)
    s_path = np.arange(len(path.uv)) * PATH_STEP_M
    s_path[-1] = path.length_m
    u, v = np.interp(s, s_path, path.uv[:, 0]), np.interp(s, s_path, path.uv[:, 1])
    position = model.point(u, v)
    normal = model.normal(u, v)
    # Approach: hover above the first point and descend along its normal, at rest at both ends.
    lift = APPROACH_HEIGHT_M * (1.0 - smoothstep(np.clip(t / APPROACH_S, 0.0, 1.0)))
    position = position + lift[:, None] * normal[0]
    quat = unwrap_quats(np.array([mat_to_quat(tool_rotation(nrm)) for nrm in normal]))
    twist = np.hstack([linear_velocity(position, DT_S), angular_velocity(quat, DT_S)])
    meta = dict(meta or {})
    meta.update(
        {
            "pattern": path.pattern,
            "force_n": float(force_n),
            "speed_m_s": float(speed_m_s),
            "duration_s": float(wipe_s),
            "length_m": float(path.length_m),
            "approach_s": APPROACH_S,
            "params": path.params,
        }
    )
    return Skill(
        time_s=t, position_m=position, quat=quat, twist=twist, force_n=force_n, contact_start_s=APPROACH_S, meta=meta
    )


def line_across_centre(
    surface_name: str, force_n: float = 5.0, speed_m_s: float = 0.05, length_m: float = 0.2
) -> Skill:
    """A straight wipe from the robot's right to its left (along v, world -y to +y) through
    the scanned patch's centre: the ``tmskills rollout`` default."""
    _check_timing(speed_m_s, length_m / speed_m_s + RAMP_S, force_n)
    model = scanned_surface(surface_name)
    (v0, v1) = model.extent_uv[1]
    if length_m > (v1 - v0) - 2 * MARGIN_M:
        raise UserError(f"a {length_m} m line does not fit across the {v1 - v0:.3f} m patch")
    return skill_from_path(
        model,
        line_along_v(*model.centre_uv, length_m),
        force_n,
        speed_m_s,
        meta={"surface": surface_name, "pattern": "line", "seed": None},
    )


def line_along_v(u_m: float, v_centre_m: float, length_m: float) -> PatternPath:
    """A straight path along +v (the robot's right to its left) centred on (u, v_centre)."""
    v = v_centre_m + np.append(np.arange(-length_m / 2, length_m / 2, PATH_STEP_M), length_m / 2)
    return PatternPath(
        "line",
        np.stack([np.full_like(v, u_m), v], 1),
        float(length_m),
        {"orientation_rad": float(np.pi / 2), "start_uv": [float(u_m), float(v[0])]},
    )


def plan_on_surface(
    surface_name: str,
    pattern: str,
    seed: int,
    force_n: float = 5.0,
    speed_m_s: float | None = 0.05,
    duration_s: float | None = 5.0,
    scan_noise_m: float = 0.0,
) -> Skill:
    """Scan the named surface's cell (noise seeded by ``seed``), fit it, and plan on it."""
    model = scanned_surface(surface_name, scan_noise_m, seed if scan_noise_m > 0 else 0)
    skill = plan_skill(model, pattern, seed, force_n, speed_m_s, duration_s, surface_name=surface_name)
    skill.meta["scan_noise_m"] = float(scan_noise_m)
    return skill


def _as_model(model_or_cloud) -> SurfaceModel:
    return model_or_cloud if isinstance(model_or_cloud, SurfaceModel) else fit_surface(model_or_cloud)


def _check_timing(speed_m_s: float, duration_s: float, force_n: float) -> None:
    check_range("speed", speed_m_s, *SPEED_M_S, low_open=True, unit="m/s")
    check_range("wipe duration", duration_s, *WIPE_DURATION_S, unit="s")
    check_range("force", force_n, *FORCE_N, unit="N")


# Powers as products: numpy's ``**`` with an exponent other than 2 calls ``pow``, which some
# numpy builds run on Intel's SVML on AVX-512 CPUs (last bits unlike the C library's).
def smoothstep(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk blend 0 -> 1 (zero velocity and acceleration at both ends)."""
    return tau * tau * tau * (10 - 15 * tau + 6 * tau * tau)


def _smoothstep_integral(tau: np.ndarray) -> np.ndarray:
    square = tau * tau
    return square * square * (2.5 - 3 * tau + square)


def _arc_length(t: np.ndarray, wipe_s: float, length_m: float) -> np.ndarray:
    """Distance travelled at time t: min-jerk speed-up over RAMP_S, cruise, mirrored slow-down."""
    speed = length_m / (wipe_s - RAMP_S)

    def from_rest(tau):
        return speed * (RAMP_S * _smoothstep_integral(np.clip(tau / RAMP_S, 0, 1)) + np.maximum(tau - RAMP_S, 0))

    s = np.where(t <= wipe_s / 2, from_rest(t), length_m - from_rest(wipe_s - t))
    return np.clip(s, 0.0, length_m)


def linear_velocity(position: np.ndarray, dt_s: float) -> np.ndarray:
    """Central differences over 2 dt (zero at the ends, where the reference is at rest)."""
    vel = np.zeros_like(position)
    vel[1:-1] = (position[2:] - position[:-2]) / (2 * dt_s)
    return vel


def angular_velocity(quat: np.ndarray, dt_s: float) -> np.ndarray:
    """World-frame angular velocity from q[k+1] * q[k-1]^-1 over 2 dt (zero at the ends)."""
    omega = np.zeros((len(quat), 3))
    inv, rel = np.zeros(4), np.zeros(4)
    for k in range(1, len(quat) - 1):
        mujoco.mju_negQuat(inv, quat[k - 1])
        mujoco.mju_mulQuat(rel, quat[k + 1], inv)
        mujoco.mju_quat2Vel(omega[k], rel, 2 * dt_s)
    return omega
