"""What to collect: the config (TOML, overridable from the command line) and the job list.

The job list is a pure function of the config, so every worker count, every resumed
run and every machine plans exactly the same skills in the same shards.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tmskills.errors import UserError
from tmskills.limits import (EPISODE_S, FORCE_N, MAX_SKILLS, SPEED_M_S, TANK_ENERGY_J,
                             WIPE_DURATION_S, check_int, check_range)
from tmskills.settings import check_fields, check_table, check_value, in_file, read_toml
from tmskills.skills.patterns import PATTERNS

SPLITS = ("train_val_test", "zeroshot", "train", "val", "test")


@dataclass(frozen=True)
class SurfacePlan:
    skills_per_pattern: int
    split: str
    seed_offset: int = 0   # skill k uses seed + seed_offset + k: each surface planned on its own
    repeats_per_pattern: int | None = None  # skills 0..N-1 repeated at the other frictions (None: all)

    @property
    def repeats(self) -> int:
        """How many skills of each pattern the frictions after the first repeat."""
        if self.repeats_per_pattern is None:
            return self.skills_per_pattern
        return min(self.repeats_per_pattern, self.skills_per_pattern)


@dataclass(frozen=True)
class CollectConfig:
    out: str = "data/default"
    seed: int = 0
    workers: int = 0
    backend: str = "local"        # where shards run: "local" (processes) or "ray" (a cluster)
    shard_size: int = 8
    force_n: tuple[float, float] = (3.0, 8.0)
    speed_m_s: tuple[float, float] = (0.02, 0.08)
    duration_s: tuple[float, float] = (4.0, 8.0)
    tank_energy_j: float = 200.0
    min_contact_ratio: float = 0.9
    scan_noise_m: float = 0.0005
    patterns: tuple[str, ...] = PATTERNS
    frictions: tuple[float, ...] = (0.4, 0.3, 0.5)
    val_fraction: float = 0.15
    test_fraction: float = 0.15
    surfaces: dict[str, SurfacePlan] = field(default_factory=dict)

    def validate(self) -> "CollectConfig":
        """Refuse a config no collection can run: every field's type (as annotated), then its
        range; an empty folder name; a skill outlasting the simulator's episode; more skills
        than :data:`tmskills.limits.MAX_SKILLS`."""
        check_fields(self)
        if not self.out.strip():
            raise UserError("out (--out) is empty; name the dataset folder")
        if not self.surfaces:
            raise UserError("the config names no surfaces")
        bad = sorted(set(self.patterns) - set(PATTERNS))
        if bad:
            raise UserError(f"unknown patterns {bad}; known: {list(PATTERNS)}")
        if not self.frictions:
            raise UserError("frictions: give at least one")
        for mu in self.frictions:
            check_range("frictions (--frictions)", mu, 0.0, 2.0, low_open=True)
        # Skill ids name a friction by two decimals: two values with one name would merge
        # the rows of different executions under one skill_id.
        _unique("patterns", self.patterns)
        _unique("frictions", [f"{mu:.2f}" for mu in self.frictions])
        # A collected skill must press and move (the label is a wipe's demand): f_d, speed > 0.
        for name, (lo, hi), limits, open_low in (("force_n", self.force_n, FORCE_N, True),
                                                 ("speed_m_s", self.speed_m_s, SPEED_M_S, True),
                                                 ("duration_s", self.duration_s, WIPE_DURATION_S, False)):
            check_range(f"{name} (low end)", lo, *limits, low_open=open_low)
            check_range(f"{name} (high end)", hi, lo, limits[1])
        check_int("seed (--seed)", self.seed, 0, 2**31 - 1)
        check_int("workers (--workers)", self.workers, 0, 100_000)  # the backend checks the machine
        check_int("shard_size (--shard-size)", self.shard_size, 1, 10_000)
        check_range("tank_energy_j (--tank-energy)", self.tank_energy_j, *TANK_ENERGY_J, low_open=True,
                    unit="J")
        check_range("min_contact_ratio (--min-contact-ratio)", self.min_contact_ratio, 0.0, 1.0)
        check_range("scan_noise_m", self.scan_noise_m, 0.0, 0.01, unit="m")
        check_range("val_fraction", self.val_fraction, 0.0, 1.0)
        check_range("test_fraction", self.test_fraction, 0.0, 1.0)
        if not self.val_fraction + self.test_fraction < 1:
            raise UserError("val_fraction + test_fraction must be in [0, 1)")
        if self.backend not in ("local", "ray"):
            raise UserError(f"backend must be 'local' or 'ray', got {self.backend!r}")
        for name, plan in self.surfaces.items():
            check_int(f"surface {name}: skills_per_pattern (--skills-per-pattern)",
                      plan.skills_per_pattern, 0, 1_000_000)
            if plan.split not in SPLITS:
                raise UserError(f"surface {name}: split must be one of {SPLITS}")
            check_int(f"surface {name}: seed_offset", plan.seed_offset, 0, 2**31 - 1)
            if plan.repeats_per_pattern is not None:
                check_int(f"surface {name}: repeats_per_pattern", plan.repeats_per_pattern, 0,
                          1_000_000)
        from tmskills.cell.surfaces import SURFACES
        unknown = sorted(set(self.surfaces) - set(SURFACES))
        if unknown:
            raise UserError(f"unknown surfaces {unknown}; known: {sorted(SURFACES)}")
        from tmskills.skills.planner import APPROACH_S
        if self.duration_s[1] + APPROACH_S > EPISODE_S:
            raise UserError(f"duration_s (--duration) reaches {self.duration_s[1]:g} s: with the "
                            f"{APPROACH_S:g} s approach the skill outlasts the simulator's "
                            f"{EPISODE_S:g} s episode and would be cut short; at most "
                            f"{EPISODE_S - APPROACH_S:g} s")
        planned = self.planned_skills()
        if planned > MAX_SKILLS:
            raise UserError(f"the config plans {planned:,} skills, more than the {MAX_SKILLS:,} one "
                            f"collection may (the default dataset plans 2,880); lower "
                            f"skills_per_pattern (--skills-per-pattern) or repeats_per_pattern")
        return self

    def planned_skills(self) -> int:
        """How many skills :func:`jobs_for` plans, counted without planning them."""
        per_friction = sum(plan.skills_per_pattern for plan in self.surfaces.values())
        repeated = sum(plan.repeats for plan in self.surfaces.values())
        return len(self.patterns) * (per_friction + (len(self.frictions) - 1) * repeated)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        for key in ("patterns", "frictions", "force_n", "speed_m_s", "duration_s"):
            d[key] = list(d[key])
        return d

    def data_hash(self) -> str:
        """Hash of everything that shapes the data (not where it goes, nor where it runs)."""
        return config_digest(self.to_dict())


def config_digest(config: dict) -> str:
    """:meth:`CollectConfig.data_hash` of a config as its dict (a manifest's ``config`` block):
    the JSON of every key but where the data goes and where it runs."""
    shaping = {k: v for k, v in config.items() if k not in ("out", "workers", "backend")}
    return hashlib.sha256(json.dumps(shaping, sort_keys=True).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Preset:
    """A ``[presets.NAME]`` table (``--preset NAME``): another folder, other skill counts."""

    out: str | None = None
    skills_per_pattern: dict[str, int] = field(default_factory=dict)   # surface -> count


RANGE = float | tuple[float, float]  # in a file: a fixed value or a [low, high] range
FILE_KEYS = {"force_n": RANGE, "speed_m_s": RANGE, "duration_s": RANGE, "presets": dict[str, Preset]}


def load_config(path: str | Path, *, preset: str | None = None, **overrides) -> CollectConfig:
    """Read the TOML config, apply a preset (e.g. ``quick``), then the overrides (non-None).

    The file, with its preset, must be a valid config on its own: a wrong type, an unknown
    key (at any level) or a value out of range is one line naming the file and the key,
    before any override is applied.
    """
    raw = read_toml(path)
    with in_file(path):
        check_table(raw, CollectConfig, extra=FILE_KEYS)
        from_file = _file_config(raw, preset)
    per_pattern = overrides.pop("skills_per_pattern", None)
    only = overrides.pop("surfaces", None)
    if only is not None:
        _unique("surfaces (--surfaces)", only)
        absent = sorted(set(only) - set(from_file.surfaces))
        if absent:
            raise UserError(f"--surfaces {' '.join(absent)}: not in {path}; it has "
                            f"{', '.join(from_file.surfaces)}")
    surfaces = {name: plan if per_pattern is None else
                dataclasses.replace(plan, skills_per_pattern=per_pattern)
                for name, plan in from_file.surfaces.items() if only is None or name in only}
    changed = {k: v for k, v in overrides.items() if v is not None}
    return dataclasses.replace(from_file, surfaces=surfaces, **_normalised(changed)).validate()


def _file_config(raw: dict, preset: str | None) -> CollectConfig:
    """The config a (type-checked) file and its preset say, validated."""
    raw = dict(raw)
    presets = raw.pop("presets", {})
    if preset is not None and preset not in presets:
        raise UserError(f"no preset {preset!r}; presets: {sorted(presets)}")
    surfaces_raw = {name: dict(entry) for name, entry in raw.pop("surfaces", {}).items()}
    for name, table in presets.items():  # every preset, not only the one chosen
        unknown = sorted(set(table.get("skills_per_pattern", {})) - set(surfaces_raw))
        if unknown:
            raise UserError(f"presets.{name}.skills_per_pattern: no surface {unknown[0]!r} in "
                            f"[surfaces]; it has {', '.join(surfaces_raw)}")
    if preset is not None:
        chosen = presets[preset]
        raw["out"] = chosen.get("out", raw.get("out", CollectConfig.out))
        for name, count in chosen.get("skills_per_pattern", {}).items():
            surfaces_raw[name]["skills_per_pattern"] = count
    surfaces = {name: SurfacePlan(entry.get("skills_per_pattern", 0), entry.get("split", "zeroshot"),
                                  entry.get("seed_offset", 0), entry.get("repeats_per_pattern"))
                for name, entry in surfaces_raw.items()}
    raw.setdefault("patterns", PATTERNS)
    raw.setdefault("frictions", CollectConfig.frictions)
    return CollectConfig(surfaces=surfaces, **_normalised(raw)).validate()


def _normalised(values: dict) -> dict:
    """Values as the config holds them: patterns and frictions as tuples (frictions as floats),
    each range a (low, high) pair of floats (a number means a fixed value)."""
    values = dict(values)
    if "patterns" in values:
        check_value("patterns", values["patterns"], tuple[str, ...])
        values["patterns"] = tuple(values["patterns"])
    if "frictions" in values:  # 1 and 1.0 must hash alike: the data hash is of the JSON
        check_value("frictions (--frictions)", values["frictions"], tuple[float, ...])
        values["frictions"] = tuple(float(mu) for mu in values["frictions"])
    for key in ("force_n", "speed_m_s", "duration_s"):
        if key in values:
            check_value(key, values[key], RANGE)
            value = values[key]
            low, high = (value, value) if isinstance(value, (int, float)) else value
            values[key] = (float(low), float(high))
    return values


@dataclass(frozen=True)
class Job:
    """One skill to plan and execute."""

    skill_id: str
    surface: str
    friction: float
    pattern: str
    seed: int
    split: str
    force_n: float
    speed_m_s: float
    duration_s: float


def jobs_for(config: CollectConfig) -> list[Job]:
    """Every skill of the config, in a fixed order: friction, surface, pattern, index.

    The first friction gets ``skills_per_pattern`` skills of each pattern; every other
    friction repeats the first ``repeats`` of them (same seeds, draws and splits).
    """
    jobs = []
    for i_mu, mu in enumerate(config.frictions):
        for surface, plan in config.surfaces.items():
            for p_index, pattern in enumerate(config.patterns):
                splits = _splits(plan, config, p_index)
                for k in range(plan.skills_per_pattern if i_mu == 0 else plan.repeats):
                    seed = config.seed + plan.seed_offset + k
                    # Same draw at every friction: the friction study repeats the same skills.
                    rng = np.random.default_rng([seed, p_index, 2024])
                    force, speed, duration = (float(rng.uniform(*r)) for r in
                                              (config.force_n, config.speed_m_s, config.duration_s))
                    jobs.append(Job(f"{surface}-mu{mu:.2f}-{pattern}-{seed:05d}", surface, mu,
                                    pattern, seed, splits[k], round(force, 3), round(speed, 4),
                                    round(duration, 2)))
    return jobs


def _splits(plan: SurfacePlan, config: CollectConfig, p_index: int) -> list[str]:
    """Split by skill: a seeded permutation so each pattern is in every split."""
    n = plan.skills_per_pattern
    if plan.split != "train_val_test":
        return [plan.split] * n
    rng = np.random.default_rng([config.seed, p_index])
    order = rng.permutation(n)
    n_val = int(round(config.val_fraction * n))
    n_test = int(round(config.test_fraction * n))
    if n >= 3:
        n_val, n_test = max(n_val, 1), max(n_test, 1)
    labels = ["train"] * n
    for rank, k in enumerate(order):
        labels[k] = "val" if rank < n_val else "test" if rank < n_val + n_test else "train"
    return labels


def _unique(name: str, values) -> None:
    seen = set()
    for v in values:
        if v in seen:
            raise UserError(f"{name}: {v} is given twice; each value names its own skills")
        seen.add(v)
