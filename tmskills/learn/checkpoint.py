"""The estimator's file format: one ``model.pt`` holding everything a prediction needs.

Contents: network weights, architecture, normalisation statistics, input feature names,
sample period, dataset manifest hash, training configuration, ``tmskills.__version__`` and
``SCHEMA_VERSION``; a fine-tuned model's ``"finetune"`` (what it was adapted from and on);
optionally ``"plant_layer"``, a plant layer fitted on a new robot's wipes
(:mod:`tmskills.learn.plant_layer`); optionally ``"calibration"``, the energy bound ``tmskills calibrate`` wrote
(:func:`read_calibration`, :func:`write_calibration`; :mod:`tmskills.morph.calibration`).
Bump ``SCHEMA_VERSION`` whenever a field's meaning changes; loading then fails with a clear
message instead of predicting nonsense. Files are written to a temporary name and renamed, so
an interrupted run never leaves half a checkpoint.

Nothing corrupt goes unnoticed: ``content_sha256`` is a hash of every plain field and of
:func:`weights_digest` (the one hash of the weights, which a calibration also records), written
by :func:`save_checkpoint` and checked by :func:`load_checkpoint`, which also refuses missing
fields and non-finite weights. The file's bytes depend only on
its content (the archive is built in memory under a fixed name), so two identical
trainings write identical files.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

import tmskills
from tmskills.errors import UserError
from tmskills.io import atomic_write_bytes
from tmskills.learn.features import FEATURES, STATIC
from tmskills.learn.model import ModelConfig
from tmskills.learn.scaling import _MIN_STD, MIN_SHIFTED_W, POWER_SHIFT_W, Scaler
from tmskills.limits import check_range
from tmskills.settings import check_value, in_file

SCHEMA_VERSION = 3  # 2: content_sha256; 3: one hash of the weights, inside content_sha256
REQUIRED = ("model_config", "state_dict", "scaler", "features", "static_inputs", "dt_s")


def model_file(run_or_file) -> Path:
    """The checkpoint of a training run folder (its ``model.pt``), or the file given itself.

    Every command that reads a model takes either; a missing file is one :class:`UserError`.
    """
    path = Path(run_or_file)
    path = path / "model.pt" if path.is_dir() else path
    if not path.is_file():
        raise UserError(f"no trained model at {path} (run `tmskills train` first)")
    return path


def make_checkpoint(
    model_config: ModelConfig,
    state_dict: dict,
    scaler: Scaler,
    static_inputs,
    dt_s: float,
    manifest_hash: str | None = None,
    train_config: dict | None = None,
    finetune: dict | None = None,
    plant_layer: dict | None = None,
) -> dict:
    """The dictionary ``model.pt`` holds (plain types and tensors only: loads weights-only).

    ``finetune``: a fine-tuned model's provenance (the base model, the data, the skills; written
    by ``tmskills finetune``), absent from a trained model's file. ``plant_layer``: the
    plant layer ``tmskills finetune --adapt scale|coulomb|speed`` fitted
    (:class:`tmskills.learn.plant_layer.PlantLayer`), absent otherwise.
    """
    arch = asdict(model_config)
    arch["dilations"] = list(arch["dilations"])
    extra = {} if finetune is None else {"finetune": finetune}
    if plant_layer is not None:
        extra["plant_layer"] = plant_layer
    return {
        "schema_version": SCHEMA_VERSION,
        "tmskills_version": tmskills.__version__,
        "model_config": arch,
        "state_dict": {k: v.detach().cpu().clone() for k, v in state_dict.items()},
        "scaler": scaler.to_dict(),
        "features": list(FEATURES),
        "static_inputs": list(static_inputs),
        "dt_s": float(dt_s),
        "manifest_hash": manifest_hash,
        "train_config": train_config,
        **extra,
    }


def weights_digest(state_dict: dict) -> str:
    """sha256 of the network weights: each tensor's name, dtype, shape and bytes, in name order.

    What a calibration belongs to, and the weights' part of ``content_sha256``.
    """
    h = hashlib.sha256()
    for name in sorted(state_dict):
        tensor = state_dict[name].detach().cpu().contiguous()
        h.update(f"{name}|{tensor.dtype}|{tuple(tensor.shape)}|".encode())
        h.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def content_digest(checkpoint: dict) -> str:
    """sha256 of every field but the digest itself: plain fields as canonical JSON, then the
    weights' :func:`weights_digest`."""
    h = hashlib.sha256()
    plain = {k: v for k, v in checkpoint.items() if k not in ("state_dict", "content_sha256")}
    h.update(json.dumps(plain, sort_keys=True, default=str).encode())
    h.update(weights_digest(checkpoint["state_dict"]).encode())
    return h.hexdigest()


