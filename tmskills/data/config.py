"""What to collect: the config (TOML, overridable from the command line) and the job list.

The job list is a pure function of the config, so every worker count, every resumed
run and every machine plans exactly the same skills in the same shards.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from tmskills.errors import UserError
from tmskills.limits import FORCE_N, SPEED_M_S, WIPE_DURATION_S, check_int, check_range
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
        check_range("tank_energy_j (--tank-energy)", self.tank_energy_j, 0.0, None, low_open=True,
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
        return self

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        for key in ("patterns", "frictions", "force_n", "speed_m_s", "duration_s"):
            d[key] = list(d[key])
        return d

    def data_hash(self) -> str:
        """Hash of everything that shapes the data (not where it goes, nor where it runs)."""
        d = self.to_dict()
        d.pop("out"), d.pop("workers"), d.pop("backend")
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def load_config(path: str | Path, *, preset: str | None = None, **overrides) -> CollectConfig:
    """Read the TOML config, apply a preset (e.g. ``quick``), then the overrides (non-None)."""
    try:
        raw = tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise UserError(f"config file {path} not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: not valid TOML ({exc})") from None
    presets = raw.pop("presets", {})
    if preset is not None and preset not in presets:
        raise UserError(f"{path}: no preset {preset!r}; presets: {sorted(presets)}")
    surfaces_raw = raw.pop("surfaces", {})
    known = {f.name for f in dataclasses.fields(CollectConfig)}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise UserError(f"{path}: unknown keys {unknown}")
    if preset is not None:
        chosen = presets[preset]
        raw["out"] = chosen.get("out", raw.get("out"))
        for name, count in chosen.get("skills_per_pattern", {}).items():
            surfaces_raw.setdefault(name, {})["skills_per_pattern"] = count
    per_pattern = overrides.pop("skills_per_pattern", None)
    only = overrides.pop("surfaces", None)
    if only is not None:
        _unique("surfaces (--surfaces)", only)
        absent = sorted(set(only) - set(surfaces_raw))
        if absent:
            raise UserError(f"--surfaces {' '.join(absent)}: not in {path}; it has "
                            f"{', '.join(surfaces_raw)}")
    surfaces = {}
    for name, entry in surfaces_raw.items():
        if only is not None and name not in only:
            continue
        count = per_pattern if per_pattern is not None else entry.get("skills_per_pattern", 0)
        count = check_int(f"surface {name}: skills_per_pattern (--skills-per-pattern)", count, 0,
                          1_000_000)
        repeats = entry.get("repeats_per_pattern")
        surfaces[name] = SurfacePlan(count, entry.get("split", "zeroshot"),
                                     check_int(f"surface {name}: seed_offset",
                                               entry.get("seed_offset", 0), 0, 2**31 - 1),
                                     None if repeats is None else
                                     check_int(f"surface {name}: repeats_per_pattern", repeats, 0,
                                               1_000_000))
    raw.update({k: v for k, v in overrides.items() if v is not None})
    raw["patterns"] = tuple(raw.get("patterns", PATTERNS))
    raw["frictions"] = tuple(check_range("frictions (--frictions)", mu, 0.0, 2.0, low_open=True)
                             for mu in raw.get("frictions", CollectConfig.frictions))
    for key in ("force_n", "speed_m_s", "duration_s"):
        if key in raw:
            raw[key] = _as_range(key, raw[key])
    return CollectConfig(surfaces=surfaces, **raw).validate()


def _as_range(key: str, value) -> tuple[float, float]:
    """A number means a fixed value; a two-element list a uniform range."""
    if isinstance(value, (int, float)):
        return (float(value), float(value))
    if isinstance(value, (list, tuple)) and len(value) == 2:
        return (float(value[0]), float(value[1]))
    raise UserError(f"{key} must be a number or a [low, high] pair, got {value!r}")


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
