"""What a job may spend: total energy and time, checked on the way in (one-line errors)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmskills.errors import UserError


@dataclass(frozen=True)
class JobLimits:
    """Energy (J) and time (s of robot time) the whole job may use; ``inf``: no limit."""

    energy_j: float = np.inf
    time_s: float = np.inf

    def __post_init__(self):
        for name, unit in (("energy_j", "J"), ("time_s", "s")):
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise UserError(f"the {name.split('_')[0]} limit must be a number of {unit}, got {value!r}") from None
            if np.isnan(value) or value <= 0:
                raise UserError(f"the {name.split('_')[0]} limit must be > 0 {unit} (or inf for none), got {value:g}")
            object.__setattr__(self, name, value)

    def to_dict(self) -> dict:
        return {k: (None if np.isinf(v) else v) for k, v in (("energy_j", self.energy_j), ("time_s", self.time_s))}
