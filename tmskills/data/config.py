"""What to collect: the config (TOML, overridable from the command line) and the job list.

The job list is a pure function of the config, so every worker count, every resumed
run and every machine plans exactly the same skills in the same shards.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tmskills.errors import UserError
from tmskills.limits import (
    EPISODE_S,
    FORCE_N,
    MAX_SKILLS,
    SPEED_M_S,
    TANK_ENERGY_J,
    WIPE_DURATION_S,
    check_int,
    check_range,
)
from tmskills.settings import check_fields, check_table, check_value, in_file, read_toml
from tmskills.skills.patterns import PATTERNS

if TYPE_CHECKING:
    from tmskills.cell.variety import Dynamics

SPLITS = ("train_val_test", "zeroshot", "train", "val", "test")


@dataclass(frozen=True)
class SurfacePlan:
    skills_per_pattern: int
    split: str
    seed_offset: int = 0  # skill k uses seed + seed_offset + k: each surface planned on its own
    repeats_per_pattern: int | None = None  # skills 0..N-1 repeated at the other frictions (None: all)

    @property
    def repeats(self) -> int:
        """How many skills of each pattern the frictions after the first repeat."""
        if self.repeats_per_pattern is None:
            return self.skills_per_pattern
        return min(self.repeats_per_pattern, self.skills_per_pattern)


@dataclass(frozen=True)
class ProceduralPlan:
    """A ``[procedural.NAME]`` table: ``count`` procedural surfaces of each family
    (:mod:`tmskills.cell.procedural`; seeds ``first_seed`` on), each with its own skills.

    It becomes one :class:`SurfacePlan` per surface (named ``FAMILY-SEED``), in the order of
    ``families`` then seeds. Surface ``i`` of the table plans its skills from seed
    ``seed + seed_offset + i * skills_per_pattern``, so no two surfaces share a plan.
    ``split = "train_val_test"`` splits whole surfaces (``val_fraction``, ``test_fraction``):
    a validation or test surface is never trained on.
    """

    families: tuple[str, ...] = ("waves", "bumps")
    count: int = 0
    first_seed: int = 0
    skills_per_pattern: int = 2
    repeats_per_pattern: int | None = None
    split: str = "train_val_test"
    seed_offset: int = 0


@dataclass(frozen=True)
class CollectConfig:
    out: str = "data/default"
    seed: int = 0
    workers: int = 0
    backend: str = "local"  # where shards run: "local" (processes) or "ray" (a cluster)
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
    # Variety (docs/data.md): robot and tool dynamics drawn per skill ("none" or "published",
    # the ranges of tmskills.cell.variety), and the procedural surface tables the surfaces
    # above were expanded from (procedural_surfaces). Neither is in the data hash while off.
    dynamics: str = "none"
    procedural: dict[str, ProceduralPlan] = field(default_factory=dict)

    @property
    def varied(self) -> bool:
        """Whether the skills record their draws (a ``draws`` column): dynamics drawn, or a
        procedural surface among the surfaces."""
        from tmskills.cell.procedural import is_procedural

        return self.dynamics != "none" or any(is_procedural(name) for name in self.surfaces)

    def validate(self) -> CollectConfig:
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
        for name, (lo, hi), limits, open_low in (
            ("force_n", self.force_n, FORCE_N, True),
            ("speed_m_s", self.speed_m_s, SPEED_M_S, True),
            ("duration_s", self.duration_s, WIPE_DURATION_S, False),
        ):
            check_range(f"{name} (low end)", lo, *limits, low_open=open_low)
            check_range(f"{name} (high end)", hi, lo, limits[1])
        check_int("seed (--seed)", self.seed, 0, 2**31 - 1)
        check_int("workers (--workers)", self.workers, 0, 100_000)  # the backend checks the machine
        check_int("shard_size (--shard-size)", self.shard_size, 1, 10_000)
        check_range("tank_energy_j (--tank-energy)", self.tank_energy_j, *TANK_ENERGY_J, low_open=True, unit="J")
        check_range("min_contact_ratio (--min-contact-ratio)", self.min_contact_ratio, 0.0, 1.0)
        check_range("scan_noise_m", self.scan_noise_m, 0.0, 0.01, unit="m")
        check_range("val_fraction", self.val_fraction, 0.0, 1.0)
        check_range("test_fraction", self.test_fraction, 0.0, 1.0)
        if not self.val_fraction + self.test_fraction < 1:
            raise UserError("val_fraction + test_fraction must be in [0, 1)")
        if self.backend not in ("local", "ray"):
            raise UserError(f"backend must be 'local' or 'ray', got {self.backend!r}")
        for name, plan in self.surfaces.items():
            check_int(
                f"surface {name}: skills_per_pattern (--skills-per-pattern)", plan.skills_per_pattern, 0, 1_000_000
            )
            if plan.split not in SPLITS:
                raise UserError(f"surface {name}: split must be one of {SPLITS}")
            check_int(f"surface {name}: seed_offset", plan.seed_offset, 0, 2**31 - 1)
            if plan.repeats_per_pattern is not None:
                check_int(f"surface {name}: repeats_per_pattern", plan.repeats_per_pattern, 0, 1_000_000)
        from tmskills.cell.variety import DYNAMICS_CHOICES

        if self.dynamics not in DYNAMICS_CHOICES:
            raise UserError(f"dynamics must be one of {list(DYNAMICS_CHOICES)}, got {self.dynamics!r}")
        for name, table in self.procedural.items():
            _check_procedural(name, table)
        from tmskills.cell.surfaces import SURFACES, surface_exists

        unknown = sorted(name for name in self.surfaces if not surface_exists(name))
        if unknown:
            raise UserError(
                f"unknown surfaces {unknown}; known: {sorted(SURFACES)}, or procedural "
                f"ones named FAMILY-SEED ([procedural] tables)"
            )
        from tmskills.skills.planner import APPROACH_S

        if self.duration_s[1] + APPROACH_S > EPISODE_S:
            raise UserError(
                f"duration_s (--duration) reaches {self.duration_s[1]:g} s: with the "
                f"{APPROACH_S:g} s approach the skill outlasts the simulator's "
                f"{EPISODE_S:g} s episode and would be cut short; at most "
                f"{EPISODE_S - APPROACH_S:g} s"
            )
        planned = self.planned_skills()
        if planned > MAX_SKILLS:
            raise UserError(
                f"the config plans {planned:,} skills, more than the {MAX_SKILLS:,} one "
                f"collection may (the default dataset plans 2,880); lower "
                f"skills_per_pattern (--skills-per-pattern) or repeats_per_pattern"
            )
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
        # Variety off: the dict (and so the data hash) of a config without it is as it always was.
        if d["dynamics"] == "none":
            del d["dynamics"]
        # A table that draws no surface shapes nothing (`--preset paper`'s count = 0).
        d["procedural"] = {name: t for name, t in d["procedural"].items() if t["count"] > 0}
        if not d["procedural"]:
            del d["procedural"]
        else:
            for table in d["procedural"].values():
                table["families"] = list(table["families"])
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
    skills_per_pattern: dict[str, int] = field(default_factory=dict)  # surface -> count
    repeats_per_pattern: dict[str, int] = field(default_factory=dict)  # surface -> repeats
    # [procedural.NAME] table -> its keys to change (count, skills_per_pattern, repeats_per_pattern)
    procedural: dict[str, dict[str, int]] = field(default_factory=dict)
    # Shorter runs for a smoke test (a robot collection's quick preset): other patterns, durations.
    patterns: tuple[str, ...] | None = None
    duration_s: float | tuple[float, float] | None = None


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
            raise UserError(f"--surfaces {' '.join(absent)}: not in {path}; it has {', '.join(from_file.surfaces)}")
    surfaces = {
        name: plan if per_pattern is None else dataclasses.replace(plan, skills_per_pattern=per_pattern)
        for name, plan in from_file.surfaces.items()
        if only is None or name in only
    }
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
        for key in ("skills_per_pattern", "repeats_per_pattern"):
            unknown = sorted(set(table.get(key, {})) - set(surfaces_raw))
            if unknown:
                raise UserError(
                    f"presets.{name}.{key}: no surface {unknown[0]!r} in [surfaces]; it has {', '.join(surfaces_raw)}"
                )
    procedural_raw = {name: dict(entry) for name, entry in raw.pop("procedural", {}).items()}
    for name, table in presets.items():
        for key, changes in table.get("procedural", {}).items():
            if key not in procedural_raw:
                raise UserError(
                    f"presets.{name}.procedural: no table {key!r} in [procedural]; it has "
                    f"{', '.join(procedural_raw) or 'none'}"
                )
            bad = sorted(set(changes) - PRESET_PROCEDURAL_KEYS)
            if bad:
                raise UserError(
                    f"presets.{name}.procedural.{key}: {bad[0]} cannot be changed by a "
                    f"preset; it may change {', '.join(sorted(PRESET_PROCEDURAL_KEYS))}"
                )
    if preset is not None:
        chosen = presets[preset]
        raw["out"] = chosen.get("out", raw.get("out", CollectConfig.out))
        for name, count in chosen.get("skills_per_pattern", {}).items():
            surfaces_raw[name]["skills_per_pattern"] = count
        for name, count in chosen.get("repeats_per_pattern", {}).items():
            surfaces_raw[name]["repeats_per_pattern"] = count
        for name, changes in chosen.get("procedural", {}).items():
            procedural_raw[name].update(changes)
        for key in ("patterns", "duration_s"):
            if key in chosen:
                raw[key] = chosen[key]
    surfaces = {
        name: SurfacePlan(
            entry.get("skills_per_pattern", 0),
            entry.get("split", "zeroshot"),
            entry.get("seed_offset", 0),
            entry.get("repeats_per_pattern"),
        )
        for name, entry in surfaces_raw.items()
    }
    procedural = {
        name: ProceduralPlan(**{**entry, "families": tuple(entry.get("families", ProceduralPlan.families))})
        for name, entry in procedural_raw.items()
    }
    for name, table in procedural.items():
        _check_procedural(name, table)
    for name, plan in procedural_surfaces(
        procedural,
        raw.get("seed", CollectConfig.seed),
        raw.get("val_fraction", CollectConfig.val_fraction),
        raw.get("test_fraction", CollectConfig.test_fraction),
    ).items():
        if name in surfaces:
            raise UserError(f"surface {name} is in [surfaces] and drawn by a [procedural] table; name it once")
        surfaces[name] = plan
    raw.setdefault("patterns", PATTERNS)
    raw.setdefault("frictions", CollectConfig.frictions)
    return CollectConfig(surfaces=surfaces, procedural=procedural, **_normalised(raw)).validate()


PRESET_PROCEDURAL_KEYS = {"count", "skills_per_pattern", "repeats_per_pattern"}


def _check_procedural(name: str, table: ProceduralPlan) -> None:
    from tmskills.cell.procedural import FAMILIES

    where = f"procedural.{name}"
    check_fields(table, where)
    if not table.families:
        raise UserError(f"{where}.families: give at least one of {list(FAMILIES)}")
    bad = sorted(set(table.families) - set(FAMILIES))
    if bad:
        raise UserError(f"{where}.families: unknown family {bad[0]!r}; known: {list(FAMILIES)}")
    _unique(f"{where}.families", table.families)
    check_int(f"{where}.count", table.count, 0, 10_000)
    check_int(f"{where}.first_seed", table.first_seed, 0, 10**9 - 10_001)
    check_int(f"{where}.skills_per_pattern", table.skills_per_pattern, 0, 1_000_000)
    if table.repeats_per_pattern is not None:
        check_int(f"{where}.repeats_per_pattern", table.repeats_per_pattern, 0, 1_000_000)
    if table.split not in SPLITS:
        raise UserError(f"{where}.split must be one of {SPLITS}")
    check_int(f"{where}.seed_offset", table.seed_offset, 0, 2**31 - 1)


def procedural_surfaces(
    tables: dict[str, ProceduralPlan], seed: int, val_fraction: float, test_fraction: float
) -> dict[str, SurfacePlan]:
    """The surfaces (name -> plan) the ``[procedural]`` tables draw, in table order.

    A ``train_val_test`` table splits its surfaces by a permutation seeded by ``seed`` and the
    table's first seed: ``val_fraction`` of them (at least one of three or more) feed ``val``,
    ``test_fraction`` ``test``, the rest ``train``.
    """
    from tmskills.cell.procedural import surface_name

    plans = {}
    for table in tables.values():
        names = [surface_name(f, table.first_seed + k) for f in table.families for k in range(table.count)]
        splits = [table.split] * len(names)
        if table.split == "train_val_test":
            n = len(names)
            order = np.random.default_rng([seed, table.first_seed, 36]).permutation(n)
            n_val, n_test = int(round(val_fraction * n)), int(round(test_fraction * n))
            if n >= 3:
                n_val, n_test = max(n_val, 1), max(n_test, 1)
            for rank, i in enumerate(order):
                splits[i] = "val" if rank < n_val else "test" if rank < n_val + n_test else "train"
        for i, (name, split) in enumerate(zip(names, splits)):
            plans[name] = SurfacePlan(
                table.skills_per_pattern,
                split,
                table.seed_offset + i * table.skills_per_pattern,
                table.repeats_per_pattern,
            )
    return plans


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
    dynamics: Dynamics | None = None  # the skill's plant, when the config draws them


def jobs_for(config: CollectConfig) -> list[Job]:
    """Every skill of the config, in a fixed order: friction, surface, pattern, index.

    The first friction gets ``skills_per_pattern`` skills of each pattern; every other
    friction repeats the first ``repeats`` of them (same seeds, draws and splits). With
    ``dynamics`` on, each skill also draws its plant (:func:`tmskills.cell.variety.draw_dynamics`)
    from its own stream, the same at every friction; the other draws are those without it.
    """
    draw: Callable[[np.random.Generator], Dynamics] | None = None
    if config.dynamics != "none":
        from tmskills.cell.variety import draw_dynamics as draw
    jobs = []
    for i_mu, mu in enumerate(config.frictions):
        for surface, plan in config.surfaces.items():
            for p_index, pattern in enumerate(config.patterns):
                splits = _splits(plan, config, p_index)
                for k in range(plan.skills_per_pattern if i_mu == 0 else plan.repeats):
                    seed = config.seed + plan.seed_offset + k
                    # Same draw at every friction: the friction study repeats the same skills.
                    rng = np.random.default_rng([seed, p_index, 2024])
                    force, speed, duration = (
                        float(rng.uniform(*r)) for r in (config.force_n, config.speed_m_s, config.duration_s)
                    )
                    dynamics = None if draw is None else draw(np.random.default_rng([seed, p_index, 2024, 1]))
                    jobs.append(
                        Job(
                            f"{surface}-mu{mu:.2f}-{pattern}-{seed:05d}",
                            surface,
                            mu,
                            pattern,
                            seed,
                            splits[k],
                            round(force, 3),
                            round(speed, 4),
                            round(duration, 2),
                            dynamics,
                        )
                    )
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
