"""The contact watch: halt the skill when the surface it presses on is gone.

Runs inside the compiled 1 kHz loop (:func:`tmskills.control.ufic._contact_watch`), on what a
real controller has at every tick: the load-compensated F/T force along the tool axis ``f_n``
and the TCP twist ``J qdot``, whose component along the tool axis ``v_n`` is the speed into
the surface. Both pass a first-order low-pass filter (time constant ``filter_s``: 5 ms) that
takes the edge off sensor noise. The rule, relative to the desired force ``f_d``:

1. **armed** once the force ramp is done (``force_ramp_s`` after the first touch) and the
   filtered force has reached ``arm_fraction * f_d`` (contact established; the approach, the
   ramp and skills with ``f_d = 0`` never trigger);
2. **triggered** after ``ticks`` consecutive ticks with

       filtered f_n < force_fraction * f_d     and     filtered v_n > speed_m_s;

3. **halted** ``latency_ticks`` later (0: the same tick): the valve is forced shut, the force
   integral reset and frozen (:mod:`tmskills.control.ufic`, "Halt"), until the next reset.

Why both conditions: a pad pressing on a surface does not move into it, whatever its force;
a pad that lost the surface is pushed into the void by the force loop and its force is
gone. Either alone happens briefly in an ordinary wipe (a force dip over a crest, a
normal-velocity transient); together, for ``ticks`` ms, they mean the surface is not there.
The thresholds' margins are measured by ``tmskills safety`` (``docs/safety.md``): on the 40
ordinary curved test wipes the lowest filtered force after arming stays far above
``0.3 f_d``, also with noise added to the F/T signal, and after contact loss the watch
halts within ~15 ms, before the pad has fallen a millimetre.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from tmskills.control import ufic


@dataclass(frozen=True)
class ContactWatch:
    """Thresholds of the contact watch (see the module docstring). Units: fractions of f_d,
    m/s, 1 kHz ticks."""

    force_fraction: float = 0.3
    speed_m_s: float = 0.005
    ticks: int = 3
    arm_fraction: float = 0.8
    filter_s: float = 0.005
    latency_ticks: int = 0

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"ContactWatch.{f.name} must be finite and >= 0, got {value}")
        if not 0.0 < self.force_fraction < self.arm_fraction:
            raise ValueError(
                "ContactWatch needs 0 < force_fraction < arm_fraction, got "
                f"{self.force_fraction} and {self.arm_fraction}"
            )
        if int(self.ticks) != self.ticks or self.ticks < 1:
            raise ValueError(f"ContactWatch.ticks must be a whole number >= 1, got {self.ticks}")
        if int(self.latency_ticks) != self.latency_ticks:
            raise ValueError(f"ContactWatch.latency_ticks must be whole, got {self.latency_ticks}")

    def pack(self, params: np.ndarray) -> None:
        """Write the watch into the loop's parameter vector (``None`` / :func:`disable`: off)."""
        params[ufic.P_WATCH_ON] = 1.0
        params[ufic.P_WATCH_FORCE] = self.force_fraction
        params[ufic.P_WATCH_SPEED] = self.speed_m_s
        params[ufic.P_WATCH_TICKS] = float(self.ticks)
        params[ufic.P_WATCH_ARM] = self.arm_fraction
        params[ufic.P_WATCH_LATENCY] = float(self.latency_ticks)
        params[ufic.P_WATCH_TAU] = self.filter_s


def disable(params: np.ndarray) -> None:
    params[ufic.P_WATCH_ON : ufic.P_WATCH_TAU + 1] = 0.0
