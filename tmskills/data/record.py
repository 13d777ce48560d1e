"""One executed skill as dataset rows, and back: the planned :class:`Skill` a skill's rows hold."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from tmskills import schema
from tmskills.errors import UserError
from tmskills.execute import Trace
from tmskills.skill import Skill

DRAWS = "draws"  # the optional last column: a varied collection's draws of the skill (JSON)


def trace_to_frame(
    trace: Trace,
    skill: Skill,
    *,
    skill_id: str,
    split: str,
    surface: str,
    friction: float,
    pattern: str,
    seed: int,
    draws: str | None = None,
) -> pd.DataFrame:
    """The rows of one executed skill, in the order of :data:`tmskills.schema.COLUMNS`, then
    ``draws`` (the same JSON string in every row of the skill) when given."""
    n = trace.steps
    cols: dict[str, np.ndarray | object] = {
        "skill_id": skill_id,
        "split": split,
        "surface": surface,
        "friction": float(friction),
        "pattern": pattern,
        "seed": int(seed),
        "t_s": skill.time_s[:n],
        "f_d_n": np.full(n, skill.force_n),
    }
    blocks = (
        (schema.DESIRED_POSITION, skill.position_m),
        (schema.DESIRED_QUAT, skill.quat),
        (schema.DESIRED_TWIST, skill.twist),
        (schema.MEASURED_POSITION, trace.pos),
        (schema.MEASURED_QUAT, trace.quat),
        (schema.MEASURED_TWIST, trace.twist),
        (schema.WRENCH, trace.wrench),
        (schema.CONTROLLER_WRENCH, trace.f_cntr),
    )
    for names, array in blocks:
        for i, name in enumerate(names):
            cols[name] = array[:n, i]
    for name in schema.TANK:
        cols[name] = getattr(trace, name)[:n]
    frame = pd.DataFrame(cols)
    frame["seed"] = frame["seed"].astype("int64")
    if draws is None:
        return frame[list(schema.COLUMNS)]
    frame[DRAWS] = draws
    return frame[[*schema.COLUMNS, DRAWS]]


def skill_of_rows(rows: pd.DataFrame) -> Skill:
    """The planned :class:`Skill` one skill's dataset rows were executed from."""
    rows = rows.sort_values("t_s", kind="stable")
    first = rows.iloc[0]
    return Skill(
        time_s=rows["t_s"].to_numpy(float),
        position_m=rows[list(schema.DESIRED_POSITION)].to_numpy(float),
        quat=rows[list(schema.DESIRED_QUAT)].to_numpy(float),
        twist=rows[list(schema.DESIRED_TWIST)].to_numpy(float),
        force_n=float(first["f_d_n"]),
        meta={k: first[k] for k in ("skill_id", "surface", "friction", "pattern") if k in rows.columns},
    )


def draws_table(frame: pd.DataFrame) -> pd.DataFrame:
    """One row per skill of a varied dataset (index ``skill_id``): its draws as columns.

    The procedural surface's draws as ``surface_KEY`` (``surface_family``, ``surface_tilt_deg``,
    ...; empty for a registered surface), the plant's as ``KEY`` (``tool_mass_kg``,
    ``ft_bias_n``, ...), per-joint values as ``KEY_j1`` ... ``KEY_j7`` (empty when not drawn).
    """
    if DRAWS not in frame.columns:
        raise UserError(
            'the dataset records no draws (collected without variety: dynamics "none" and no [procedural] table)'
        )
    rows = []
    for skill_id, text in frame.groupby("skill_id", sort=False)[DRAWS].first().items():
        draws, row = json.loads(text), {"skill_id": skill_id}
        for key, value in (draws.get("surface") or {}).items():
            row[f"surface_{key}"] = value
        for key, value in (draws.get("dynamics") or {}).items():
            if isinstance(value, list):
                row.update({f"{key}_j{i + 1}": v for i, v in enumerate(value)})
            else:
                row[key] = value
        rows.append(row)
    return pd.DataFrame(rows).set_index("skill_id")
