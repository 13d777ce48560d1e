"""A calibrated energy margin: an upper bound of a skill's energy with a stated confidence.

The schedule (:mod:`tmskills.morph.schedule`) plans to inject ``(1 + margin) * max(e_k, 0)``
before step ``k``, so over a skill it plans ``(1 + margin) * E_pred`` with

    E_pred = sum_k max(e_k, 0)      (the model's predicted energy per step, clipped at 0)

The margin is calibrated so that a stated fraction ``level`` (default 95 %) of unseen skills
need no more than that in total: the **split-conformal upper bound** of the ratio

    r = E_true / E_pred        (E_true: the skill's recorded energy, the label's sum)

on the calibration skills (the dataset's "val" split: never seen in training, never the
test split; a dataset the model was not trained on that has no val skills, e.g. a robot record
of train runs for a model trained in simulation, lends its train skills the model was not
fine-tuned on, and the calibration's ``split`` says "train"). With the ``n`` calibration
ratios sorted, the bound is the ``k``-th smallest,
``k = ceil((n + 1) * level)``; for a new skill exchangeable with them,
``P(r <= bound) >= level`` (Vovk et al.; Angelopoulos & Bates 2021, "split conformal").
``margin = bound - 1``. ``n`` must be at least ``level / (1 - level)`` (19 for 95 %).

That guarantee holds on average over calibration sets; one calibration set may cover less
(with n = 87, the coverage a calibration gives has a standard deviation of ~2 points). With
``confidence`` (e.g. 0.9) the bound is the training-conditional ("PAC") one instead: the
smallest ``k`` with ``P(Binomial(n, level) >= k) <= 1 - confidence``, so that with that
confidence over the draw of the calibration set the coverage is at least ``level``
(Vovk 2012, "Conditional validity of inductive conformal predictors").

What the bound covers: a skill's *total* energy. Within a skill the energy comes a few steps
early or late; the schedule's bounded refill on demand serves that. Coverage of unseen
skills is measured on the test split (``coverage``; ``tmskills safety --data``).

Stored in the checkpoint (``model.pt``'s ``"calibration"``, written atomically by
``tmskills calibrate``), as plain values: ``method``, ``level``, ``ratio_bound``,
``margin``, ``scores`` (the sorted calibration ratios: another level is one lookup away),
``n_skills``, ``split``, ``frictions``, ``surfaces``, ``manifest_hash`` of the dataset and
``weights_sha256`` of the weights it belongs to (a retrained model must be recalibrated).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np
import pandas as pd

from tmskills.errors import UserError
from tmskills.learn.checkpoint import read_calibration, write_calibration
from tmskills.limits import MARGIN_MAX, check_range
from tmskills.settings import check_value, hints, in_file

METHOD = "split-conformal upper bound of E_true / E_pred (E_pred = sum of max(predicted step energy, 0))"
CALIBRATION_SPLIT = "val"
FALLBACK_SPLIT = "train"  # of data the model was not trained on, where it has no val skills


@dataclass(frozen=True)
class Calibration:
    level: float
    ratio_bound: float
    scores: tuple[float, ...]
    confidence: float | None = None
    split: str = CALIBRATION_SPLIT
    frictions: tuple[float, ...] = ()
    surfaces: tuple[str, ...] = ()
    manifest_hash: str | None = None
    method: str = METHOD

    def __post_init__(self):
        """Refuse a bound no schedule should use, wherever it comes from (a calibration just
        computed, or one read from a checkpoint): the scores finite and positive, the level
        and confidence in (0, 1), the ratio bound positive and at most ``1 + MARGIN_MAX`` (a
        model whose skills need more than that is not calibrated but broken)."""
        check_range("level", self.level, 0.0, 1.0, low_open=True, high_open=True)
        if self.confidence is not None:
            check_range("confidence", self.confidence, 0.0, 1.0, low_open=True, high_open=True)
        if not self.scores or not all(math.isfinite(x) and x > 0 for x in self.scores):
            raise UserError("the calibration's scores (E_true / E_pred per skill) must be finite and positive")
        if not (math.isfinite(self.ratio_bound) and 0.0 < self.ratio_bound <= 1.0 + MARGIN_MAX):
            raise UserError(
                f"the calibrated bound E_true <= {self.ratio_bound:.4g} x E_pred is beyond "
                f"the sane {1 + MARGIN_MAX:g} x: the model does not predict these skills' "
                f"energy (retrain it, or check the data)"
            )

    @property
    def margin(self) -> float:
        """The schedule's margin: ``ratio_bound - 1`` (may be < 0 for a model that over-predicts)."""
        return self.ratio_bound - 1.0

    @property
    def n_skills(self) -> int:
        return len(self.scores)

    def bound_j(self, predicted_j: float) -> float:
        """Upper bound (J) of a skill's energy whose clipped prediction is ``predicted_j``."""
        return self.ratio_bound * float(predicted_j)

    def at_level(self, level: float) -> Calibration:
        """The same calibration at another confidence level."""
        return replace(self, level=level, ratio_bound=conformal_bound(np.array(self.scores), level, self.confidence))

    def to_dict(self) -> dict:
        d = asdict(self)
        d.update(
            scores=[float(x) for x in self.scores],
            frictions=list(self.frictions),
            surfaces=list(self.surfaces),
            margin=self.margin,
            n_skills=self.n_skills,
        )
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Calibration:
        """The calibration a checkpoint stores; :class:`UserError` for a field missing or of the
        wrong type (no coercion: a level of "high" is not a level)."""
        if not isinstance(d, dict):
            raise UserError(f"the calibration is a {type(d).__name__}, not a table of fields")
        missing = [k for k in ("level", "ratio_bound", "scores", "split") if k not in d]
        if missing:
            raise UserError(f"the calibration lacks {missing}; run `tmskills calibrate` again")
        fields = {
            "level": d["level"],
            "ratio_bound": d["ratio_bound"],
            "scores": d["scores"],
            "confidence": d.get("confidence"),
            "split": d["split"],
            "frictions": d.get("frictions", ()),
            "surfaces": d.get("surfaces", ()),
            "manifest_hash": d.get("manifest_hash"),
            "method": d.get("method", METHOD),
        }
        for key, value in fields.items():
            check_value(f"calibration {key}", value, _HINTS[key])
        return cls(
            **{
                **fields,
                "level": float(fields["level"]),
                "ratio_bound": float(fields["ratio_bound"]),
                "scores": tuple(float(x) for x in fields["scores"]),
                "confidence": None if fields["confidence"] is None else float(fields["confidence"]),
                "frictions": tuple(float(x) for x in fields["frictions"]),
                "surfaces": tuple(fields["surfaces"]),
            }
        )


