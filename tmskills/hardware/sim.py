"""A simulated Franka to try the robot back end on: franky-sim's FR3, a sprung pad, a box.

franky-sim (``franky_sim``) serves the libfranka protocol from a MuJoCo model of an FR3 on
a loopback address, so ``franky.Robot(hostname)`` talks to it as to a real robot. Here its
scene gets two additions before it starts, both built from the numbers of our own tool
(:mod:`tmskills.cell.tool`): a felt pad on a slide joint under the hand, its face
:data:`PAD_BELOW_EE_M` below franky-sim's EE frame (so the fingers stay clear of the box),
and a box whose top sits where the planar cell's surface sits (centre x = 0.52 m,
top z = 0.30 m), so the same planned skill runs on both.

franky-sim reports no external-force estimate (``O_F_ext_hat_K`` is 0), so the force comes
from :class:`ContactForce`: the pad's MuJoCo contact forces, read after every physics step.

**Time.** franky-sim's own loop (``SimulationServer.run_async``) steps the physics at wall-clock
rate whether or not a command came: a late callback leaves the previous torque applied, as a
real robot would (and libfranka would count the packet lost); runs are then not repeatable.
``lockstep=True`` (the default) runs :func:`_lockstep` instead, so that the simulated time
depends on nothing but the commands:

- while a motion runs, one state is out at a time: the physics steps once the command
  answering it has arrived (libfranka echoes the state's id; after ``command_timeout_s``, 1 s,
  it steps anyway, counted in :attr:`SimulatedFranka.missed_commands`), and the next state
  goes out after the step. At a motion's start the first state is sent again every
  :data:`RESEND_S` until answered (libfranka reads one to see the new mode): states answered
  twice would be two controller ticks on the same physics;
- with a pacer (``FrankaSkillRun(pacer=sim)``: :meth:`begin` before the torque loop,
  :meth:`answered` after each published torque) the next state also waits until the callback
  has published its torque for the last one: franky hands states to the Python callback
  asynchronously and sends whatever torque was published last;
- after a motion, :data:`SETTLE_STEPS` steps under franky-sim's holding controller, without
  reading the sockets; while no motion runs, states go out without stepping.

The same run twice then records the same bytes (``tests/test_hardware.py``). Slower than real
time on a loaded machine, never wrong.
"""

from __future__ import annotations

import select
import threading
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Any

import numpy as np

from tmskills.cell import tool
from tmskills.errors import UserError

PAD_BELOW_EE_M = 0.03  # pad face below franky-sim's EE frame (its fingertips' TCP)
PAD_NAME = "tmskills_pad"
BOX_NAME = "tmskills_box"
SETTLE_STEPS = 500  # physics steps after a motion, for the arm to come to rest
# franky-sim's holding controller (a joint PD) during the settle, with the wrist's damping
# lowered from franky-sim's 200 to 20 N m s/rad (joints 5-7): at 200 the FR3's light wrist rang
# at 1 kHz, joint 7 at its 12 N m limit and 0.08 rad/s when the torque loop took over, and
# franky ramps the first torques from that at max_delta_tau: 12 ms of a wrist torque not the
# controller's, braked by its rotational impedance (-0.1 ... -8.6 W in the first 50 ms). At
# 20: 0 N m, 0.003 rad/s, +0.005 ... +0.020 W (docs/franka.md, the start transient). Joint
# motions keep franky-sim's gains (with these, their first motion often timed out).
SETTLE_KV = (450.0, 450.0, 350.0, 350.0, 20.0, 20.0, 20.0)
RESEND_S = 0.005  # a motion's first state is sent again if unanswered this long


def require_franky():
    """Import franky and franky-sim, or say in one line how to get them."""
    try:
        import franky  # noqa: F401
        import franky_sim  # noqa: F401
    except ImportError as exc:
        raise UserError(f"the Franka back end needs the [franka] extra: pip install -e '.[franka]' ({exc})") from None


@dataclass(frozen=True)
class Box:
    """The surface to wipe: an axis-aligned box (world = robot base, m). Default: the planar
    cell's surface, a 0.4 m square patch centred at (0.52, 0) with its top at z = 0.30 m.
    ``board_drop_m``: a rigid board that far below the box's top, as long as the box in x and
    0.3 m past each of its y edges (the paper's contact-loss experiment: a skill that runs off
    the box's edge falls onto it; not beyond its x edges, where the robot's base stands)."""

    centre_xy: tuple[float, float] = (0.52, 0.0)
    half_size_xy: tuple[float, float] = (0.2, 0.2)
    top_z: float = 0.30
    friction: float = 0.4
    board_drop_m: float | None = None

    def contains(self, x: float, y: float) -> bool:
        return abs(x - self.centre_xy[0]) <= self.half_size_xy[0] and abs(y - self.centre_xy[1]) <= self.half_size_xy[1]


