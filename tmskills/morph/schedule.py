"""Energy schedule: fill the tank step by step with what the learned model says the next step needs.

Policy (Zhang et al., *Tactile-Morph Skills*, Sec. "energy injection"): before control step
``k`` the tank is raised to

    target_k = (1 + margin) * max(e_k, 0) + eps + refill_k        [J]
    inject_k = max(0, target_k - E_k)

where ``e_k`` is the predicted energy of the next ``lookahead_steps`` steps (row ``k`` of the
power trajectory is the step that is about to run, :mod:`tmskills.execute`) and ``eps`` the
valve threshold. **Refill on demand**: if the previous step drew more than predicted, the
excess is added, bounded by ``refill_factor * max(e_k, 0)`` and by ``refill_cap_j``:

    refill_k = min(max(0, drawn_{k-1} - e_{k-1}), refill_factor * max(e_k, 0), refill_cap_j)

Safety argument. Energy only enters the tank by injection, so after the injection the tank
holds at most ``max(E_k, target_k)``; since ``E_k`` is what the previous target left, the tank
never holds more than ``(1 + margin + refill_factor) * max_k e_k + eps`` (and at most
``refill_cap_j`` above the plain target). That bound -- a few millijoules for a wipe, not the
200 J of an ample tank -- is all the controller can release in one step when contact is lost;
over the rest of the skill it can release no more than the *predicted* energy of the rest of
the skill (plus margin and refill), and the passive damping ``-D xdot`` (outside the tank)
brakes the arm meanwhile. Refill is what trades safety for tracking: a fall also makes the
draw run ahead of the prediction, so it is bounded relative to the prediction, never open.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmskills.control import UficGains

MAX_INJECT_J = 1.0  # the environment's action bound for one step


@dataclass
class EnergySchedule:
    """Per-step injection policy from a predicted energy per step (J, row k = step k).

    Use as ``execute_skill(env, skill, tank_energy_j=0.0, injection=schedule)``.
    """

    step_energy_j: np.ndarray
    margin: float = 0.10
    lookahead_steps: int = 1
    refill_factor: float = 1.0
    refill_cap_j: float = 0.01
    epsilon_j: float = UficGains().tank_epsilon_j

    def __post_init__(self):
        self.step_energy_j = np.asarray(self.step_energy_j, dtype=float).ravel()
        if not np.all(np.isfinite(self.step_energy_j)):
            raise ValueError("predicted energy contains NaN or inf")
        if self.margin < 0 or self.refill_factor < 0 or self.refill_cap_j < 0:
            raise ValueError("margin, refill_factor and refill_cap_j must be >= 0")
        if self.lookahead_steps < 1:
            raise ValueError(f"lookahead_steps must be at least 1, got {self.lookahead_steps}")
        # e_k: predicted energy of steps k .. k+L-1 (zero past the skill's end).
        padded = np.concatenate([self.step_energy_j, np.zeros(self.lookahead_steps)])
        csum = np.concatenate([[0.0], np.cumsum(padded)])
        n = len(self.step_energy_j)
        self.ahead_j = csum[self.lookahead_steps:self.lookahead_steps + n] - csum[:n]

    @classmethod
    def from_power(cls, power_w: np.ndarray, dt_s: float, **options) -> "EnergySchedule":
        """From a predicted power trajectory (W per control step of ``dt_s`` s)."""
        return cls(np.asarray(power_w, dtype=float) * float(dt_s), **options)

    def predicted_j(self, k: int) -> float:
        """max(e_k, 0): the predicted energy the schedule pays for before step k (J)."""
        return max(float(self.ahead_j[k]), 0.0) if 0 <= k < len(self.ahead_j) else 0.0

    def target_j(self, k: int, info: dict | None = None) -> float:
        """Tank energy the schedule aims for before step ``k`` (J)."""
        target = (1.0 + self.margin) * self.predicted_j(k) + self.epsilon_j
        if info is not None and k >= 1:
            predicted_prev = float(self.step_energy_j[k - 1]) if k - 1 < len(self.step_energy_j) else 0.0
            excess = max(0.0, float(info.get("energy_drawn", 0.0)) - predicted_prev)
            target += min(excess, self.refill_factor * self.predicted_j(k), self.refill_cap_j)
        return target

    def bound_j(self, k: int) -> float:
        """The most the tank can hold right after the injection before step ``k``, given it
        held no more than the previous bound (J): the safety limit of the docstring."""
        return (1.0 + self.margin + self.refill_factor) * self.predicted_j(k) + self.epsilon_j

    def __call__(self, k: int, info: dict) -> float:
        tank_j = float(info["tank_energy"])
        return float(min(MAX_INJECT_J, max(0.0, self.target_j(k, info) - tank_j)))


@dataclass(frozen=True)
class Budget:
    """How a rollout is given its energy: an initial tank and (optionally) a per-step injection."""

    name: str
    tank_initial_j: float
    injection: EnergySchedule | None = None


def scalar_budget(name: str, energy_j: float) -> Budget:
    """The paper's baselines: the whole budget in the tank at the start, nothing injected."""
    if not np.isfinite(energy_j) or energy_j < 0:
        raise ValueError(f"energy budget must be finite and >= 0, got {energy_j}")
    return Budget(name, float(energy_j))


def scheduled_budget(name: str, schedule: EnergySchedule) -> Budget:
    """An empty tank filled step by step by ``schedule``."""
    return Budget(name, 0.0, schedule)
