"""A robot session from connection to stop: the steps every caller (command, tests, script) takes.

``connect`` -> ``plan`` (reach and limits, no motion) -> ``execute`` (a joint motion to the
start, then the torque loop) -> the run's :class:`tmskills.hardware.franka.RobotRun`. Every
way out of ``execute`` -- the end, a halt, a fault, Ctrl-C -- passes :func:`safe_stop`.
"""

from __future__ import annotations

import time

import numpy as np

from tmskills.budget import Budget
from tmskills.hardware import kinematics
from tmskills.hardware.franka import FrankaSkillRun, RobotRun, move_to_start, safe_stop, stop_signals
from tmskills.hardware.reach import ReachPlan, check_reach
from tmskills.skill import Skill


def connect(host: str, *, simulated: bool, ee_offset_m: float = 0.0):
    """A ``franky.Robot`` at ``host``; its EE frame moved ``ee_offset_m`` along its z axis (the
    pad face, if the EE configured in Desk is not there). Real-time scheduling is enforced on a
    real robot (libfranka refuses without it) and ignored for the simulator on loopback."""
    import franky

    config = franky.RealtimeConfig.Ignore if simulated else franky.RealtimeConfig.Enforce
    robot = franky.Robot(host, realtime_config=config)
    if ee_offset_m:
        ne_t_ee = np.eye(4)
        ne_t_ee[2, 3] = float(ee_offset_m)
        robot.set_ee(ne_t_ee.flatten(order="F").tolist())
        time.sleep(0.05)  # let a state with the new EE frame arrive
    return robot


def plan(robot, skill: Skill) -> ReachPlan:
    """The skill's start and its checks (:func:`check_reach`), once the robot's model is the
    kinematics the torque loop computes itself (:func:`kinematics.check_against_model`)."""
    state = robot.state
    kinematics.check_against_model(robot.model, state)
    return check_reach(robot.model, skill, state.q, state.F_T_EE, state.EE_T_K)


def execute(
    robot, skill: Skill, force, budget: Budget, reach: ReachPlan, *, speed_factor: float = 0.1, **options
) -> RobotRun:
    """Move to the start, run the skill in the torque loop, stop safely whatever happens.

    SIGTERM and SIGHUP take Ctrl-C's way (:func:`stop_signals`): during the torque loop a safe
    stop and a run whose record is kept, before it a safe stop and :class:`StopSignal`. An error
    in the move to the start is raised after the safe stop; after libfranka's "UDP receive:
    Timeout" (:data:`UDP_TIMEOUT`, seen now and then on a fresh franky-sim under load) do not
    retry on the same connection (a retry that way failed in a test run with "TCP send bytes:
    I/O error"): connect again (the command does, once)."""
    with stop_signals():
        try:
            move_to_start(robot, reach.q_start, speed_factor)
        except BaseException:
            safe_stop(robot)
            raise
        try:
            run = FrankaSkillRun(robot, skill, force, budget, q_posture=reach.q_start, **options)
        except BaseException:  # a signal or an error before the torque loop
            safe_stop(robot)
            raise
        return run.run()  # its own way out passes safe_stop


UDP_TIMEOUT = "UDP receive: Timeout"
