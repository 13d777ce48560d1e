"""Learning tasks on the wiping simulator: Gymnasium environments with normalised actions and
rewards that say what the paper cares about, and the scripted baselines they are compared with.

* ``tmskills/WipeDirt-v1`` (:class:`WipeDirtEnv`): wipe a dirty surface within a force band.
* ``tmskills/TankSchedule-v1`` (:class:`TankScheduleEnv`): choose the tank's injection while a
  planned skill runs: track the force, hold little energy, never hit the board after a drop-off.

They sit above everything else in the data flow (cell -> control -> env -> skills -> data ->
learn -> morph -> tasks): the tasks plan skills and the baselines use the learned schedule.
"""

from tmskills.tasks.tank_schedule import TankScheduleEnv
from tmskills.tasks.wipe_dirt import WipeDirtEnv

__all__ = ["TankScheduleEnv", "WipeDirtEnv"]