def _add_pad(scene: ET.Element, robot_prefix: str, friction: float) -> None:
    """Our tool's sprung felt pad under franky-sim's hand (its body ``<prefix>hand``)."""
    hand = next((b for b in scene.iter("body") if b.get("name") == f"{robot_prefix}hand"), None)
    if hand is None:
        raise RuntimeError("franky-sim's scene has no hand body to mount the pad on")
    face = tool.PAD_FACE_FROM_FLANGE_M + PAD_BELOW_EE_M
    pad = ET.SubElement(hand, "body", name=f"{PAD_NAME}_body", pos=f"0 0 {face - tool.PAD_HALF_THICKNESS_M}")
    ET.SubElement(pad, "inertial", pos="0 0 0", mass=str(tool.PAD_MASS_KG), diaginertia="5e-6 5e-6 1e-5")
    ET.SubElement(
        pad,
        "joint",
        name=f"{PAD_NAME}_spring",
        type="slide",
        axis="0 0 1",
        range=f"{-tool.PAD_TRAVEL_M} {tool.PAD_TRAVEL_M}",
        limited="true",
        stiffness=str(tool.PAD_SPRING_N_M),
        damping=str(tool.PAD_DAMPING_N_S_M),
    )
    ET.SubElement(
        pad,
        "geom",
        name=PAD_NAME,
        type="cylinder",
        size=f"{tool.PAD_RADIUS_M} {tool.PAD_HALF_THICKNESS_M}",
        solref=" ".join(map(str, tool.PAD_SOLREF)),
        solimp=" ".join(map(str, tool.PAD_SOLIMP)),
        priority=str(tool.PAD_PRIORITY),
        condim=str(tool.PAD_CONDIM),
        friction=f"{friction} 0.005 0.0001",
        rgba="0.1 0.4 0.9 1",
        contype="1",
        conaffinity="1",
    )
    # The pad's own shaft: nothing else of the hand reaches below the fingertips.
    ET.SubElement(
        hand,
        "geom",
        type="cylinder",
        size=f"0.012 {PAD_BELOW_EE_M / 2 + 0.01}",
        pos=f"0 0 {tool.PAD_FACE_FROM_FLANGE_M + PAD_BELOW_EE_M / 2 - 0.01}",
        contype="0",
        conaffinity="0",
        rgba="0.5 0.5 0.55 1",
    )


def _add_box(worldbody: ET.Element, box: Box) -> None:
    hx, hy = box.half_size_xy
    hz = box.top_z / 2
    body = ET.SubElement(worldbody, "body", name=f"{BOX_NAME}_body", pos=f"{box.centre_xy[0]} {box.centre_xy[1]} {hz}")
    ET.SubElement(
        body,
        "geom",
        name=BOX_NAME,
        type="box",
        size=f"{hx} {hy} {hz}",
        friction=f"{box.friction} 0.005 0.0001",
        rgba="0.6 0.55 0.5 1",
    )
    if box.board_drop_m is not None:
        thick = 0.005
        ET.SubElement(
            worldbody,
            "geom",
            name=f"{BOX_NAME}_board",
            type="box",
            size=f"{hx} {hy + 0.3} {thick}",
            pos=f"{box.centre_xy[0]} {box.centre_xy[1]} {box.top_z - box.board_drop_m - thick}",
            friction=f"{box.friction} 0.005 0.0001",
            rgba="0.35 0.3 0.3 1",
        )


class ContactForce:
    """Force source of the simulated robot: the wrench the pad exerts on what it touches, from
    MuJoCo's contact forces (a simulated wrist F/T sensor, load-compensated by construction).

    The simulator calls :meth:`_after_step` after every physics step (its post-step callback, in
    the server's thread); the lockstep driver stamps that reading with the id of the state it
    sends next (:meth:`_stamp`; libfranka's ``state.time`` is that id in ms), and the controller
    reads the reading of the state it was given, so the two threads never share a half-written
    step. Without stamps (franky-sim's own wall-clock loop) it reads the latest reading.
    """

    def __init__(self, pad_geom: int, keep: int = 256):
        import mujoco

        self._mujoco = mujoco
        self._pad = pad_geom
        self._keep = keep
        self._latest = np.zeros(3)
        self._stamped = np.zeros((keep, 3))
        self._stamp_id = np.full(keep, -1, dtype=np.int64)
        self._f6 = np.zeros(6)

    def _after_step(self, sim) -> None:
        m, d = sim.model, sim.data
        total = np.zeros(3)
        for i in range(d.ncon):
            c = d.contact[i]
            if c.geom1 != self._pad and c.geom2 != self._pad:
                continue
            self._mujoco.mj_contactForce(m, d, i, self._f6)
            # The force geom2 exerts on geom1 is -frame^T f (frame rows: normal from geom1 to
            # geom2, then the tangents); the pad exerts the opposite on what it touches.
            f = c.frame.reshape(3, 3).T @ self._f6[:3]
            total += f if c.geom1 == self._pad else -f
        self._latest = total

    def _stamp(self, message_id: int) -> None:
        slot = message_id % self._keep
        self._stamped[slot] = self._latest
        self._stamp_id[slot] = message_id

    def pad_force_world(self, message_id: int | None = None) -> np.ndarray:
        """Force the pad exerts on its surroundings (world frame, N) in the state ``message_id``
        (None, or a state never stamped: the latest reading)."""
        if message_id is not None:
            slot = message_id % self._keep
            if self._stamp_id[slot] == message_id:
                return self._stamped[slot].copy()
        return self._latest.copy()

    in_base_frame = True

    def read(self, state, out: np.ndarray) -> None:
        """The force the pad exerts (base frame, N) in this state; its torques are not modelled: 0."""
        out[:3] = self.pad_force_world(int(round(state.time.to_sec() * 1000.0)))
        out[3:] = 0.0


