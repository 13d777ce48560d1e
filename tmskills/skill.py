"""A planned tactile skill: the desired motion and force the controller tracks.

Plain data (numpy arrays), so every layer above the environment can build, save and
load skills without depending on how they were planned. A skill checks itself, whatever
its source (planner, CSV file, Python code): on construction, that its values make sense
(:meth:`Skill.check_values`); before it runs, that they still do -- plain data can be
changed after construction -- and that the Panda can execute it (:meth:`Skill.check_executable`,
called by the environment's every ``reset`` and the CSV loader), and that its tool points into
the surface (:meth:`Skill.check_facing`). Every refusal is a :class:`SkillError` naming the
sample it was found at.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tmskills.cell import robot
from tmskills.cell.geometry import unwrap_quats
from tmskills.errors import UserError
from tmskills.limits import CONTROL_PERIOD_S, FORCE_N

QUAT_NORM_TOLERANCE = 1e-3
DT_TOLERANCE_S = 1e-6


class SkillError(UserError):
    """A skill that must not run. ``row`` is the sample the problem was found at (or None)."""

    def __init__(self, reason: str, row: int | None = None):
        super().__init__(reason if row is None else f"sample {row}: {reason}")
        self.reason, self.row = reason, row


@dataclass
class Skill:
    """Desired trajectory of the tool centre point (the pad face), sampled at the control rate.

    Frames: world = robot base. The tool's z axis points into the surface (along the
    inward normal), so ``force_n`` > 0 presses the pad onto the surface.

    Attributes:
        time_s: (N,) strictly increasing sample times, starting at 0.
        position_m: (N, 3) desired pad-face position x_d.
        quat: (N, 4) desired tool orientation (w, x, y, z), unit quaternions.
        twist: (N, 6) desired velocity xdot_d: linear (m/s) then angular (rad/s), world frame.
        force_n: desired normal force f_d (N), time-invariant as in the paper.
        contact_start_s: end of the approach phase; the wipe proper starts here.
        meta: free-form description (surface, pattern, seed, ...).
    """

    time_s: np.ndarray
    position_m: np.ndarray
    quat: np.ndarray
    twist: np.ndarray
    force_n: float
    contact_start_s: float = 0.0
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.check_values()

    def check_values(self) -> Skill:
        """Refuse values no skill can have: wrong shapes, NaN, time not from 0 and increasing,
        non-unit quaternions, f_d outside the force limits, a contact start outside the skill."""
        self.time_s = np.asarray(self.time_s, dtype=float)
        self.position_m = np.asarray(self.position_m, dtype=float)
        self.quat = np.asarray(self.quat, dtype=float)
        self.twist = np.asarray(self.twist, dtype=float)
        self.force_n = float(self.force_n)
        self.contact_start_s = float(self.contact_start_s)
        n = len(self.time_s)
        if self.time_s.ndim != 1 or n < 2:
            raise SkillError(f"time_s must be a 1-D array of at least 2 samples, got shape {self.time_s.shape}")
        for name, width in (("position_m", 3), ("quat", 4), ("twist", 6)):
            arr = getattr(self, name)
            if arr.shape != (n, width):
                raise SkillError(f"skill {name} must have shape ({n}, {width}), got {arr.shape}")
        for name in ("time_s", "position_m", "quat", "twist"):
            bad = ~np.isfinite(getattr(self, name))
            if bad.any():
                row = int(np.argwhere(bad)[0][0])
                raise SkillError(f"{name} is {getattr(self, name)[bad][0]} (NaN or inf)", row)
        t = self.time_s
        if t[0] != 0.0:
            raise SkillError(f"t_s starts at {t[0]!r}; a skill starts at 0", 0)
        step = np.diff(t)
        if np.any(step <= 0):
            k = int(np.argmax(step <= 0)) + 1
            raise SkillError(f"t_s = {t[k]!r} does not increase (previous {t[k - 1]!r})", k)
        norm = np.linalg.norm(self.quat, axis=1)
        off = np.abs(norm - 1.0) > QUAT_NORM_TOLERANCE
        if off.any():
            k = int(np.argmax(off))
            raise SkillError(f"quaternion norm {norm[k]:.6g}, not a unit quaternion", k)
        if not (np.isfinite(self.force_n) and FORCE_N[0] <= self.force_n <= FORCE_N[1]):
            raise SkillError(f"f_d = {self.force_n:g} N is outside [{FORCE_N[0]:g}, {FORCE_N[1]:g}] N")
        if not 0.0 <= self.contact_start_s <= t[-1]:
            raise SkillError(f"contact_start_s = {self.contact_start_s:g} s is outside the skill's [0, {t[-1]:g}] s")
        return self

    def check_executable(self, control_period_s: float = CONTROL_PERIOD_S) -> Skill:
        """Refuse what the Panda must not be asked to do; returns the skill.

        The values first (:meth:`check_values`: they may have changed since construction);
        samples every ``control_period_s``; no position or orientation jump, and no twist,
        beyond the Panda's Cartesian limits (1.7 m/s, 2.5 rad/s); every point within its
        reach of the shoulder and above the workspace floor.
        """
        self.check_values()
        step = np.diff(self.time_s)
        off = np.abs(step - control_period_s) > DT_TOLERANCE_S
        if off.any():
            k = int(np.argmax(off)) + 1
            raise SkillError(
                f"time step {step[k - 1]:.6g} s; skills are sampled every {control_period_s:g} s (the control period)",
                k,
            )
        dot = np.abs(np.sum(self.quat[1:] * self.quat[:-1], axis=1))
        norms = np.linalg.norm(self.quat[1:], axis=1) * np.linalg.norm(self.quat[:-1], axis=1)
        checks = (
            (
                "position jumps",
                np.linalg.norm(np.diff(self.position_m, axis=0), axis=1) / step,
                robot.CARTESIAN_SPEED_MAX_M_S,
                "m/s",
                1,
            ),
            (
                "orientation jumps",
                2 * np.arccos(np.clip(dot / norms, 0.0, 1.0)) / step,
                robot.CARTESIAN_ROT_SPEED_MAX_RAD_S,
                "rad/s",
                1,
            ),
            ("linear twist", np.linalg.norm(self.twist[:, :3], axis=1), robot.CARTESIAN_SPEED_MAX_M_S, "m/s", 0),
            (
                "angular twist",
                np.linalg.norm(self.twist[:, 3:], axis=1),
                robot.CARTESIAN_ROT_SPEED_MAX_RAD_S,
                "rad/s",
                0,
            ),
        )
        for what, value, limit, unit, shift in checks:
            if np.any(value > limit):
                k = int(np.argmax(value > limit))
                raise SkillError(
                    f"{what} at {value[k]:.3g} {unit}, beyond the Panda's Cartesian limit of {limit} {unit}", k + shift
                )
        reach = np.linalg.norm(self.position_m - robot.SHOULDER_M, axis=1)
        if np.any(reach > robot.REACH_M):
            k = int(np.argmax(reach > robot.REACH_M))
            raise SkillError(
                f"position {np.round(self.position_m[k], 3).tolist()} m is "
                f"{reach[k]:.3f} m from the shoulder, beyond the Panda's "
                f"{robot.REACH_M} m reach",
                k,
            )
        low = self.position_m[:, 2] < robot.MIN_Z_M
        if low.any():
            k = int(np.argmax(low))
            raise SkillError(f"z = {self.position_m[k, 2]:.3f} m is below the workspace floor z = {robot.MIN_Z_M} m", k)
        return self

    def check_facing(self, inward_normal, samples=None) -> Skill:
        """Refuse a sample whose tool axis points away from the surface: more than 90 degrees
        from ``inward_normal`` ((3,), or one per sample of ``samples``, default all). Such a
        pad would press into the air, and a rollout would report the skill done."""
        rows = np.arange(len(self)) if samples is None else np.asarray(samples)
        cos = np.sum(tool_axes(self.quat[rows]) * np.asarray(inward_normal, float), axis=-1)
        away = ~(cos > 0.0)
        if away.any():
            k = int(np.argmax(away))
            angle = np.degrees(np.arccos(np.clip(cos[k], -1.0, 1.0)))
            raise SkillError(
                f"the tool axis points {angle:.0f} degrees away from the surface's inward "
                f"normal (upside down?); it must point into the surface",
                int(rows[k]),
            )
        return self

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1])

    @property
    def dt_s(self) -> float:
        return float(self.time_s[1] - self.time_s[0])

    def __len__(self) -> int:
        return len(self.time_s)

    def resample(self, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Position, quaternion, twist and time at a finer rate (linear / normalised-lerp)."""
        t = np.arange(0.0, self.duration_s + 0.5 * dt_s, dt_s)
        pos = np.stack([np.interp(t, self.time_s, self.position_m[:, i]) for i in range(3)], axis=1)
        tw = np.stack([np.interp(t, self.time_s, self.twist[:, i]) for i in range(6)], axis=1)
        q = unwrap_quats(self.quat)  # interpolation must take the short way
        quat = np.stack([np.interp(t, self.time_s, q[:, i]) for i in range(4)], axis=1)
        quat /= np.linalg.norm(quat, axis=1, keepdims=True)
        return t, pos, quat, tw


def tool_axes(quat: np.ndarray) -> np.ndarray:
    """The tool's z axis (world) of each (w, x, y, z) unit quaternion: the third column of its
    rotation matrix."""
    w, x, y, z = np.moveaxis(np.asarray(quat, float), -1, 0)
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=-1)