_HINTS = hints(Calibration)


def conformal_bound(scores: np.ndarray, level: float, confidence: float | None = None) -> float:
    """The split-conformal upper bound: the k-th smallest score, k = ceil((n + 1) level); with
    ``confidence``, the training-conditional k (module docstring)."""
    scores = np.sort(np.asarray(scores, dtype=float))
    n = len(scores)
    if not 0.0 < level < 1.0:
        raise UserError(f"the confidence level must be in (0, 1), got {level}")
    if confidence is None:
        k = math.ceil((n + 1) * level)
    else:
        if not 0.0 < confidence < 1.0:
            raise UserError(f"the confidence must be in (0, 1), got {confidence}")
        k = next((j for j in range(1, n + 1) if _binomial_tail(n, level, j) <= 1.0 - confidence), n + 1)
    if k > n:
        need = math.ceil(level / (1.0 - level))
        raise UserError(
            f"{n} calibration skills cannot certify a {100 * level:g} % bound"
            f"{'' if confidence is None else f' with {100 * confidence:g} % confidence'} "
            f"(it needs at least {need}{'' if confidence is None else ' and more'}); "
            f"use more skills or a lower level"
        )
    return float(scores[k - 1])


def _binomial_tail(n: int, p: float, k: int) -> float:
    """P(Binomial(n, p) >= k)."""
    return float(sum(math.comb(n, i) * p**i * (1 - p) ** (n - i) for i in range(k, n + 1)))


