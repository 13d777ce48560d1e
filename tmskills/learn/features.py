"""What the estimator sees of a skill: time-variant features from x_d and xdot_d, plus f_d.

Paper, Sec. "Energy estimation": the TCN input is the desired trajectory, the output the
power at each control step. We express every feature so that it does not depend on
where, or on how tilted a surface, the skill is performed: in the *start frame*, the
desired tool frame at t = 0 (axes u, v along the tool's x, y; n along the tool axis):

==========  ====================================================  ======
feature     meaning (all in the start frame)                      unit
==========  ====================================================  ======
dp_u..n     x_d(t) - x_d(0): position relative to the skill start  m
v_u..n      desired linear velocity                               m/s
w_u..n      desired angular velocity                              rad/s
axis_u..n   desired tool z axis (the direction f_d presses in)    1
==========  ====================================================  ======

Relative positions give the translation invariance the paper credits for its transfer.
The start frame adds rotation invariance: gravity is compensated outside the tank, so an
inclined plane draws the same power as a level one (measured: 2.044 vs 2.047 J per skill
in the default dataset), and in world axes a 15 degree incline put the tool axis 8
standard deviations outside the curved training set (zero-shot MAPE_sum 220 %, against a few
percent in the start frame). The tool axis is the one part of the orientation that matters to the energy:
the pad is round, so the rotation about the axis does not, while the axis relative to the
start tells how the surface curves under the path. It is free of the q / -q ambiguity.

Time-invariant inputs (``STATIC``) are f_d (N) and, with ``friction_input``, the friction
coefficient mu; they are broadcast over time after the sequence encoder.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from tmskills import schema
from tmskills.cell import linalg
from tmskills.errors import UserError
from tmskills.skill import Skill

FEATURES = ("dp_u", "dp_v", "dp_n", "v_u", "v_v", "v_n", "w_u", "w_v", "w_n", "axis_u", "axis_v", "axis_n")
STATIC = ("f_d_n", "friction")

FRAME_COLUMNS = ("skill_id", *schema.DESIRED)  # the dataset columns the features come from


def static_inputs(friction_input: bool) -> tuple[str, ...]:
    """Names of the time-invariant inputs for a model with or without mu."""
    return STATIC if friction_input else STATIC[:1]


def rotation_matrices(quat: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices of (w, x, y, z) quaternions (columns: the frame's axes)."""
    q = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1),
        ],
        axis=1,
    )


def tool_axes(quat: np.ndarray) -> np.ndarray:
    """(N, 3) tool z axes (third rotation column) of (w, x, y, z) quaternions."""
    w, x, y, z = (quat / np.linalg.norm(quat, axis=1, keepdims=True)).T
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=1)


def trajectory_features(position_m: np.ndarray, quat: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """(N, len(FEATURES)) float32 features of one skill, in the order of ``FEATURES``."""
    start = rotation_matrices(quat[:1])[0]  # world <- start frame; row-vector @ start: world -> start
    world = np.concatenate([position_m - position_m[:1], twist, tool_axes(quat)], axis=1)
    # One (4N, 3) x (3, 3) product; linalg's, not BLAS's, so the inputs are the same on every CPU.
    return linalg.matmul(world.reshape(-1, 3), start).reshape(len(world), -1).astype(np.float32)


@dataclass
class SkillArrays:
    """One skill as the estimator uses it: features, static inputs, optional label, rows."""

    skill_id: str
    time_s: np.ndarray
    features: np.ndarray  # (N, len(FEATURES))
    static: np.ndarray  # (len(static_names),) in the order asked for
    power_w: np.ndarray | None = None
    rows: np.ndarray | None = None  # positions of these samples in the source DataFrame
    # The plan itself (world frame), for a plant layer that needs it (tmskills.learn.plant_layer).
    position_m: np.ndarray | None = None
    quat: np.ndarray | None = None
    twist: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.time_s)


def skill_arrays(skill: Skill, static_names: tuple[str, ...]) -> SkillArrays:
    """Features of a planned :class:`Skill`; mu comes from ``skill.meta["friction"]``."""
    values = {"f_d_n": skill.force_n}
    if "friction" in static_names:
        if "friction" not in skill.meta:
            raise UserError("this estimator takes the friction coefficient as input: set skill.meta['friction']")
        values["friction"] = float(skill.meta["friction"])
    return SkillArrays(
        skill_id=str(skill.meta.get("skill_id", "")),
        time_s=skill.time_s,
        features=trajectory_features(skill.position_m, skill.quat, skill.twist),
        static=np.array([values[n] for n in static_names], dtype=np.float32),
        position_m=skill.position_m,
        quat=skill.quat,
        twist=skill.twist,
    )


def frame_arrays(df: pd.DataFrame, static_names: tuple[str, ...], with_label: bool = False) -> list[SkillArrays]:
    """Split a dataset frame into skills (in order of first appearance), each sorted by time."""
    needed = list(FRAME_COLUMNS) + [n for n in static_names if n not in FRAME_COLUMNS]
    needed += ["power_w"] if with_label else []
    missing = [c for c in needed if c not in df.columns]
    if missing:
        raise UserError(f"dataset is missing columns {missing}")
    pos = df[list(schema.DESIRED_POSITION)].to_numpy(float)
    quat = df[list(schema.DESIRED_QUAT)].to_numpy(float)
    twist = df[list(schema.DESIRED_TWIST)].to_numpy(float)
    t = df["t_s"].to_numpy(float)
    static = df[list(static_names)].to_numpy(np.float32)
    power = df["power_w"].to_numpy(np.float32) if with_label else None
    out = []
    for skill_id, rows in df.groupby("skill_id", sort=False, observed=True).indices.items():
        rows = rows[np.argsort(t[rows], kind="stable")]
        out.append(
            SkillArrays(
                skill_id=str(skill_id),
                time_s=t[rows],
                features=trajectory_features(pos[rows], quat[rows], twist[rows]),
                static=static[rows[0]],
                power_w=None if power is None else power[rows],
                rows=rows,
                position_m=pos[rows],
                quat=quat[rows],
                twist=twist[rows],
            )
        )
    return out