class SimulatedFranka:
    """franky-sim's FR3 with our pad and a box, served on a loopback address (a context manager).

    ``hostname`` is what ``franky.Robot`` connects to; :attr:`force` is its F/T source;
    ``lockstep`` chooses how simulated time advances (module docstring).
    """

    def __init__(
        self,
        box: Box | None = Box(),
        *,
        lockstep: bool = True,
        command_timeout_s: float = 1.0,
        pad_friction: float | None = None,
    ):
        require_franky()
        self.box = box
        self.lockstep = bool(lockstep)
        self.command_timeout_s = float(command_timeout_s)
        self.missed_commands = 0
        self.missed_answers = 0
        self.resent_states = 0
        self.torque_resets = 0
        self._pace_next = False  # begin() was called: pace the next motion
        self._answered_id = -1  # the last state whose torque was published
        self._answer = threading.Event()
        self._idle = threading.Event()  # no motion runs, none settles
        self.steps = 0
        self._pad_friction = (box.friction if box is not None else 0.4) if pad_friction is None else pad_friction
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # franky-sim's MujocoSimulator and SimulationServer (the package carries no annotations)
        self._sim: Any = None
        self._server: Any = None
        self.hostname: str | None = None
        self.force: ContactForce | None = None
        self.error: BaseException | None = None
        self.error_traceback = ""

    def __enter__(self) -> SimulatedFranka:
        import mujoco
        from franky_sim import SimulationServer
        from franky_sim.mujoco_simulator import MujocoSimulator

        self._sim = MujocoSimulator(enable_visualization=False)
        self._sim.init()
        try:
            robot = self._sim.add_robot()
            _add_pad(self._sim.scene, "robot0_", self._pad_friction)
            if self.box is not None:
                _add_box(self._sim.worldbody, self.box)
            self._server = SimulationServer(self._sim, hostname_candidates=["127.0.0.1"])
            self._server.init()
            pad = mujoco.mj_name2id(self._sim.model, mujoco.mjtObj.mjOBJ_GEOM, PAD_NAME)
            self.force = ContactForce(pad)
            self._sim.register_post_step_callback(self.force._after_step)
            self.hostname = robot.hostname
            if self.lockstep:
                self._thread = threading.Thread(target=self._run_lockstep, daemon=True)
                self._thread.start()
            else:
                self._server.run_async()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self._server is not None:
            self._server.cleanup()
            self._server = None
        if self._sim is not None and not self._sim.is_cleaned_up:
            self._sim.cleanup()

    # ---- the pacer protocol of tmskills.hardware.franka.FrankaSkillRun (lockstep only)
    def begin(self) -> None:
        """The next motion is a torque loop that answers every state (see :func:`_lockstep`);
        returns once the last motion's settle is over."""
        if not self._idle.wait(self.command_timeout_s * 10):
            raise RuntimeError("franky-sim did not come to rest after the last motion")
        self._pace_next = True

    def answered(self, state) -> None:
        """The controller published its torque for ``state`` (called in franky's callback)."""
        self._answered_id = int(round(state.time.to_sec() * 1000.0))
        self._answer.set()

    def _wait_for_answer(self, state_id: int, poll, motion: int) -> None:
        """Until the callback answered ``state_id``, the motion ended (its last command needs no
        answer: libfranka waits for a state then, and gives up after 1 s), or the timeout."""
        rs = self._server.robot_servers[0]
        deadline = time.perf_counter() + self.command_timeout_s
        while self._answered_id < state_id and not self._stop.is_set():
            if time.perf_counter() >= deadline:
                self.missed_answers += 1
                return
            self._answer.wait(0.002)
            self._answer.clear()
            poll()
            if rs.current_motion_id != motion:
                return

    @property
    def model(self):
        """The running MuJoCo model (for tests that look inside)."""
        return self._sim.model

    @property
    def data(self):
        return self._sim.data

    def _run_lockstep(self) -> None:
        try:
            _lockstep(self)
        except BaseException as exc:  # keep it for the test or command to report
            import traceback

            self.error = exc
            self.error_traceback = traceback.format_exc()


