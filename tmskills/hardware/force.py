"""Where the pressing force comes from on a robot: one protocol, the robot's estimate, or yours.

The controller needs, every tick, the wrench the tool exerts on its surroundings,
load-compensated (its weight removed), N and N m; the pressing force ``f_n`` is its z component
in the tool (EE) frame (the tool axis points into the surface). Any object with
``read(state, out)`` serves: it writes that wrench into ``out`` (6), in the robot's base frame
if its ``in_base_frame`` is true, else in the tool frame (``state``: franky's ``RobotState`` of
this tick). The callback's compiled tick rotates it (one Python call per tick, no temporaries).
:class:`tmskills.hardware.sim.ContactForce` is franky-sim's.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np


class ForceSource(Protocol):
    in_base_frame: bool

    def read(self, state, out: np.ndarray) -> None:
        """Write the wrench the tool exerts (N, N m), load-compensated, into ``out``."""


class ExternalWrenchEstimate:
    """The robot's own estimate, ``O_F_ext_hat_K``: the external wrench on the robot at the K
    frame, in the base frame, from the joint torque sensors (libfranka compensates the load you
    set with ``set_load``). The tool exerts its opposite. Coarse (a few N) but needs no sensor;
    franky-sim reports 0 here."""

    in_base_frame = True

    def read(self, state, out: np.ndarray) -> None:
        np.negative(state.O_F_ext_hat_K, out=out)


class CallbackForce:
    """A user's F/T sensor: ``read(state) -> (6,)`` already in the tool frame and
    load-compensated (most sensor drivers give the sensor frame: rotate it yourself). It runs in
    the 1 kHz callback: it must return within a few microseconds (a cached reading)."""

    in_base_frame = False

    def __init__(self, read: Callable[[object], np.ndarray]):
        self._read = read

    def read(self, state, out: np.ndarray) -> None:
        w = np.asarray(self._read(state), dtype=float)
        if w.shape != (6,):
            raise ValueError(f"the F/T callback returned shape {w.shape}, not (6,)")
        out[:] = w
