"""The virtual energy tank and the one definition of the power it pays.

Paper, eq. (tank): ``E(t) = E(0) - integral of xdot^T f_cntr dt + injected``, with the
valve ``sigma = 1 if E >= eps else 0`` switching the controller off when the tank is dry.

These functions are compiled with numba and called inside the 1 kHz loop; the
power label the data collector records and the energy the tank reports are both
the ``drawn_j`` computed here, so there is one definition of each.

**Ceiling.** ``E <= E_max`` (:data:`TANK_MAX_J` unless the gains say otherwise,
``UficGains.tank_max_j``): energy the environment pushes back (negative power) or an
injection beyond the ceiling is not stored but counted as refused (:func:`over_ceiling`),
as in the bounded energy tanks of Ferraguti et al. and Schindlbeck & Haddadin, so a tank
cannot later release what it gathered. A tank filled above it at the start keeps its start
as its ceiling (the ceiling is ``max(E_max, E(0))``). Why 1000 J: docs/physics.md, the tank.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, inline="always")
def valve(energy_j: float, epsilon_j: float) -> float:
    """sigma: 1.0 while the tank holds at least epsilon, else 0.0."""
    return 1.0 if energy_j >= epsilon_j else 0.0


# The default ceiling (J): five times the 200 J tank every default run starts with (collection,
# the safety experiments' scalar budget, tmskills franka), so that no wipe of the default
# dataset reaches it (docs/physics.md), and far below what a wrong tool offset gathered on
# franky-sim (200 -> 1,641 J).
TANK_MAX_J = 1000.0


@njit(cache=True, inline="always")
def over_ceiling(energy_j: float, max_j: float) -> float:
    """Energy above the ceiling (J, 0 while ``energy_j <= max_j``): not stored, refused."""
    return energy_j - max_j if energy_j > max_j else 0.0


@njit(cache=True, inline="always")
def controller_power(twist, wrench, qvel, tau_null) -> float:
    """Power (W) the controller delivers: ``xdot^T f_cntr + qdot^T tau_null``.

    ``f_cntr`` is the part of the Cartesian command that the tank pays for and the
    valve gates; ``tau_null`` is the null-space posture torque, which does work on
    the joints without moving the tool, so it is paid for in joint space.
    """
    p = 0.0
    for i in range(6):
        p += twist[i] * wrench[i]
    for i in range(qvel.shape[0]):
        p += qvel[i] * tau_null[i]
    return p
