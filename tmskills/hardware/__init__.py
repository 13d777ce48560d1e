"""The robot back end: planned skills on a Franka through franky (the optional [franka] extra).

:mod:`~tmskills.hardware.franka` runs a skill with the simulation's controller
(:func:`tmskills.control.ufic.control_tick`); :mod:`~tmskills.hardware.force` says where the
force comes from; :mod:`~tmskills.hardware.reach` checks the skill against the robot's reach
and limits; :mod:`~tmskills.hardware.record` writes what ran as a dataset;
:mod:`~tmskills.hardware.sim` serves franky-sim's simulated FR3 with a box to wipe.
Importing this package needs nothing; franky is imported where it is used.
"""