def energy_ratios(estimator, df: pd.DataFrame) -> pd.DataFrame:
    """One row per skill of ``df``: true and clipped predicted energy (J), and their ratio."""
    if df.empty:
        return pd.DataFrame(columns=["skill_id", "energy_true_j", "energy_pred_j", "ratio"])
    pred = estimator.predict_power_frame(df)
    rows = []
    for skill_id, part in df.groupby("skill_id", sort=True, observed=True):
        part = part.sort_values("t_s", kind="stable")
        dt = np.diff(part["t_s"].to_numpy(float))
        true_j = float(np.sum(part["power_w"].to_numpy(float)[1:] * dt))
        pred_j = float(np.sum(np.maximum(pred.loc[part.index].to_numpy(float)[1:], 0.0) * dt))
        rows.append(
            {
                "skill_id": str(skill_id),
                "surface": str(part["surface"].iloc[0]),
                "friction": float(part["friction"].iloc[0]),
                "energy_true_j": true_j,
                "energy_pred_j": pred_j,
                "ratio": true_j / max(pred_j, 1e-9),
            }
        )
    return pd.DataFrame(rows)


def population(df: pd.DataFrame, split: str, frictions, surfaces) -> pd.DataFrame:
    keep = (df["split"] == split) & df["surface"].isin(list(surfaces))
    keep &= np.isclose(df["friction"].to_numpy(float)[:, None], np.asarray(frictions)[None]).any(1)
    return df[keep]


def default_population(
    estimator, df: pd.DataFrame, all_frictions: bool = False, split: str = CALIBRATION_SPLIT, notes: list | None = None
):
    """(frictions, surfaces) a model is calibrated on: the surface(s) of ``df``'s ``split``, and
    the model's training friction (all the frictions of that split with ``all_frictions`` or a
    friction-input model). Where the split holds no skill at the training friction (a robot
    record at the μ it was recorded with) its own frictions are used, and ``notes`` says so."""
    train_cfg = estimator.info.get("train_config") or {}
    mu = train_cfg.get("train_friction")
    rows = df[df["split"] == split]
    frictions = sorted(set(np.round(rows["friction"].astype(float), 6)))
    if not all_frictions and "friction" not in estimator.static_inputs and mu is not None:
        if frictions and not np.isclose(frictions, float(mu)).any():
            if notes is not None:
                notes.append(
                    f"the data's '{split}' skills hold no friction {float(mu):g} (the "
                    f"model's training friction); calibrating at the one(s) they hold, "
                    f"{', '.join(f'{f:g}' for f in frictions)}"
                )
        else:
            frictions = [float(mu)]
    surfaces = sorted(set(rows["surface"].astype(str)))
    return tuple(float(f) for f in frictions), tuple(surfaces)


def unseen_train_skills(estimator, df: pd.DataFrame) -> pd.DataFrame:
    """``df``'s "train" rows less the skills a fine-tuned ``estimator`` was fitted on: the
    fallback calibration set of data the model was not trained on (a robot record without val
    runs, for a model trained in simulation)."""
    fitted = set((estimator.info.get("finetune") or {}).get("skills", []))
    return df[(df["split"] == FALLBACK_SPLIT) & ~df["skill_id"].isin(fitted)]


def calibrate(
    estimator,
    df: pd.DataFrame,
    level: float = 0.95,
    *,
    all_frictions: bool = False,
    manifest_hash: str | None = None,
    confidence: float | None = None,
    train_is_unseen: bool = False,
    notes: list | None = None,
) -> Calibration:
    """Calibrate on ``df``'s "val" split: see the module docstring.

    Where ``df`` has no "val" skills and ``train_is_unseen`` (the model was not trained on this
    data: the caller knows, :func:`calibrate_model` compares the manifests), its "train" skills
    the model was not fine-tuned on stand in, and ``notes`` says so.
    """
    if "split" not in df.columns:
        raise UserError("dataset is missing the column 'split'")
    split, rows = CALIBRATION_SPLIT, df
    if not (df["split"] == CALIBRATION_SPLIT).any():
        fallback = unseen_train_skills(estimator, df) if train_is_unseen else df.iloc[:0]
        if fallback.empty:
            why = (
                "and the model was trained on its 'train' skills"
                if not train_is_unseen
                else "and no 'train' skill the model was not fine-tuned on"
            )
            raise UserError(
                f"the data has no '{CALIBRATION_SPLIT}' skills to calibrate on, {why}: "
                f"record or collect val skills (tmskills franka ... --split val)"
            )
        split, rows = FALLBACK_SPLIT, fallback
        if notes is not None:
            notes.append(
                f"the data has no '{CALIBRATION_SPLIT}' skills: calibrating on its "
                f"{fallback['skill_id'].nunique()} 'train' skills, which this model was "
                f"never trained{' or fine-tuned' if estimator.info.get('finetune') else ''} on"
            )
    frictions, surfaces = default_population(estimator, rows, all_frictions, split, notes)
    val = population(rows, split, frictions, surfaces)
    if val.empty:
        raise UserError(f"no '{split}' skills at friction {list(frictions)} to calibrate on")
    scores = np.sort(energy_ratios(estimator, val)["ratio"].to_numpy(float))
    try:
        bound = conformal_bound(scores, level, confidence)
    except UserError as exc:
        if split == CALIBRATION_SPLIT:
            raise
        raise UserError(f"{exc} (the data's '{split}' skills, for want of '{CALIBRATION_SPLIT}' skills)") from None
    return Calibration(
        level, bound, tuple(float(s) for s in scores), confidence, split, frictions, surfaces, manifest_hash
    )


