"""Recovery after a halt: back away from the surface under impedance, unable to push into it.

**The rule.** When the watch halts (or an approach finds no surface), the halt is lifted only
to retreat, and only under these conditions:

* the force reference is 0 (the force loop is off) and the feed-forward twist is 0;
* the stiffness is isotropic (``TRANSIT_STIFFNESS_N_M`` on every translational axis, the tool
  axis included), so the spring's force is ``K (x_d - x)``, parallel to the position error;
* the reference keeps the pad's tangential position and orientation at the halt and, every
  control period, is set ``LEAD_M`` *outside* the pad's measured position along the outward
  normal ``n``: ``(x_d - x) . n >= LEAD_M - |v| T > 0`` through the period, so the force has
  a component away from the surface and none toward it;
* it is paid from its own allowance: the tank is topped up once to ``ALLOWANCE_J`` and nothing
  more goes in until the retreat ends (``HEIGHT_M`` out, or ``MAX_S``).

With 3 mm of lead the spring pulls with ~3 N and the passive damping (63 N s/m) caps the
speed near 5 cm/s (0.5 mm per 10 ms period, well inside the lead): a slow, bounded move out.
"""

from __future__ import annotations

import numpy as np

from tmskills.area.transit import TRANSIT_STIFFNESS_N_M

LEAD_M = 0.003
HEIGHT_M = 0.03
ALLOWANCE_J = 0.3
MAX_S = 3.0


class Retreat:
    """The retreat's reference and allowance, period by period (module docstring)."""

    stiffness_n_m = TRANSIT_STIFFNESS_N_M

    def __init__(
        self, halt_pos_m, halt_quat, outward_normal, *, height_m: float = HEIGHT_M, allowance_j: float = ALLOWANCE_J
    ):
        self.origin = np.asarray(halt_pos_m, float).copy()
        self.quat = np.asarray(halt_quat, float).copy()
        n = np.asarray(outward_normal, float)
        self.normal = n / np.linalg.norm(n)
        self.height_m, self.allowance_j = float(height_m), float(allowance_j)
        self._paid = False
        self.injected_j = 0.0

    def height(self, tcp_pos_m) -> float:
        """How far the pad is out from where it halted, along the outward normal (m)."""
        return float(np.dot(np.asarray(tcp_pos_m) - self.origin, self.normal))

    def done(self, tcp_pos_m) -> bool:
        return self.height(tcp_pos_m) >= self.height_m

    def reference(self, tcp_pos_m, ticks: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(pos, quat, twist, force) for the next period's ``ticks`` 1 kHz ticks."""
        target = self.origin + (self.height(tcp_pos_m) + LEAD_M) * self.normal
        return (
            np.repeat(target[None], ticks, axis=0),
            np.repeat(self.quat[None], ticks, axis=0),
            np.zeros((ticks, 6)),
            np.zeros(ticks),
        )

    def inject_j(self, tank_energy_j: float) -> float:
        """Top the tank up to the allowance, once; nothing after."""
        if self._paid:
            return 0.0
        self._paid = True
        self.injected_j = max(0.0, self.allowance_j - float(tank_energy_j))
        return self.injected_j
