"""A planned tactile skill: the desired motion and force the controller tracks.

Plain data (numpy arrays), so every layer above the environment can build, save and
load skills without depending on how they were planned.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tmskills.cell.geometry import unwrap_quats


@dataclass
class Skill:
    """Desired trajectory of the tool centre point (the pad face), sampled at the control rate.

    Frames: world = robot base. The tool's z axis points into the surface (along the
    inward normal), so ``force_n`` > 0 presses the pad onto the surface.

    Attributes:
        time_s: (N,) strictly increasing sample times, starting at 0.
        position_m: (N, 3) desired pad-face position x_d.
        quat: (N, 4) desired tool orientation (w, x, y, z).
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
        self.time_s = np.asarray(self.time_s, dtype=float)
        self.position_m = np.asarray(self.position_m, dtype=float)
        self.quat = np.asarray(self.quat, dtype=float)
        self.twist = np.asarray(self.twist, dtype=float)
        self.force_n = float(self.force_n)
        n = len(self.time_s)
        for name, arr, width in (("position_m", self.position_m, 3), ("quat", self.quat, 4),
                                 ("twist", self.twist, 6)):
            if arr.shape != (n, width):
                raise ValueError(f"skill {name} must have shape ({n}, {width}), got {arr.shape}")

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1])

    @property
    def dt_s(self) -> float:
        return float(self.time_s[1] - self.time_s[0]) if len(self.time_s) > 1 else 0.0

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
