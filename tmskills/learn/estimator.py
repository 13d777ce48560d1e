"""Query a trained estimator: power per control step and energy distribution of planned skills.

Row ``k`` of a power trajectory is the mean power drawn from the tank in the step ending at
``t_k`` (the label's definition, :mod:`tmskills.schema`), so the energy distribution is

    E(t_0) = 0,    E(t_k) = sum_{j=1..k} P_j (t_j - t_{j-1})    [J],

and the skill's energy budget is ``E(t_end)``.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import pandas as pd
import torch

from tmskills.errors import UserError
from tmskills.learn.checkpoint import load_checkpoint, make_checkpoint, save_checkpoint
from tmskills.learn.features import SkillArrays, frame_arrays, skill_arrays
from tmskills.learn.model import ModelConfig, PowerNet
from tmskills.learn.plant_layer import PlantLayer
from tmskills.learn.scaling import Scaler
from tmskills.limits import CONTROL_PERIOD_S
from tmskills.schema import energy_from_power
from tmskills.skill import Skill


class EnergyEstimator:
    """A trained power network with the preprocessing it was trained with.

    Args:
        model: the network (put into eval mode).
        scaler: normalisation statistics of the training split.
        static_inputs: names of the time-invariant inputs, ``("f_d_n",)`` or with ``"friction"``.
        dt_s: sample period the model was trained at; skills must be sampled at it.
        info: manifest hash, training configuration and the like, saved with the model.
        precision: ``"float32"`` (exact) or ``"bfloat16"`` (weights and activations in bf16;
            several times faster on CPUs with bf16 units, within milliwatts of float32:
            ``docs/benchmarks.md``).

    Predictions run on ``model.folded()`` (weight norm folded into the weights), made here
    once: change ``model`` in place after construction and build a new estimator.

    ``info["plant_layer"]`` (a :class:`tmskills.learn.plant_layer.PlantLayer`'s dict, written by
    ``tmskills finetune --adapt scale|coulomb|speed``) maps the network's power to a new
    plant's in every prediction; without it the network's power is returned as it is.
    """

    def __init__(
        self,
        model: PowerNet,
        scaler: Scaler,
        static_inputs,
        dt_s: float = CONTROL_PERIOD_S,
        info: dict | None = None,
        precision: str = "float32",
    ):
        if precision not in ("float32", "bfloat16"):
            raise UserError(f"precision must be 'float32' or 'bfloat16', got {precision!r}")
        self.model = model.eval()
        # bfloat16: a bf16 copy of the weights, cast once (autocast re-casts them on every
        # call: 40 against 37 ms per batch of 32 ten-second skills on 2 cores, measured).
        self._dtype = torch.bfloat16 if precision == "bfloat16" else torch.float32
        self._inference_model = model.folded().to(self._dtype)
        self.scaler = scaler
        self.static_inputs = tuple(static_inputs)
        self.dt_s = float(dt_s)
        self.info = dict(info or {})
        self.precision = precision
        layer = self.info.get("plant_layer")
        self.plant_layer = None if layer is None else PlantLayer.from_dict(layer)

    @classmethod
    def load(cls, path, device: str | torch.device = "cpu", precision: str = "float32") -> EnergyEstimator:
        """Rebuild from ``model.pt``; :class:`UserError` for a damaged or incompatible checkpoint."""
        ckpt = load_checkpoint(path)
        try:
            arch: dict[str, Any] = dict(ckpt["model_config"], dilations=tuple(ckpt["model_config"]["dilations"]))
            model = PowerNet(ModelConfig(**arch))
            model.load_state_dict(ckpt["state_dict"])
            scaler = Scaler(**ckpt["scaler"])
        except (TypeError, KeyError, RuntimeError) as exc:  # fields or shapes do not fit the code
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise UserError(f"{path}: the checkpoint does not fit this model code ({first})") from None
        info = {
            "manifest_hash": ckpt.get("manifest_hash"),
            "train_config": ckpt.get("train_config"),
            "tmskills_version": ckpt.get("tmskills_version"),
        }
        if ckpt.get("finetune") is not None:
            info["finetune"] = ckpt["finetune"]
        if ckpt.get("plant_layer") is not None:
            info["plant_layer"] = ckpt["plant_layer"]
        return cls(model.to(device), scaler, ckpt["static_inputs"], ckpt["dt_s"], info, precision)

    def save(self, path) -> None:
        save_checkpoint(
            path,
            make_checkpoint(
                self.model.cfg,
                self.model.state_dict(),
                self.scaler,
                self.static_inputs,
                self.dt_s,
                self.info.get("manifest_hash"),
                self.info.get("train_config"),
                self.info.get("finetune"),
                self.info.get("plant_layer"),
            ),
        )

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    def predict_power(self, skills: Skill | list[Skill], batch_size: int = 32):
        """Power (W) per control step: an (N,) array, or a list of them for a list of skills."""
        single = isinstance(skills, Skill)
        batch = [skills] if isinstance(skills, Skill) else skills
        arrays = [skill_arrays(s, self.static_inputs) for s in batch]
        power = self._predict(arrays, batch_size)
        return power[0] if single else power

    def predict_energy(self, skills: Skill | list[Skill], batch_size: int = 32):
        """(E(t) in J with E(0) = 0, total J) for a skill; (list of E(t), (K,) totals) for a list."""
        single = isinstance(skills, Skill)
        batch = [skills] if isinstance(skills, Skill) else skills
        energy = [energy_from_power(p, s.time_s) for p, s in zip(self.predict_power(batch, batch_size), batch)]
        totals = np.array([e[-1] for e in energy])
        return (energy[0], float(totals[0])) if single else (energy, totals)

    def predict_power_frame(self, df: pd.DataFrame, batch_size: int = 32) -> pd.Series:
        """Predicted power (W) for every row of a dataset frame, aligned with ``df.index``."""
        arrays = frame_arrays(df, self.static_inputs)
        out = np.empty(len(df))
        for a, p in zip(arrays, self._predict(arrays, batch_size)):
            out[a.rows] = p
        return pd.Series(out, index=df.index, name="power_pred_w")

    def _predict(self, arrays: list[SkillArrays], batch_size: int) -> list[np.ndarray]:
        """One forward pass per batch of skills of similar length, padded at the end.

        Batches of ~32 keep the activations in cache on a CPU (fastest there); pass more on a GPU.
        """
        for a in arrays:
            self._check_rate(a)
        order = sorted(range(len(arrays)), key=lambda i: -len(arrays[i]))
        out: list[np.ndarray | None] = [None] * len(arrays)
        model, dtype = self._inference_model, self._dtype
        with torch.inference_mode():
            for start in range(0, len(order), batch_size):
                idx = order[start : start + batch_size]
                x = np.zeros((len(idx), len(arrays[idx[0]]), len(self.scaler.feature_mean)), np.float32)
                for row, i in enumerate(idx):  # longest first: pad each skill at its end
                    x[row, : len(arrays[i])] = self.scaler.features(arrays[i].features)
                s = np.stack([self.scaler.static(arrays[i].static) for i in idx])
                z = model(torch.from_numpy(x).to(self.device, dtype), torch.from_numpy(s).to(self.device, dtype))
                power = self.scaler.decode(z.double()).cpu().numpy()
                for row, i in enumerate(idx):
                    out[i] = power[row, : len(arrays[i])]
        done = cast("list[np.ndarray]", out)  # every skill's row was written above
        if self.plant_layer is not None:
            done = [self._adapted(a, p) for a, p in zip(arrays, done)]
        return done

    def _adapted(self, a: SkillArrays, power: np.ndarray) -> np.ndarray:
        """The plant layer on one skill's network power (the plan's poses where it needs them)."""
        layer = self.plant_layer
        assert layer is not None  # _predict adapts only with a layer
        if layer.needs_plan and a.position_m is None:
            raise UserError(f"skill {a.skill_id!r}: the plant layer needs the planned poses, and none were given")
        return layer.apply(power, a.position_m, a.quat, a.twist, a.time_s)

    def _check_rate(self, a: SkillArrays) -> None:
        if len(a) > 1:
            dt = float(np.median(np.diff(a.time_s)))
            if abs(dt - self.dt_s) > 1e-3 * self.dt_s:
                raise UserError(
                    f"skill {a.skill_id!r} is sampled every {dt:g} s, but the "
                    f"estimator was trained at {self.dt_s:g} s; resample it"
                )