def calibrate_model(
    model_path,
    data,
    level: float = 0.95,
    *,
    all_frictions: bool = False,
    confidence: float | None = None,
    notes: list | None = None,
) -> tuple[Calibration, dict | None]:
    """Calibrate the checkpoint at ``model_path`` on dataset ``data`` and store the bound in it.

    Returns the calibration and, reported but never fitted on, its coverage of the test split
    (None where the dataset has no test skills). A dataset without val skills that the model
    was not trained on (its manifest is not the one the checkpoint names: a robot record for a
    model trained in simulation) is calibrated on its train skills (:func:`calibrate`).
    """
    import hashlib
    import json

    from tmskills.data import load_dataset, manifest_of
    from tmskills.learn.estimator import EnergyEstimator

    estimator = EnergyEstimator.load(model_path)
    df = load_dataset(data, splits=(CALIBRATION_SPLIT, FALLBACK_SPLIT))
    manifest = manifest_of(data)
    digest = hashlib.sha256(json.dumps(manifest, sort_keys=True).encode()).hexdigest()
    calibration = calibrate(
        estimator,
        df,
        level,
        all_frictions=all_frictions,
        manifest_hash=manifest.get("config_hash"),
        confidence=confidence,
        train_is_unseen=digest != estimator.info.get("manifest_hash"),
        notes=notes,
    )
    save_calibration(model_path, calibration)
    test = load_dataset(data, splits=("test",))
    return calibration, None if test.empty else coverage(estimator, test, calibration)


def coverage(estimator, df: pd.DataFrame, calibration: Calibration, split: str = "test") -> dict:
    """How many unseen skills (``split``, the calibration's population) the bound covers."""
    if split == calibration.split:
        raise UserError(f"coverage must be measured on another split than the calibration's ({split})")
    ratios = energy_ratios(estimator, population(df, split, calibration.frictions, calibration.surfaces))
    r = ratios["ratio"].to_numpy(float)
    levels = [0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 0.975]
    curve = []
    for lv in levels:
        try:
            curve.append(
                {
                    "level": lv,
                    "bound": calibration.at_level(lv).ratio_bound,
                    "coverage": float(np.mean(r <= calibration.at_level(lv).ratio_bound)) if r.size else None,
                }
            )
        except UserError:
            continue
    return {
        "split": split,
        "n_skills": int(r.size),
        "level": calibration.level,
        "confidence": calibration.confidence,
        "calibration_n_skills": calibration.n_skills,
        "ratio_bound": calibration.ratio_bound,
        "margin": calibration.margin,
        "coverage": float(np.mean(r <= calibration.ratio_bound)) if r.size else None,
        "ratios": [float(x) for x in r],
        "curve": curve,
    }


def load_calibration(model_path) -> Calibration | None:
    d = read_calibration(model_path)
    if d is None:
        return None
    with in_file(model_path):
        return Calibration.from_dict(d)


def save_calibration(model_path, calibration: Calibration):
    return write_calibration(model_path, calibration.to_dict())


def require_calibration(model_path) -> Calibration:
    """The checkpoint's calibration, or a :class:`UserError` saying how to make one."""
    calibration = load_calibration(model_path)
    if calibration is None:
        raise UserError(
            f"--margin auto needs a calibrated model, but {model_path} has no calibration: "
            f"run `tmskills calibrate --model {model_path} --data DIR` first "
            f"(or give a fixed margin, e.g. --margin 0.1)"
        )
    return calibration
