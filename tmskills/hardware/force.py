"""Where the pressing force comes from on a robot: one protocol, the robot's estimate, or yours.

The controller needs, every tick, the wrench the tool exerts on its surroundings in the tool
(EE) frame, load-compensated (its weight removed), N and N m; the pressing force ``f_n`` is
its z component (the tool axis points into the surface). Any object with
``wrench(state, R) -> (6,)`` serves (``state``: franky's ``RobotState`` of this tick, ``R``:
the EE rotation in the base frame). :class:`tmskills.hardware.sim.ContactForce` is franky-sim's.
"""

from __future__ import annotations

from typing import Callable, Protocol

import numpy as np


class ForceSource(Protocol):
    def wrench(self, state, R: np.ndarray) -> np.ndarray:
        """Tool-frame wrench the tool exerts (N, N m), load-compensated."""


class ExternalWrenchEstimate:
    """The robot's own estimate, ``O_F_ext_hat_K``: the external wrench on the robot at the K
    frame, in the base frame, from the joint torque sensors (libfranka compensates the load you
    set with ``set_load``). The tool exerts its opposite. Coarse (a few N) but needs no sensor;
    franky-sim reports 0 here."""

    def wrench(self, state, R: np.ndarray) -> np.ndarray:
        f = np.asarray(state.O_F_ext_hat_K, dtype=float)
        out = np.empty(6)
        out[:3] = -(R.T @ f[:3])
        out[3:] = -(R.T @ f[3:])
        return out


class CallbackForce:
    """A user's F/T sensor: ``read(state) -> (6,)`` already in the tool frame and
    load-compensated (most sensor drivers give the sensor frame: rotate it yourself). It runs in
    the 1 kHz callback: it must return within a few tens of microseconds (a cached reading)."""

    def __init__(self, read: Callable[[object], np.ndarray]):
        self._read = read

    def wrench(self, state, R: np.ndarray) -> np.ndarray:
        w = np.asarray(self._read(state), dtype=float)
        if w.shape != (6,):
            raise ValueError(f"the F/T callback returned shape {w.shape}, not (6,)")
        return w
