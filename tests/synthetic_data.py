"""A small synthetic dataset with the schema of ``tmskills.data`` (for tests, not for science).

Each skill wipes a planar table along a line, circle or figure eight at its own speed and
force. Its power is a smooth causal function of the desired motion: friction work
``mu f_d |v|``, a curvature term ``0.5 |a|`` and the kinetic power ``m v.a`` (m = 8 kg) (negative
when braking), so it lies in about 0 ... 0.3 W.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from tmskills.limits import CONTROL_PERIOD_S as DT_S
from tmskills.skill import Skill

PATTERNS = ("line", "circle", "eight")
DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # tool z axis along world -z: pressing onto the table


def make_skill(
    rng: np.random.Generator, n_steps: int, pattern: str, force_n: float, friction: float, skill_id: str
) -> Skill:
    t = np.arange(n_steps) * DT_S
    amp_m = rng.uniform(0.03, 0.08)
    omega = rng.uniform(0.6, 1.5)  # rad/s: speeds of 0.02 ... 0.12 m/s
    rate = omega * (1.0 - np.exp(-((t / 0.4) ** 2)))  # rad/s, a smooth start from rest
    phase = np.concatenate([[0.0], np.cumsum(rate[1:] * DT_S)])
    path = {
        "line": np.stack([np.sin(phase), 0 * phase], 1),
        "circle": np.stack([np.sin(phase), 1 - np.cos(phase)], 1),
        "eight": np.stack([np.sin(phase), 0.5 * np.sin(2 * phase)], 1),
    }[pattern] * amp_m
    start = np.array([rng.uniform(0.3, 0.6), rng.uniform(-0.2, 0.2), 0.1])
    position = start + np.concatenate([path, np.zeros((n_steps, 1))], axis=1)
    velocity = np.gradient(position, DT_S, axis=0)
    twist = np.concatenate([velocity, np.zeros((n_steps, 3))], axis=1)
    return Skill(
        time_s=t,
        position_m=position,
        quat=np.tile(DOWN, (n_steps, 1)),
        twist=twist,
        force_n=force_n,
        meta={"surface": "planar", "friction": friction, "pattern": pattern, "skill_id": skill_id},
    )


def true_power_w(skill: Skill) -> np.ndarray:
    """The synthetic label: depends on the present and the last few steps only (causal)."""
    v = skill.twist[:, :3]
    a = np.vstack([np.zeros((1, 3)), np.diff(v, axis=0) / DT_S])
    speed = np.linalg.norm(v, axis=1)
    power = (
        skill.meta["friction"] * skill.force_n * speed + 0.5 * np.linalg.norm(a, axis=1) + 8.0 * np.sum(v * a, axis=1)
    )
    power[0] = 0.0
    return power


def skill_rows(skill: Skill, split: str, power_w: np.ndarray) -> pd.DataFrame:
    """The dataset rows of one skill."""
    m = skill.meta
    cols = {
        "skill_id": m["skill_id"],
        "split": split,
        "surface": m["surface"],
        "friction": m["friction"],
        "pattern": m["pattern"],
        "t_s": skill.time_s,
    }
    cols.update({f"xd_{a}": skill.position_m[:, i] for i, a in enumerate("xyz")})
    cols.update({f"qd_{a}": skill.quat[:, i] for i, a in enumerate("wxyz")})
    cols.update({f"vd_{a}": skill.twist[:, i] for i, a in enumerate("xyz")})
    cols.update({f"wd_{a}": skill.twist[:, 3 + i] for i, a in enumerate("xyz")})
    cols.update({"f_d_n": skill.force_n, "power_w": power_w})
    return pd.DataFrame(cols)


def make_frame(
    n_skills: int = 12,
    n_steps: int = 300,
    seed: int = 0,
    splits=("train", "train", "val"),
    noise_w: float = 0.0,
    return_skills: bool = False,
):
    """``n_skills`` skills assigned to ``splits`` in turn; optionally also the Skill objects."""
    rng = np.random.default_rng(seed)
    frames, skills = [], []
    for k in range(n_skills):
        skill = make_skill(
            rng,
            n_steps,
            PATTERNS[k % len(PATTERNS)],
            rng.uniform(2.0, 8.0),
            rng.uniform(0.2, 0.6),
            f"synthetic-{k:03d}",
        )
        power = true_power_w(skill) + noise_w * rng.standard_normal(n_steps)
        frames.append(skill_rows(skill, splits[k % len(splits)], power))
        skills.append(skill)
    frame = pd.concat(frames, ignore_index=True)
    return (frame, skills) if return_skills else frame


def make_force_sweep(
    n_motions: int = 3, forces_n=(2.0, 5.0, 8.0), n_steps: int = 200, seed: int = 0, split: str = "train"
):
    """The same motions pressed with each force: only f_d tells their power apart."""
    rng = np.random.default_rng(seed)
    frames, skills = [], []
    for k in range(n_motions):
        motion = make_skill(rng, n_steps, PATTERNS[k % len(PATTERNS)], 1.0, rng.uniform(0.2, 0.6), "")
        for f in forces_n:
            skill = replace(motion, force_n=f, meta=dict(motion.meta, skill_id=f"sweep-{k}-{f:g}N"))
            frames.append(skill_rows(skill, split, true_power_w(skill)))
            skills.append(skill)
    return pd.concat(frames, ignore_index=True), skills


def save_dataset(frame: pd.DataFrame, out, shard_size: int = 8) -> Path:
    """``frame`` as a complete dataset folder (shards, records, manifest) that loads and verifies.

    Columns the synthetic frame lacks (measured motion, tank account) are zero, the seed is
    the skill's index; the manifest names the synthetic skills' surfaces and frictions.
    """
    from tmskills.data.config import CollectConfig, SurfacePlan
    from tmskills.data.dataset import MANIFEST, encode_shard, shard_name, write_shard
    from tmskills.io import atomic_write_json
    from tmskills.schema import BOOLEAN, COLUMNS, SCHEMA_VERSION

    out = Path(out)
    frame = frame.copy()
    ids = list(pd.unique(frame["skill_id"]))
    frame["seed"] = frame["skill_id"].map({s: i for i, s in enumerate(ids)}).astype("int64")
    for column in COLUMNS:
        if column not in frame.columns:
            frame[column] = False if column in BOOLEAN else 0.0
    frame = frame[list(COLUMNS)]
    records = []
    for index, start in enumerate(range(0, len(ids), shard_size)):
        chunk = ids[start : start + shard_size]
        parts = [frame[frame["skill_id"] == s] for s in chunk]
        records.append(write_shard(out, encode_shard(index, parts, chunk, {}, 0.0, {})))
    config = CollectConfig(
        out=str(out), surfaces={s: SurfacePlan(0, "train_val_test") for s in pd.unique(frame["surface"])}
    )
    atomic_write_json(
        out / MANIFEST,
        {
            "schema_version": SCHEMA_VERSION,
            "config": config.to_dict(),
            "config_hash": config.data_hash(),
            "n_shards": len(records),
            "complete": True,
            "skills_kept": len(ids),
            "skills_rejected": {},
            "shard_sha256": {shard_name(r["shard"]): r.get("sha256") for r in records},
        },
    )
    return out