def _step(simulated: SimulatedFranka) -> None:
    """One physics step. franky-sim refuses to finish a step for which no joint torque was set
    at the step's time ("Cannot infer tau_J_d"); this happened now and then between franky's
    motions (cause not found): the server's mode then sets it once more, and it is counted."""
    rs = simulated._server.robot_servers[0]
    robot = rs.robot
    tau = robot._tracked_state_components["tau_J_d"]
    if not tau.has_explicit_value(robot._BaseRobot__t):
        simulated.torque_resets += 1
        rs._post_process_commands()
    simulated._server.sim.step()
    simulated.steps += 1


def _settle(simulated: SimulatedFranka, poll) -> None:
    """After a motion, :data:`SETTLE_STEPS` steps under franky-sim's own holding controller:
    its joint PD lags a joint motion, and a robot frozen while still moving would hand the
    next motion a moving arm (a real robot ends a joint motion at rest). The sockets are read
    meanwhile (libfranka gives up on a TCP command unanswered for 1 s); a paced run's torque
    loop starts only after the settle (:meth:`SimulatedFranka.begin` waits), since a motion
    started mid-settle switches franky-sim's controller at a step that depends on the
    client's timing (measured: runs then differed from there on)."""
    rs = simulated._server.robot_servers[0]
    force = simulated.force
    assert force is not None  # made by __enter__, before any motion
    gains = rs.robot.kv
    rs.robot.kv = np.array(SETTLE_KV)
    try:
        for _ in range(SETTLE_STEPS):
            poll()
            _step(simulated)
            force._stamp(rs._FrankaServer__message_id)
            rs.send_state()
    finally:
        rs.robot.kv = gains


def _lockstep(simulated: SimulatedFranka) -> None:
    """Step the physics once per command while a motion runs; send states always (module doc)."""
    server = simulated._server
    rs = server.robot_servers[0]
    force = simulated.force
    assert force is not None  # made by __enter__, before the thread starts

    def wait_for_udp() -> None:
        # Wait in select (the GIL released), not in a polling loop: the controller's
        # callback runs in this process too, and its timing must not pay for ours.
        select.select([rs._FrankaServer__udp_socket], [], [], 0.002)

    def poll() -> bool:
        rs.process_commands()
        return bool(rs._FrankaRobotServer__has_new_command)

    def answered(state_id: int) -> bool:
        """The latest command answers the state ``state_id`` (libfranka echoes its id)."""
        return rs._FrankaRobotServer__current_control_command.message_id >= state_id

    def send() -> int:
        state_id = rs._FrankaServer__message_id
        force._stamp(state_id)
        rs.send_state()
        return state_id

    poll()
    _step(simulated)  # franky-sim builds its first state from a step
    motion, in_loop, paced, sent, sent_at = 0, False, False, -1, None
    while not simulated._stop.is_set():
        got = poll()
        if rs.current_motion_id != motion:  # a motion began (or ended)
            simulated._idle.clear()
            if motion > 0 and in_loop:
                _settle(simulated, poll)
            motion, in_loop, sent_at = rs.current_motion_id, False, None
            paced, simulated._pace_next = motion > 0 and simulated._pace_next, False
        if motion == 0:  # no motion: states go out unstepped
            simulated._idle.set()
            time.sleep(0.001)
            sent = send()
            continue
        if not in_loop:
            # libfranka starts a motion's loop on the first state that shows the new mode and
            # answers it. One state out at a time, so that exactly one is answered: a second
            # one, unstepped, would be a second controller tick on the same physics.
            if got and sent_at is not None and answered(sent):
                in_loop = True
            else:
                if sent_at is None or time.perf_counter() - sent_at > RESEND_S:
                    simulated.resent_states += sent_at is not None
                    sent, sent_at = send(), time.perf_counter()
                wait_for_udp()
                continue
        deadline = time.perf_counter() + simulated.command_timeout_s
        while not (got and answered(sent)) and time.perf_counter() < deadline and not simulated._stop.is_set():
            wait_for_udp()
            got = poll() or got
        if rs.current_motion_id != motion:  # the motion's last command: no step for it
            continue
        if not (got and answered(sent)):
            simulated.missed_commands += 1
        _step(simulated)
        if paced:
            # franky hands each state to the callback asynchronously and sends the torque
            # published last: wait for this state's torque, so the next command carries it.
            simulated._wait_for_answer(sent, poll, motion)
        sent = send()