def save_checkpoint(path, checkpoint: dict) -> Path:
    """Write ``checkpoint`` with its ``content_sha256``, atomically and with stable bytes."""
    checkpoint = {k: v for k, v in checkpoint.items() if k != "content_sha256"}
    checkpoint["content_sha256"] = content_digest(checkpoint)
    buffer = io.BytesIO()  # in memory, the zip's inner folder is always "archive"
    torch.save(checkpoint, buffer)
    return atomic_write_bytes(path, buffer.getvalue())


def load_checkpoint(path) -> dict:
    """Read and check a checkpoint; :class:`UserError` if this code cannot use it."""
    payload = Path(path).read_bytes()
    try:
        ckpt = torch.load(io.BytesIO(payload), map_location="cpu", weights_only=True)
    except Exception as exc:  # whatever the bytes are, they are no checkpoint: not a bug of ours
        # The error's kind only: torch's text is about pickles and flags, not this file.
        raise UserError(
            f"{path}: not a readable tmskills estimator checkpoint (torch.load: {type(exc).__name__})"
        ) from None
    if not isinstance(ckpt, dict) or "schema_version" not in ckpt:
        raise UserError(f"{path}: not a tmskills estimator checkpoint")
    if ckpt["schema_version"] != SCHEMA_VERSION:
        raise UserError(
            f"{path}: checkpoint schema version {ckpt['schema_version']} (written by tmskills "
            f"{ckpt.get('tmskills_version', '?')}), but tmskills {tmskills.__version__} reads "
            f"schema version {SCHEMA_VERSION}; retrain with `tmskills train`"
        )
    missing = [k for k in (*REQUIRED, "content_sha256") if k not in ckpt]
    if missing:
        raise UserError(f"{path}: checkpoint lacks {missing}; it is damaged or not from tmskills train")
    if not isinstance(ckpt["state_dict"], dict) or not all(
        isinstance(v, torch.Tensor) for v in ckpt["state_dict"].values()
    ):
        raise UserError(f"{path}: checkpoint weights are not a dictionary of tensors")
    if content_digest(ckpt) != ckpt["content_sha256"]:
        raise UserError(
            f"{path}: checksum mismatch: the checkpoint was altered or damaged "
            f"after it was written; retrain or restore it"
        )
    bad = [k for k, v in ckpt["state_dict"].items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if bad:
        raise UserError(f"{path}: non-finite weights in {bad[:3]}; the training diverged")
    with in_file(path):
        _check_fields(ckpt)
    if list(ckpt["features"]) != list(FEATURES):
        raise UserError(
            f"{path}: checkpoint was trained on input features {list(ckpt['features'])}, "
            f"but this code computes {list(FEATURES)}; retrain with `tmskills train`"
        )
    static = list(ckpt["static_inputs"])
    if static not in ([STATIC[0]], list(STATIC)):
        raise UserError(f"{path}: unknown time-invariant inputs {static}; expected {[STATIC[0]]} or {list(STATIC)}")
    with in_file(path):
        _check_scaler(ckpt)
    return ckpt


# The type of every plain field (a checkpoint passes its checksum when it was forged whole).
FIELD_TYPES = {
    "model_config": dict,
    "scaler": dict,
    "features": list,
    "static_inputs": list,
    "dt_s": float,
    "manifest_hash": str | None,
    "train_config": dict | None,
    "calibration": dict | None,
    "finetune": dict | None,
    "plant_layer": dict | None,
}


def _check_fields(ckpt: dict) -> None:
    """Each field of its type and the sample period sane (then :func:`_check_scaler`: the
    scaler one a prediction survives)."""
    for key, hint in FIELD_TYPES.items():
        check_value(f"checkpoint field {key}", ckpt.get(key), hint)
    if not all(isinstance(name, str) for name in ckpt["features"] + ckpt["static_inputs"]):
        raise UserError("checkpoint input names must be strings")
    check_range("checkpoint field dt_s", ckpt["dt_s"], 0.0, 1.0, low_open=True, unit="s")


# What a scaler fitted by training can hold. Inputs: metres, m/s, rad/s, unit axes, f_d (N) and
# mu, all far below 1e3 in size; a deviation is never below _MIN_STD (smaller ones are set to 1).
# The label log(y + 3) of any storable power (MIN_SHIFTED_W - 3 ... 1e4 W) lies in LABEL_LOG, so
# its mean does and its deviation is at most half that span. A value outside (1e300, 1e-300:
# finite and positive, passing the scaler's own check) turns every prediction into inf or NaN.
INPUT_LIMIT = 1e3
LABEL_LOG = (math.log(MIN_SHIFTED_W), math.log(POWER_SHIFT_W + 1e4))


def _check_scaler(ckpt: dict) -> None:
    try:
        with np.errstate(over="ignore"):  # a 1e300 is refused below, not warned about on the way
            scaler = Scaler(**ckpt["scaler"])
    except TypeError as exc:
        raise UserError(f"checkpoint scaler does not fit this code ({exc})") from None
    for name, count in (("feature", len(ckpt["features"])), ("static", len(ckpt["static_inputs"]))):
        if len(getattr(scaler, f"{name}_mean")) != count:
            raise UserError(
                f"checkpoint scaler has {len(getattr(scaler, f'{name}_mean'))} {name} statistics for {count} inputs"
            )
    bounds = {
        "feature_mean": (-INPUT_LIMIT, INPUT_LIMIT),
        "feature_std": (_MIN_STD, INPUT_LIMIT),
        "static_mean": (-INPUT_LIMIT, INPUT_LIMIT),
        "static_std": (_MIN_STD, INPUT_LIMIT),
        "label_mean": LABEL_LOG,
        "label_std": (_MIN_STD, (LABEL_LOG[1] - LABEL_LOG[0]) / 2),
    }
    for name, (low, high) in bounds.items():
        values = getattr(scaler, name)
        values = values if isinstance(values, list) else [values]
        for i, v in enumerate(values):
            if not low <= v <= high:
                where = f"[{i}]" if len(values) > 1 else ""
                raise UserError(
                    f"checkpoint field scaler.{name}{where} is {v:g}, outside the "
                    f"{low:g} ... {high:g} any training fits; the checkpoint was edited "
                    f"or damaged (retrain, or restore it)"
                )


# ---------------------------------------------------------------- the optional calibration field
CALIBRATION = "calibration"


def read_calibration(path) -> dict | None:
    """The checkpoint's calibration (plain dict), or None if it has none.

    Refused (:class:`UserError`) if it was computed for other weights than the file holds.
    """
    ckpt = load_checkpoint(path)
    calibration = ckpt.get(CALIBRATION)
    if calibration is None:
        return None
    if calibration.get("weights_sha256") != weights_digest(ckpt["state_dict"]):
        raise UserError(
            f"{path}: the calibration was computed for other weights (the model was "
            f"retrained or fine-tuned since); run `tmskills calibrate` again"
        )
    return dict(calibration)


def write_calibration(path, calibration: dict) -> Path:
    """Store ``calibration`` (plain types only) in the checkpoint at ``path``, atomically.

    Everything else in the file is kept as it was; ``weights_sha256`` is set to its weights.
    """
    ckpt = load_checkpoint(path)
    ckpt[CALIBRATION] = {**calibration, "weights_sha256": weights_digest(ckpt["state_dict"])}
    return save_checkpoint(path, ckpt)
