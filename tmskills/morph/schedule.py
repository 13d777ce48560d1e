"""Energy schedule: fill the tank step by step with what the learned model says the next step needs.

The tactile-morph idea (Zhang et al., *Tactile-Morph Skills*): the tank receives the
predicted energy distribution of the skill as the skill runs, instead of one scalar budget
at the start. Before control step ``k`` the tank ``E_k`` is raised to

    target_k = (1 + margin) * max(e_k, 0) + eps + refill_k        [J]
    inject_k = max(0, target_k - E_k)

where ``e_k`` is the predicted energy of the next ``lookahead_steps`` steps (row ``k`` of the
power trajectory is the step about to run, :mod:`tmskills.execute`) and ``eps`` the valve
threshold.

**Refill on demand.** If the previous step drew more than predicted -- or its valve shut,
so it drew only what it was given and its demand is unknown -- the excess is added, bounded:

    refill_k = min(excess_{k-1}, refill_factor * max(e_k, 0) + refill_floor_j, refill_cap_j)

The floor lets the force loop act where the model predicts nothing or a refund (pressing at
rest draws about zero on average but not in every 1 ms tick). Refill is granted only while
the pad is in contact, or before it first touched (the approach): once contact is made and
lost, a draw that runs ahead of the prediction is a fall, and refill would feed it.

**Safety argument.** Energy enters the tank only by injection (and by refunds: negative
power, rarely below -0.1 W). The schedule tops up to ``target_k``, never beyond, and
``target_k <= bound_j(k) = (1 + margin) e_k + eps + min(refill_factor e_k + floor, cap)``,
a few millijoules for a wipe instead of the 200 J of an ample tank. So the tank never holds
more than the largest recent bound (plus refunds): that is all the controller can release
in one step after contact loss, and over the rest of the skill it can release no more than
the *predicted* energy of the rest of the skill plus the margin, while the passive damping
``-D xdot`` (outside the tank) brakes the arm. This limits how fast the arm can fall; it
does not stop a fall: the schedule keeps paying the planned wipe's power until the plan ends.

**Stopping the fall: the contact watch** (``contact_watch``, on by default; ``None`` for the
ablation). The schedule carries a :class:`tmskills.control.ContactWatch`, which the
environment runs inside its 1 kHz loop (``execute_skill`` and :class:`ScheduledTank` pass it
on): when the measured force has dropped below ``0.3 f_d`` while the pad moves into the
surface for 3 ms in a row, the controller halts -- valve forced shut, force integral reset
and frozen -- and from then on the schedule injects nothing (``info["halted"]``). The
passive damping brakes the arm within millimetres (``docs/safety.md``).

**The margin** is a constant (default +10 %) or calibrated: ``from_power(...,
calibration=cal)`` takes ``cal.margin`` from :mod:`tmskills.morph.calibration`, the
split-conformal bound of a skill's true over its predicted energy on the validation split,
so that the planned injections ``(1 + margin) sum_k max(e_k, 0)`` cover the whole skill's
energy for a stated fraction (95 %) of unseen skills.

Injected energy, documented bound (tested): before step ``k`` the schedule injects
``0 <= inject_k <= bound_j(k) - E_k`` (if positive), so the tank after injection holds at
most ``max(E_k, bound_j(k))``; nothing once halted. ``refilled_j`` / ``refill_steps`` count
what came from refill on demand in the rollout.

**A budget** (:class:`tmskills.budget.Budget`): the tank starts at the valve threshold
(``tank_initial_j = epsilon_j``), :meth:`EnergySchedule.reset` begins a rollout and
:meth:`EnergySchedule.inject_j` is its only call with an effect (it records whether the pad
has touched, and what refill paid); ``predicted_j``, ``target_j`` and ``bound_j`` are queries.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmskills.control import ContactWatch, UficGains
from tmskills.errors import UserError
from tmskills.limits import MARGIN_MAX, MAX_INJECT_J


@dataclass
class EnergySchedule:
    """Per-step injection policy from a predicted energy per step (J, row k = step k).

    A :class:`tmskills.budget.Budget`: use as ``execute_skill(env, skill, schedule)``.
    """

    step_energy_j: np.ndarray
    margin: float = 0.10
    lookahead_steps: int = 1
    refill_factor: float = 1.0
    refill_floor_j: float = 0.001
    refill_cap_j: float = 0.01
    refill_in_contact_only: bool = True
    epsilon_j: float = UficGains().tank_epsilon_j
    contact_watch: ContactWatch | None = ContactWatch()

    def __post_init__(self):
        self.step_energy_j = np.asarray(self.step_energy_j, dtype=float).ravel()
        if not np.all(np.isfinite(self.step_energy_j)):
            raise UserError("predicted energy contains NaN or inf")
        if not (np.isfinite(self.margin) and -1.0 < self.margin <= MARGIN_MAX):
            raise UserError(
                f"margin must be in (-1, {MARGIN_MAX:g}] (a factor 1 + margin > 0, at most "
                f"{1 + MARGIN_MAX:g}), got {self.margin}"
            )
        if min(self.refill_factor, self.refill_floor_j, self.refill_cap_j) < 0:
            raise UserError("refill_factor, refill_floor_j and refill_cap_j must be >= 0")
        if self.contact_watch is not None and not isinstance(self.contact_watch, ContactWatch):
            raise UserError(f"contact_watch must be a ContactWatch or None, got {self.contact_watch!r}")
        if self.lookahead_steps < 1:
            raise UserError(f"lookahead_steps must be at least 1, got {self.lookahead_steps}")
        # e_k: predicted energy of steps k .. k+L-1 (zero past the skill's end).
        padded = np.concatenate([self.step_energy_j, np.zeros(self.lookahead_steps)])
        csum = np.concatenate([[0.0], np.cumsum(padded)])
        n = len(self.step_energy_j)
        self.ahead_j = csum[self.lookahead_steps : self.lookahead_steps + n] - csum[:n]
        self.reset()

    @classmethod
    def from_power(cls, power_w: np.ndarray, dt_s: float, *, calibration=None, **options) -> EnergySchedule:
        """From a predicted power trajectory (W per control step of ``dt_s`` s).

        ``calibration`` (a :class:`tmskills.morph.calibration.Calibration`) sets the margin.
        """
        if calibration is not None:
            if "margin" in options:
                raise UserError("give a margin or a calibration, not both")
            options["margin"] = calibration.margin
        return cls(np.asarray(power_w, dtype=float) * float(dt_s), **options)

    @property
    def tank_initial_j(self) -> float:
        """The valve threshold: the tank is open and holds nothing to spend."""
        return self.epsilon_j

    def reset(self) -> None:
        """A rollout begins: the pad has not touched a surface, nothing was refilled."""
        self._touched = False
        self.refilled_j = 0.0
        self.refill_steps = 0

    def predicted_j(self, k: int) -> float:
        """max(e_k, 0): the predicted energy the schedule pays for before step k (J)."""
        return max(float(self.ahead_j[k]), 0.0) if 0 <= k < len(self.ahead_j) else 0.0

    def target_j(self, k: int, info: dict | None = None) -> float:
        """Tank energy the schedule aims for before step ``k`` (J), with the refill on demand
        that ``info`` of step ``k - 1`` earns (none without it)."""
        return self._target_and_refill_j(k, info)[0]

    def _target_and_refill_j(self, k: int, info: dict | None) -> tuple[float, float]:
        target = (1.0 + self.margin) * self.predicted_j(k) + self.epsilon_j
        refill = 0.0
        if info is not None and k >= 1 and self._may_refill(info):
            predicted_prev = float(self.step_energy_j[k - 1]) if k - 1 < len(self.step_energy_j) else 0.0
            # A step whose valve shut drew only what it was given: its demand is unknown.
            starved = int(info.get("valve_closed_steps", 0)) > 0
            excess = np.inf if starved else float(info.get("energy_drawn", 0.0)) - predicted_prev
            allowance = min(self.refill_factor * self.predicted_j(k) + self.refill_floor_j, self.refill_cap_j)
            refill = min(max(excess, 0.0), allowance)
            target += refill
        return target, refill

    def _may_refill(self, info: dict) -> bool:
        """Refill while the pad is on a surface or has not touched one yet (the approach).

        Contact lost after touching is how a fall starts: no refill may feed it.
        """
        in_contact = bool(info.get("contact", False))
        return in_contact or not self._touched or not self.refill_in_contact_only

    def bound_j(self, k: int) -> float:
        """The most ``target_j`` can be before step ``k``, whatever was drawn (J)."""
        e = self.predicted_j(k)
        allowance = min(self.refill_factor * e + self.refill_floor_j, self.refill_cap_j)
        return (1.0 + self.margin) * e + self.epsilon_j + allowance

    def inject_j(self, k: int, info: dict) -> float:
        """Energy to inject before step ``k`` (J): up to :meth:`target_j`, nothing once halted.

        Advances the rollout: it notes whether the pad has touched, and what refill paid.
        """
        if info.get("halted", False):
            return 0.0  # the skill was halted (contact lost): nothing more goes in
        tank_j = float(info["tank_energy"])
        target_j, refill_j = self._target_and_refill_j(k, info)
        inject = float(min(MAX_INJECT_J, max(0.0, target_j - tank_j)))
        self._touched = self._touched or bool(info.get("contact", False))
        refill = min(inject, refill_j)
        if refill > 0.0:
            self.refilled_j += refill
            self.refill_steps += 1
        return inject
