"""The estimator's file format: one ``model.pt`` holding everything a prediction needs.

Contents: network weights, architecture, normalisation statistics, input feature names,
sample period, dataset manifest hash, training configuration, ``tmskills.__version__`` and
``SCHEMA_VERSION``; optionally ``"calibration"``, the energy bound ``tmskills calibrate``
wrote (:func:`read_calibration`, :func:`write_calibration`; :mod:`tmskills.morph.calibration`). Bump ``SCHEMA_VERSION`` whenever a field's meaning changes; loading
then fails with a clear message instead of predicting nonsense. Files are written to a
temporary name and renamed, so an interrupted run never leaves half a checkpoint.
"""

from __future__ import annotations

import hashlib
import pickle
from dataclasses import asdict
from pathlib import Path

import torch

import tmskills
from tmskills.errors import UserError
from tmskills.io import atomic_write
from tmskills.learn.features import FEATURES, STATIC
from tmskills.learn.model import ModelConfig
from tmskills.learn.scaling import Scaler

SCHEMA_VERSION = 1


def make_checkpoint(model_config: ModelConfig, state_dict: dict, scaler: Scaler,
                    static_inputs, dt_s: float, manifest_hash: str | None = None,
                    train_config: dict | None = None) -> dict:
    """The dictionary ``model.pt`` holds (plain types and tensors only: loads weights-only)."""
    arch = asdict(model_config)
    arch["dilations"] = list(arch["dilations"])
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
    }


def save_checkpoint(path, checkpoint: dict) -> Path:
    return atomic_write(path, lambda tmp: torch.save(checkpoint, tmp))


def load_checkpoint(path) -> dict:
    """Read and check a checkpoint; ``ValueError`` if this code cannot use it."""
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, pickle.UnpicklingError, EOFError) as exc:
        raise UserError(f"{path}: not a readable tmskills estimator checkpoint ({exc})") from None
    if not isinstance(ckpt, dict) or "schema_version" not in ckpt:
        raise UserError(f"{path}: not a tmskills estimator checkpoint")
    if ckpt["schema_version"] != SCHEMA_VERSION:
        raise UserError(
            f"{path}: checkpoint schema version {ckpt['schema_version']} (written by tmskills "
            f"{ckpt.get('tmskills_version', '?')}), but tmskills {tmskills.__version__} reads "
            f"schema version {SCHEMA_VERSION}; retrain with `tmskills train`")
    if list(ckpt["features"]) != list(FEATURES):
        raise UserError(
            f"{path}: checkpoint was trained on input features {list(ckpt['features'])}, "
            f"but this code computes {list(FEATURES)}; retrain with `tmskills train`")
    static = list(ckpt["static_inputs"])
    if static not in ([STATIC[0]], list(STATIC)):
        raise UserError(f"{path}: unknown time-invariant inputs {static}; expected "
                        f"{[STATIC[0]]} or {list(STATIC)}")
    return ckpt


# ---------------------------------------------------------------- the optional calibration field
CALIBRATION = "calibration"


def weights_digest(state_dict: dict) -> str:
    """sha256 of the network weights (names and values): what a calibration belongs to."""
    h = hashlib.sha256()
    for name in sorted(state_dict):
        h.update(name.encode())
        h.update(state_dict[name].detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def read_calibration(path) -> dict | None:
    """The checkpoint's calibration (plain dict), or None if it has none.

    Refused (:class:`UserError`) if it was computed for other weights than the file holds.
    """
    ckpt = load_checkpoint(path)
    calibration = ckpt.get(CALIBRATION)
    if calibration is None:
        return None
    if calibration.get("weights_sha256") != weights_digest(ckpt["state_dict"]):
        raise UserError(f"{path}: the calibration was computed for other weights (the model was "
                        f"retrained or fine-tuned since); run `tmskills calibrate` again")
    return dict(calibration)


def write_calibration(path, calibration: dict) -> Path:
    """Store ``calibration`` (plain types only) in the checkpoint at ``path``, atomically.

    Everything else in the file is kept as it was; ``weights_sha256`` is set to its weights.
    """
    ckpt = load_checkpoint(path)
    ckpt[CALIBRATION] = {**calibration, "weights_sha256": weights_digest(ckpt["state_dict"])}
    return save_checkpoint(path, ckpt)
