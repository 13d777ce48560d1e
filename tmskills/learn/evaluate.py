"""Evaluation against the expert estimate: the paper's test table, zero-shot transfer to new
surfaces, friction transfer and fine-tuning (``tmskills evaluate``).

Sets (all at the main friction mu = 0.4 unless noted; :func:`select`):

* ``test``: curved surface, split "test" (paper, "Performance Evaluation on Test Set");
* ``planar`` / ``inclined``: split "zeroshot" (paper, "Transferable Test in Zero-Shot Setup");
* ``planar_hfield`` / ``inclined_hfield``: the same zero-shot plans on the two patches compiled
  to a height field, the curved surface's contact model (:mod:`tmskills.cell.surfaces`): the
  new geometry without MuJoCo's box-versus-height-field difference in contact energy;
* ``friction``: the curved test skills repeated at every other mu of the dataset;
* ``finetuned``: planar / inclined after :func:`tmskills.learn.finetune.finetune` on K of
  their skills, evaluated on the others (beside the pretrained model on the same others, and
  the pretrained model times one scale fitted on the K skills' energies: how much of the
  transfer error a single factor removes, i.e. how much of it is a bias).

Any other test or zero-shot split of the dataset is a set of its own (:func:`dataset_sets`): a
robot record's test runs (surface ``robot``, split "test") are ``robot-test``, scored like the
others at the friction(s) they were recorded at (one set per friction: ``robot-test-mu0.5``).
With ``finetune_k``, a test set of that kind is fine-tuned on K skills of the same surface's
"train" split (a robot record's train runs) and scored on all of its skills; a zero-shot one
on K of its own skills and scored on the rest. A dataset with nothing to score is refused.

Metrics are those of :mod:`tmskills.learn.metrics`; the expert's budget is
:func:`tmskills.expert.expert_energy_j` with the skill's own mu (the expert knows it).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from tmskills.data.record import skill_of_rows
from tmskills.errors import UserError
from tmskills.expert import expert_energy_j, expert_power_w
from tmskills.io import atomic_write, atomic_write_text
from tmskills.learn.checkpoint import model_file
from tmskills.learn.estimator import EnergyEstimator
from tmskills.learn.finetune import FinetuneConfig, finetune, pick_skills
from tmskills.learn.metrics import mape_sum_pct, mean_std, skill_metrics

MAIN_FRICTION = 0.4
ZERO_SHOT = ("planar", "inclined", "planar_hfield", "inclined_hfield")
SETS = {"test": ("curved", "test"), **{name: (name, "zeroshot") for name in ZERO_SHOT}}
METRICS = ("mse_w2", "mse_encoded", "mape", "mape_active", "mape_sum")
# The paper's figures (%), for the column beside ours.
PAPER = {
    "test": {"model": {"mape": 7.93, "mape_sum": 2.28}, "expert": {"mape_sum": 116.0}},
    "planar": {"model": {"mape": 14.98, "mape_sum": 11.57}},
    "inclined": {"model": {"mape": 11.48, "mape_sum": 9.53}},
}


def load_estimator(path) -> EnergyEstimator:
    """An estimator from a run folder (its ``model.pt``) or from a checkpoint file."""
    return EnergyEstimator.load(model_file(path))


def load_baselines(runs, model_kind: str) -> dict[str, EnergyEstimator]:
    """More estimators to score beside the model, named by their kind (``lstm``, ``gru``).

    A baseline of the model's own kind (e.g. the paper preset's TCN), or a second one of a
    kind, goes by its folder's name instead.
    """
    baselines = {}
    for run in runs:
        est = load_estimator(run)
        kind = est.model.cfg.kind
        clash = kind in baselines or kind == model_kind
        baselines[Path(run).name if clash else kind] = est
    return baselines


SCORED_SPLITS = ("test", "zeroshot")  # never a split a model trains or stops early on
_FAMILIES = ("waves", "bumps", "ridges")  # tmskills.cell.procedural.FAMILIES: surfaces FAMILY-SEED
_PROCEDURAL = rf"^({'|'.join(_FAMILIES)})-\d{{4,9}}$"


def select(df: pd.DataFrame, name: str, friction: float = MAIN_FRICTION) -> pd.DataFrame:
    """The rows of evaluation set ``name`` (a key of ``SETS``) at ``friction``."""
    surface, split = SETS[name]
    return _rows_of(df, surface, split, friction)


def _rows_of(df: pd.DataFrame, surface: str, split: str, friction: float) -> pd.DataFrame:
    """The rows of ``surface`` (or of every procedural surface of family ``surface``)."""
    keep = (df["split"] == split) & np.isclose(df["friction"], friction)
    keep &= (df["surface"] == surface) if surface not in _FAMILIES else (_groups(df["surface"]) == surface)
    return df[keep]


def _groups(surfaces: pd.Series) -> pd.Series:
    """A surface's group: its family for a procedural surface (``waves-0012`` -> ``waves``),
    itself otherwise."""
    family = surfaces.astype(str).str.extract(_PROCEDURAL, expand=False)
    return family.fillna(surfaces.astype(str))


def dataset_sets(df: pd.DataFrame) -> dict[str, tuple[str, str, float]]:
    """The test and zero-shot sets of ``df`` beyond the paper's (``SETS``): name -> (surface,
    split, friction), one per surface, split and friction the data holds, in sorted order.

    ``robot-test`` for a robot record's test runs at one friction; with several frictions each
    is its own set (``robot-test-mu0.5``). Procedural surfaces are grouped by family
    (``ridges-zeroshot``: every ``ridges-NNNN`` surface's zero-shot skills). Pairs of ``SETS``
    (the curved test split, the four zero-shot patches) are left out: they are the paper's
    tables and the friction transfer.
    """
    known = set(SETS.values())
    scored = df[df["split"].isin(SCORED_SPLITS)]
    scored = scored.assign(group=_groups(scored["surface"]))
    pairs = scored[["group", "split"]].drop_duplicates()
    out = {}
    for surface, split in sorted(map(tuple, pairs.to_numpy())):
        if (surface, split) in known:
            continue
        part = scored[(scored["group"] == surface) & (scored["split"] == split)]
        frictions = sorted(set(np.round(part["friction"].to_numpy(float), 6)))
        for mu in frictions:
            name = f"{surface}-{split}" + (f"-mu{mu:g}" if len(frictions) > 1 else "")
            out[name] = (str(surface), str(split), float(mu))
    return out


def per_skill(estimator: EnergyEstimator, df: pd.DataFrame) -> pd.DataFrame:
    """One row per skill: every metric of the model, and the expert's budget and MAPE_sum."""
    pred = estimator.predict_power_frame(df)
    bad = df.loc[~np.isfinite(pred.to_numpy(float)), "skill_id"].unique()
    if len(bad):  # no table of nulls: a model that cannot predict these skills is refused
        raise UserError(
            f"the model predicts NaN or inf power for {len(bad)} skill(s) (e.g. "
            f"{', '.join(map(str, bad[:3]))}); its weights or scaler are unusable"
        )
    out = []
    for skill_id, rows in df.groupby("skill_id", sort=False, observed=True):
        rows = rows.sort_values("t_s", kind="stable")
        skill = skill_of_rows(rows)
        m = skill_metrics(
            pred.loc[rows.index].to_numpy(), rows["power_w"].to_numpy(float), skill.time_s, estimator.scaler
        )
        expert_j = expert_energy_j(skill, float(rows["friction"].iloc[0]))
        out.append(
            {
                "skill_id": str(skill_id),
                "surface": rows["surface"].iloc[0],
                "friction": float(rows["friction"].iloc[0]),
                "pattern": rows["pattern"].iloc[0],
                "n_steps": len(rows),
                **m,
                "energy_expert_j": expert_j,
                "expert_mape_sum": mape_sum_pct(expert_j, m["energy_true_j"]),
            }
        )
    return pd.DataFrame(out)


def summarise(skills: pd.DataFrame) -> dict:
    """``{"model": {metric: {"mean", "std"}}, "expert": {"mape_sum": ...}, "n_skills": N}``."""
    return {
        "model": {k: mean_std(skills[k]) for k in METRICS},
        "expert": {"mape_sum": mean_std(skills["expert_mape_sum"])},
        "n_skills": int(len(skills)),
    }


def evaluate(
    estimator: EnergyEstimator,
    df: pd.DataFrame,
    *,
    baselines: dict[str, EnergyEstimator] | None = None,
    friction_model: EnergyEstimator | None = None,
    finetune_k: int = 0,
    finetune_config: FinetuneConfig | None = None,
    finetune_on_train: bool = True,
) -> tuple[dict, pd.DataFrame]:
    """All results (the JSON object) and every per-skill row behind them (the CSV).

    ``finetune_on_train``: fine-tune a set of the data's own test split on its surface's train
    skills (a robot record's; ``tmskills evaluate`` passes it for records only, since a
    collection's train skills are what the model was trained on)."""
    bad = df.loc[~np.isfinite(df["power_w"].to_numpy(float)), "skill_id"].unique()
    if len(bad):  # a skill without a label cannot be scored, and must not vanish from the count
        raise UserError(
            f"{len(bad)} skill(s) have NaN or inf power labels (e.g. "
            f"{', '.join(map(str, bad[:3]))}); the dataset is damaged"
        )
    curved = df[(df["surface"] == "curved") & (df["split"] == "test")]
    if friction_model is not None and not (set(curved["friction"].round(6)) - {MAIN_FRICTION}):
        raise UserError(
            "--friction-model is scored on the curved test skills repeated at another "
            "friction, and the data has none (a robot record holds one friction): "
            "drop --friction-model, or give a dataset with friction repeats"
        )
    results: dict = {"paper": PAPER, "model_kind": estimator.model.cfg.kind}
    rows = []

    def score(est, sub, set_name, model_name):
        table = per_skill(est, sub).assign(set=set_name, model=model_name)
        rows.append(table)
        return summarise(table)

    extra = dataset_sets(df)
    if extra:
        results["sets"] = {
            name: {"surface": surface, "split": split, "friction": mu} for name, (surface, split, mu) in extra.items()
        }
    named = {
        **{name: select(df, name) for name in SETS},
        **{name: _rows_of(df, *where) for name, where in extra.items()},
    }
    for name, sub in named.items():
        if sub.empty:
            continue
        results[name] = score(estimator, sub, name, "model")
        for kind, est in (baselines or {}).items():
            results[name][kind] = score(est, sub, name, kind)["model"]
    if not rows:
        present = (
            ", ".join(
                f"{k} {v}" for k, v in df.drop_duplicates("skill_id")["split"].value_counts().sort_index().items()
            )
            or "none"
        )
        raise UserError(
            f"nothing to score: the data has no 'test' or 'zeroshot' skills (skills "
            f"by split: {present}); evaluation never scores the splits a model trains "
            f"on: record or collect test skills"
        )

    for mu in sorted(set(curved["friction"].round(6)) - {MAIN_FRICTION}):
        sub = select(df, "test", mu)
        entry = score(estimator, sub, "friction", "model")
        if friction_model is not None:
            entry["friction_model"] = score(friction_model, sub, "friction", "friction_model")["model"]
        results.setdefault("friction", {})[f"{mu:g}"] = entry
    if friction_model is not None and "test" in results:
        # The friction model at the main mu too, so its cost at mu = 0.4 is visible.
        results["test"]["friction_model"] = score(friction_model, select(df, "test"), "test", "friction_model")["model"]

    if finetune_k:
        tunable = [(name, select(df, name), None, "") for name in ZERO_SHOT]
        for name, (surface, split, mu) in extra.items():
            # A test split of its own (a robot record's): fitted on the same surface's train
            # skills, scored on every test skill. A zero-shot one: K of its skills, the rest scored.
            if split == "test" and not finetune_on_train:
                continue
            pool = _rows_of(df, surface, "train", mu) if split == "test" else None
            tunable.append((name, named[name], pool, f"'train' skills on {surface} at μ = {mu:g}"))
        tunable = [t for t in tunable if not t[1].empty]
        if not tunable:
            raise UserError(
                f"--finetune {finetune_k}: the data has no zero-shot surface and no "
                f"test split besides the training surface's to fine-tune for"
            )
        for name, sub, pool, what in tunable:
            if pool is None:
                used = pick_skills(sub, finetune_k)
                fit, rest = sub[sub["skill_id"].isin(used)], sub[~sub["skill_id"].isin(used)]
            else:
                used = pick_skills(pool, finetune_k, leave_rest=False, what=what)
                fit, rest = pool[pool["skill_id"].isin(used)], sub
            tuned = finetune(estimator, fit, finetune_config)
            entry = score(tuned, rest, f"finetuned-{name}", "finetuned")
            pretrained = per_skill(estimator, rest)
            rows.append(pretrained.assign(set=f"finetuned-{name}", model="pretrained"))
            entry["pretrained"] = summarise(pretrained)["model"]
            entry["scale"], entry["scaled"] = _scaled(estimator, fit, pretrained)
            entry.update(k=int(finetune_k), skills=used)
            results.setdefault("finetuned", {})[name] = entry
    return results, pd.concat(rows, ignore_index=True) if rows else pd.DataFrame()


def _scaled(estimator: EnergyEstimator, fit: pd.DataFrame, pretrained: pd.DataFrame):
    """The budget scale ``sum E_true / sum E_pred`` over the ``fit`` skills, and the MAPE_sum of
    the pretrained budgets on the others (``pretrained``, their per-skill rows) times it."""
    fitted = per_skill(estimator, fit)
    scale = float(fitted["energy_true_j"].sum() / fitted["energy_pred_j"].sum())
    errors = [mape_sum_pct(scale * p, t) for p, t in zip(pretrained["energy_pred_j"], pretrained["energy_true_j"])]
    return scale, {"mape_sum": mean_std(errors)}


# ---------------------------------------------------------------------------- output


def _cell(stat: dict | None, digits: int = 2) -> str:
    if not stat or stat.get("mean") is None or not math.isfinite(stat["mean"]):
        return "–"
    return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


def _paper(value) -> str:
    return "–" if value is None else f"{value:g}"


HEADER = (
    "| set | estimator | skills | MSE (W²) | MSE (encoded) | MAPE of P+3 (%) | "
    "MAPE, abs(P) ≥ 0.05 W (%) | MAPE_sum (%) | paper MAPE (%) | paper MAPE_sum (%) |\n"
    "|---|---|---|---|---|---|---|---|---|---|"
)


def _rows(
    set_label: str, entry: dict, paper: dict, models: list[str], paper_row: str = "model", labels: dict | None = None
) -> list[str]:
    lines = []
    for name in models:
        m = entry.get(name)
        if m is None:
            continue
        p = paper.get("model", {}) if name == paper_row else {}
        label = (labels or {}).get(name, name)
        lines.append(
            f"| {set_label} | {label} | {entry['n_skills']} | {_cell(m.get('mse_w2'), 4)} | "
            f"{_cell(m.get('mse_encoded'), 3)} | {_cell(m.get('mape'))} | "
            f"{_cell(m.get('mape_active'))} | {_cell(m.get('mape_sum'))} | "
            f"{_paper(p.get('mape'))} | {_paper(p.get('mape_sum'))} |"
        )
    lines.append(
        f"| {set_label} | expert μ‖f_d‖‖ẋ_d‖ | {entry['n_skills']} | – | – | – | – | "
        f"{_cell(entry['expert']['mape_sum'])} | – | "
        f"{_paper(paper.get('expert', {}).get('mape_sum'))} |"
    )
    return lines


def _models(entry: dict) -> list[str]:
    return ["model"] + [k for k in entry if k not in ("model", "expert", "n_skills", "k", "skills")]


def markdown_tables(results: dict) -> str:
    """The tables of the paper, with its figures in the last two columns (mean ± std over skills)."""
    paper = results.get("paper", PAPER)
    out = [f"Estimator `model`: {results.get('model_kind', '?')}; mean ± std over skills.", ""]
    if "test" in results:
        out += [
            "### Table 1 — curved surface, test split, μ = 0.4",
            "",
            HEADER,
            *_rows("test", results["test"], paper["test"], _models(results["test"])),
            "",
        ]
    zs = [n for n in ZERO_SHOT if n in results]
    if zs:
        out += ["### Table 2 — zero-shot transfer, μ = 0.4", "", HEADER]
        for n in zs:
            out += _rows(n, results[n], paper.get(n, {}), _models(results[n]))
        out.append("")
    extra = [n for n in results.get("sets", {}) if n in results]
    if extra:
        out += ["### The dataset's other test sets (its own splits)", "", HEADER]
        for n in extra:
            where = results["sets"][n]
            out += _rows(f"{n} (μ = {where['friction']:g})", results[n], {}, _models(results[n]))
        out.append("")
    if "friction" in results:
        out += ["### Friction transfer — curved test skills at other μ", "", HEADER]
        for mu, entry in results["friction"].items():
            out += _rows(f"μ = {mu}", entry, {}, _models(entry))
        out.append("")
    if "finetuned" in results:
        k = next(iter(results["finetuned"].values()))["k"]
        out += [f"### Table 2 after fine-tuning the decoder on K = {k} skills (evaluated on the rest)", "", HEADER]
        for n, entry in results["finetuned"].items():
            out += _rows(
                n,
                entry,
                paper.get(n, {}),
                ["pretrained", "model", "scaled"],
                paper_row="pretrained",
                labels={
                    "model": "fine-tuned",
                    "scaled": f"pretrained × {entry.get('scale', float('nan')):.3f} (fitted on the K)",
                },
            )
        out += [
            "",
            "(`pretrained`: the same skills before fine-tuning; the paper's zero-shot "
            "figures stand beside it. A set of the dataset's own test split is fitted on K of "
            "its surface's train skills and scored on all its test skills.)",
            "",
        ]
    out.append(
        "MAPE of P+3 is the training loss (relative to the 3 W-shifted power); the next "
        "column is the relative error of the raw power where it exceeds 0.05 W."
    )
    return "\n".join(out)


def _finite(obj):
    """NaN and inf as null, so the file is strict JSON."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def to_json(results: dict) -> str:
    return json.dumps(_finite(results), indent=2, allow_nan=False)


def write_results(out_dir, results: dict, skills: pd.DataFrame) -> None:
    """``results.json`` (the summary) and ``results.csv`` (one row per skill, set and model)."""
    out_dir = Path(out_dir)
    atomic_write_text(out_dir / "results.json", to_json(results) + "\n")
    atomic_write(out_dir / "results.csv", lambda tmp: skills.to_csv(tmp, index=False))


def plot_sets(estimator: EnergyEstimator, df: pd.DataFrame, skills: pd.DataFrame, out_dir) -> list[Path]:
    """``power_<surface>.png`` in ``out_dir`` for every set of ``SETS`` the model was scored
    on, ``power_<set>.png`` for each of :func:`dataset_sets` (``power_robot-test.png``)."""
    paths: list[Path] = []
    if skills.empty:
        return paths
    sets = {name: (surface, split, MAIN_FRICTION, surface) for name, (surface, split) in SETS.items()}
    sets.update({name: (*where, name) for name, where in dataset_sets(df).items()})
    for name, (surface, split, mu, file) in sets.items():
        mine = skills[(skills["set"] == name) & (skills["model"] == "model")]
        if len(mine):
            which = {"test": "test split", "zeroshot": "zero-shot"}.get(split, split)
            paths.append(
                plot_power_examples(
                    estimator,
                    _rows_of(df, surface, split, mu),
                    mine,
                    Path(out_dir) / f"power_{file}.png",
                    title=f"{surface}, {which}, μ = {mu:g}",
                )
            )
    return paths


def plot_power_examples(
    estimator: EnergyEstimator, df: pd.DataFrame, skills: pd.DataFrame, path, title: str = ""
) -> Path:
    """Measured vs predicted power of the best, median and worst skill (by ``mape``).

    The paper's "Estimated Power Trajectory" figure; the expert's per-step profile is drawn
    faintly for scale.
    """
    from matplotlib.figure import Figure  # no pyplot: no global backend state

    ranked = skills.sort_values("mape", kind="stable").reset_index(drop=True)
    picks = {"best": ranked.iloc[0], "median": ranked.iloc[(len(ranked) - 1) // 2], "worst": ranked.iloc[-1]}
    fig = Figure(figsize=(8, 7), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    for ax, (label, row) in zip(axes, picks.items()):
        rows = df[df["skill_id"] == row["skill_id"]]
        skill = skill_of_rows(rows)
        pred = estimator.predict_power(skill)
        true = rows.sort_values("t_s", kind="stable")["power_w"].to_numpy()
        ax.plot(skill.time_s, true, lw=1, label="measured (tank)")
        ax.plot(skill.time_s, pred, lw=1, label="predicted")
        ax.plot(
            skill.time_s,
            expert_power_w(skill, float(row["friction"])),
            lw=0.8,
            color="grey",
            alpha=0.6,
            label="expert μ‖f_d‖‖ẋ_d‖",
        )
        ax.set_title(
            f"{label}: {row['skill_id']}  MAPE(P+3) {row['mape']:.2f} %, MAPE_sum {row['mape_sum']:.2f} %", fontsize=9
        )
        ax.set_ylabel("power (W)")
    axes[0].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time (s)")
    if title:
        fig.suptitle(title)
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100))
    return Path(path)
