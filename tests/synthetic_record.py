"""A small synthetic robot record: what ``tmskills franka --record`` writes, for tests.

The skills are :mod:`synthetic_data`'s, on surface ``robot`` at one friction, their power
``gain`` times the synthetic label (another plant draws more: franky-sim's FR3 drew 1.51x the
simulator's energy on the same plans). The manifest is a record's (``source: franka``, one run
per skill, no collection config); ``plan_identity=False`` leaves the runs without the plan
identity (pattern, seed, f_d, speed, duration, CSV sha256), as older records are (``load_dataset``
warns for them).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
from synthetic_data import DT_S, make_frame, save_dataset

from tmskills.data.dataset import MANIFEST


def make_record_frame(
    n_skills: int = 12,
    n_steps: int = 150,
    seed: int = 7,
    splits=("train", "test", "train", "val"),
    gain: float = 1.5,
    friction: float = 0.4,
    plant: dict | None = None,
):
    """``plant`` instead of ``gain``: a plant that differs in shape too, the label
    ``friction_gain * mu f_d |v| + 0.5 |a| + mass_kg v.a + idle_w`` (synthetic_data's with
    friction_gain 1, mass_kg 8, idle_w 0), e.g. ``{"friction_gain": 1.5, "mass_kg": 12.0,
    "idle_w": 0.05}`` (docs/estimator.md's measurement of what fine-tuning adapts)."""
    frame = make_frame(n_skills, n_steps, seed=seed, splits=splits)
    frame["skill_id"] = frame["skill_id"].str.replace("synthetic", "franka", regex=False)
    frame = frame.assign(surface="robot", friction=friction)
    if plant is None:
        frame["power_w"] = gain * frame["power_w"]
        return frame
    parts = []
    for _, rows in frame.groupby("skill_id", sort=False):
        v = rows[["vd_x", "vd_y", "vd_z"]].to_numpy()
        a = np.vstack([np.zeros((1, 3)), np.diff(v, axis=0) / DT_S])
        power = (
            plant.get("friction_gain", 1.0) * friction * rows["f_d_n"].to_numpy() * np.linalg.norm(v, axis=1)
            + 0.5 * np.linalg.norm(a, axis=1)
            + plant.get("mass_kg", 8.0) * np.sum(v * a, axis=1)
            + plant.get("idle_w", 0.0)
        )
        power[0] = 0.0
        parts.append(rows.assign(power_w=power))
    return pd.concat(parts, ignore_index=True)


def save_record(frame, out, *, plan_identity: bool = False) -> Path:
    """``frame`` as a robot record folder that ``load_dataset`` verifies (one shard per run)."""
    out = save_dataset(frame, out, shard_size=1)
    manifest = json.loads((out / MANIFEST).read_text())
    skills = frame.drop_duplicates("skill_id")
    runs = []
    for _, row in skills.iterrows():
        run = {
            "skill_id": row["skill_id"],
            "split": row["split"],
            "steps": int((frame["skill_id"] == row["skill_id"]).sum()),
            "fault": None,
            "source": {"host": "franky-sim"},
        }
        if plan_identity:
            run["plan"] = {"pattern": row["pattern"], "seed": 0, "f_d_n": float(row["f_d_n"])}
        runs.append(run)
    splits = {s: int(n) for s, n in skills["split"].value_counts().items()}
    manifest = {k: v for k, v in manifest.items() if k not in ("config", "config_hash")}
    manifest.update(
        source="franka",
        splits=splits,
        runs=runs,
        skills_planned=len(runs),
        shards_done=list(range(manifest["n_shards"])),
        contact_hours=0.0,
    )
    (out / MANIFEST).write_text(json.dumps(manifest))
    return out


def record_ids(frame, split: str) -> list[str]:
    return list(np.unique(frame.loc[frame["split"] == split, "skill_id"]))


def train_tiny_model(out):
    """A tiny TCN trained one epoch in "simulation" (the synthetic plant at mu = 0.4, its
    training friction): the base model the robot-data tests adapt and score."""
    from synthetic_data import make_frame

    from tmskills.learn import TrainConfig, train

    cfg = TrainConfig(epochs=1, batch_size=32, lr=1e-3, device="cpu", filters=16, decoder_hidden=16)
    train(make_frame(6, 150).assign(friction=0.4), cfg, out_dir=out, progress=False)
    return out
