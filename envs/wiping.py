"""``tmskills/Wiping-v0``: a torque-controlled Panda wiping a surface under UFIC and an energy tank."""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.utils import RecordConstructorArgs

from tmskills.cell.geometry import mat_to_quat, quat_mul, quat_to_mat, rotvec_to_quat, tool_rotation
from tmskills.cell.ik import solve_ik
from tmskills.cell.robot import DQ_MAX
from tmskills.cell.scene import build_cell
from tmskills.cell.surfaces import Surface, get_surface
from tmskills.control import ContactWatch, PeriodStats, Ticks, UficController, UficGains, ufic
from tmskills.control.controller import period_stats
from tmskills.envs import faults, periods
from tmskills.envs.checks import (
    RENDER_MODES,
    EpisodeGuard,
    check_action,
    check_seed,
    int_arg,
    real_arg,
    render_mode_arg,
    reset_options,
    warn_if_cut,
)
from tmskills.limits import CONTROL_PERIOD_S, EPISODE_S, FORCE_N, MAX_INJECT_J, TANK_ENERGY_J
from tmskills.skill import Skill


def _slices(layout: tuple[tuple[str, int], ...]) -> dict[str, slice]:
    """Where each ``(name, length)`` entry of a flat vector's layout lies, in order."""
    slices, start = {}, 0
    for name, length in layout:
        slices[name] = slice(start, start + length)
        start += length
    return slices


OBS_LAYOUT = (
    ("tcp_pos", 3),
    ("tcp_quat", 4),
    ("tcp_twist", 6),
    ("wrench", 6),
    ("desired_pos", 3),
    ("desired_quat", 4),
    ("desired_force", 1),
    ("tank_energy", 1),
    ("valve", 1),
    ("joint_pos", 7),
    ("joint_vel", 7),
)
OBS_SLICES = _slices(OBS_LAYOUT)
OBS_SIZE = sum(length for _, length in OBS_LAYOUT)

MAX_STEP_POS_M = 0.01  # 1 m/s at 100 Hz, below the Panda's 1.7 m/s
MAX_STEP_ROT_RAD = 0.025  # 2.5 rad/s at 100 Hz, the Panda's rotational limit
MAX_FORCE_OFFSET_N = 20.0

# The action corrects the reference (pose increments, force offset) and fills the tank.
ACTION_LAYOUT = (("position_step", 3), ("rotation_step", 3), ("force_offset", 1), ("inject", 1))
ACTION_SLICES = _slices(ACTION_LAYOUT)
ACTION_SIZE = sum(length for _, length in ACTION_LAYOUT)
ACTION_FORCE = ACTION_SLICES["force_offset"].start  # N added to the reference's f_d
ACTION_INJECT = ACTION_SLICES["inject"].start  # J into the tank this step
ACTION_BOUNDS = {
    "position_step": (-MAX_STEP_POS_M, MAX_STEP_POS_M),  # m
    "rotation_step": (-MAX_STEP_ROT_RAD, MAX_STEP_ROT_RAD),  # rad
    "force_offset": (-MAX_FORCE_OFFSET_N, MAX_FORCE_OFFSET_N),  # N
    "inject": (0.0, MAX_INJECT_J),
}  # J

# The episode's state between steps, in one float array (``WipingEnv._ep``) that the compiled
# step of the pool (tmskills.envs.pool) reads and writes as this class's Python does.
(
    E_STEP,
    E_HAS_OFFSET,
    E_OFFSET_POS,
    E_OFFSET_ROT,
    E_DESIRED_POS,
    E_DESIRED_QUAT,
    E_DESIRED_FORCE,
    E_HALTED_AT,
    E_REF_FORCE,
    E_REF_END,
    E_MAX_EPISODE,
    E_PERIOD,
    E_REFUSED,
) = (0, 1, 2, 5, 8, 11, 15, 16, 17, 18, 19, 20, 21)
N_EP = 22  # E_REFUSED: the tank ceiling's refused energy (J) counted up to the last step's end

START_HEIGHT_M = 0.005  # default start: pad 5 mm above the surface centre
FAULT_FORCE_N = 500.0  # no wipe presses this hard; a solver blow-up does
FAULT_PENETRATION_M = 0.03  # the sprung pad presses a few mm in; 3 cm means it went through
IK_CACHE_SIZE = 256  # start poses whose IK solution an environment keeps

_WARNINGS = np.array(
    [
        int(w)
        for w in (
            mujoco.mjtWarning.mjWARN_BADQACC,
            mujoco.mjtWarning.mjWARN_BADQPOS,
            mujoco.mjtWarning.mjWARN_BADQVEL,
            mujoco.mjtWarning.mjWARN_BADCTRL,
        )
    ]
)
_FAULTS = {
    faults.UNSTABLE: "numerical instability",
    faults.JOINT_SPEED: "a joint moved faster than the Panda's velocity limit",
    faults.FORCE: f"implausible contact force (> {FAULT_FORCE_N:g} N)",
}


class _EpisodeField:
    """An attribute of :class:`WipingEnv` that lives in its episode array ``_ep`` (or the
    float array named ``array``: a task's state, which compiled code reads and writes too): one
    number (read as ``kind``) or, with ``size``, a copy of ``size`` numbers from ``index`` on."""

    def __init__(self, index: int, kind: type = float, size: int = 0, array: str = "_ep"):
        self.index, self.kind, self.size, self.array = index, kind, size, array

    def __get__(self, env, owner=None):
        if env is None:
            return self
        if self.size:
            return getattr(env, self.array)[self.index : self.index + self.size].copy()
        return self.kind(getattr(env, self.array)[self.index])

    def __set__(self, env, value) -> None:
        if self.size:
            getattr(env, self.array)[self.index : self.index + self.size] = value
        else:
            getattr(env, self.array)[self.index] = self.kind(value)


def _check_reference(n: int, ref_pos, ref_quat, ref_twist, ref_force_n) -> None:
    """Refuse a 1 kHz reference that is not ``n`` rows of pose, twist and force."""
    for name, arr, width in (("ref_pos", ref_pos, 3), ("ref_quat", ref_quat, 4), ("ref_twist", ref_twist, 6)):
        if np.shape(arr) != (n, width):
            raise ValueError(f"{name} must have shape ({n}, {width}), got {np.shape(arr)}")
    if np.shape(ref_force_n) != (n,):
        raise ValueError(f"ref_force_n must have shape ({n},), got {np.shape(ref_force_n)}")


class WipingEnv(gym.Env):
    """A 7-DoF Franka Panda with a sprung felt pad wiping a surface, torque-controlled at 1 kHz.

    ## Description
    A unified force-impedance controller (UFIC) tracks a desired pad pose and presses
    with a desired normal force along the tool axis; an energy tank pays for the
    controller's power ``xdot^T f_cntr`` and a valve switches the controller off when
    the tank is dry (Zhang et al., *Tactile-Morph Skills*). One environment step is one
    control period of ``control_period_s`` (default 10 ms = 10 physics/UFIC steps at 1 kHz).

    The *reference* is a planned :class:`tmskills.skill.Skill` passed to ``reset``
    (``options={"skill": skill}``), or, without one, holding the pad on the surface
    centre with ``force_n``. The action corrects the reference and fills the tank.

    ## Action Space
    ``Box(8,)``, physical units, laid out as ``ACTION_LAYOUT`` (``ACTION_SLICES[name]``;
    ``ACTION_FORCE`` and ``ACTION_INJECT`` are the indices of the force offset and the injection):

    | index | name | meaning | min | max | unit |
    |---|---|---|---|---|---|
    | 0-2 | position_step | increment of the desired position offset (world x, y, z) | -0.01 | 0.01 | m |
    | 3-5 | rotation_step | increment of the desired orientation offset (world rotation vector) | -0.025 | 0.025 | rad |
    | 6 | force_offset | offset of the desired normal force from the reference's f_d (total clipped at 0) | -20 | 20 | N |
    | 7 | inject | energy injected into the tank this step (in equal parts at its 1 kHz ticks) | 0 | 1 | J |

    A zero action executes the reference exactly with no injection. :class:`InjectionOnly`
    narrows the action to the injection alone.

    ## Observation Space
    ``Box(43,)`` float64, world frame unless noted:

    | index | meaning | unit |
    |---|---|---|
    | 0-2 | pad-face (TCP) position | m |
    | 3-6 | tool orientation quaternion (w, x, y, z); tool z = into the surface | - |
    | 7-12 | TCP twist (linear, angular) | m/s, rad/s |
    | 13-18 | wrench the tool exerts (F/T sensor, load-compensated), tool frame | N, N m |
    | 19-21 | desired position | m |
    | 22-25 | desired orientation quaternion | - |
    | 26 | desired normal force f_d | N |
    | 27 | tank energy | J |
    | 28 | valve (1 open, 0 closed) | - |
    | 29-35 | joint angles | rad |
    | 36-42 | joint velocities | rad/s |

    ## Rewards
    A placeholder for people who bring their own reward (read ``info`` and the observation):
    ``-((f_n - f_d) / max(f_d, 1 N))^2 - (|p - p_d| / 1 cm)^2`` per step, where ``p_d`` is
    the desired position *including* the action's offsets, and -100 on a fault. It is not a
    learning task: the offsets accumulate without a cap. For learning, use the task
    environments built on this simulator, ``tmskills/WipeDirt-v1`` and
    ``tmskills/TankSchedule-v1`` (:mod:`tmskills.tasks`), whose actions are normalised and
    whose rewards say what the paper cares about.

    ## Starting State
    The arm starts at the inverse-kinematics solution of the reference's first pose
    (without a skill: 5 mm above the surface centre, tool axis along the inward normal),
    at rest, plus uniform joint noise of ``reset_noise_scale`` rad. The tank starts with
    ``tank_energy_j`` (``options["tank_energy_j"]`` overrides it).
    ``options["contact_watch"]`` (a :class:`tmskills.control.ContactWatch`) runs the contact
    watch during the episode; without it there is none.

    ## Episode End
    Truncated at the end of the skill, or after ``max_episode_s`` (the registered spec adds a
    ``TimeLimit`` of 3,000 steps, the default 30 s; pass ``max_episode_steps`` to
    ``gym.make`` with a longer ``max_episode_s``). Terminated, with
    ``info["unstable"] = True`` and ``info["fault"]`` saying why, when the state can no
    longer be trusted: the simulation became numerically unstable (NaN state or a MuJoCo
    warning), a joint moved faster than the Panda's limits (its reflex would stop it), the
    F/T sensor read an implausible force (> 500 N), or the pad face went more than 3 cm
    into the surface (the sprung pad presses in a few mm). ``step`` before the first
    ``reset``, or after an episode ended, raises ``gymnasium.error.ResetNeeded``. A ``reset``
    that raises (an unknown option, a seed below 0, a skill the Panda cannot execute or whose
    tool points away from the surface, a tank below 0 or above 1 MJ) leaves the environment as
    it was; the skill is checked at every reset, the kept one too (a ``Skill``'s arrays can be
    changed after it was built). A ``max_episode_s`` beyond the registered 3,000 steps warns on
    construction: ``gym.make``'s ``TimeLimit`` would cut it short without ``max_episode_steps``.

    ## Halt
    :meth:`halt` (or the contact watch, ``options["contact_watch"]``, a
    :class:`tmskills.control.ContactWatch` run inside the 1 kHz loop) halts the skill from
    the next tick on: the valve is forced shut, the force integral reset and frozen; gravity
    compensation and the passive damping ``-D xdot`` brake the arm. The episode goes on
    (the reference keeps its time) until it ends as usual; ``info["halted"]`` says whether the
    controller is halted, ``info["halted_at_s"]`` since when (the end of the step in which
    it halted). Only a reset lifts a halt.

    ## Info
    ``tank_energy`` (J), ``energy_drawn`` (J this step), ``energy_injected`` (J),
    ``energy_refused`` (J this step: injected energy the tank's ceiling, ``gains.tank_max_j``,
    did not store; 0 while the tank stays below it), ``power`` (mean W this step), ``valve``
    (bool), ``contact`` (bool, pad touches the surface), ``normal_force`` (N, mean this step),
    ``time_s``, ``unstable``, ``fault`` (None, or why the episode terminated),
    ``valve_closed_steps``, ``saturated_steps``, ``halted`` (bool) and ``halted_at_s`` (None, or
    when it halted; see "Halt").

    ## Ticks
    ``info`` holds means over a step, which hide what lasts milliseconds (a rigid impact).
    With ``record_ticks=True``, ``env.last_ticks`` is a :class:`tmskills.control.Ticks` of the
    last step's 1 kHz ticks, recorded inside the compiled loop: ``touch_n`` (the pad's touch
    sensor, N), ``tcp_z_m`` (pad-face height, m), ``on_board`` (the pad touches a geom named
    "board", which only the drop-off surfaces have), ``valve_open``, ``force_n`` and
    ``speed_n_m_s`` (what the controller and the contact watch read), ``halted``, and the
    watch's own view: ``watch_force_n`` and ``watch_speed_m_s`` (its filtered force and speed)
    and ``watch_armed``. ``None``
    after ``reset`` and without ``record_ticks``. Recording changes nothing the controller
    computes.

    ## Moving surfaces
    A surface with a ``drop`` (:class:`tmskills.cell.surfaces.SurfaceDrop`) is a mocap body;
    at the start of every step the environment lowers it to where the drop puts it at that
    step's start time, and every reset puts it back.

    ## Arguments
    | keyword | default | meaning |
    |---|---|---|
    | surface | "planar" | name of a registered surface or a `Surface` |
    | friction | 0.4 | Coulomb friction mu of pad and surface |
    | render_mode | None | None, "rgb_array", "depth_array" (m, float32) or "human" (a viewer window; refused without a display) |
    | control_period_s | 0.01 | one environment step (multiple of 1 ms) |
    | max_episode_s | 30.0 | time limit |
    | tank_energy_j | 200.0 | initial tank energy (J, at most 1e6) |
    | force_n | 5.0 | f_d of the default (skill-less) reference |
    | gains | UficGains() | controller gains |
    | reset_noise_scale | 0.0 | joint noise at reset (rad) |
    | record_ticks | False | keep the last step's per-tick record in ``last_ticks`` |
    | ft_noise_n | 0.0 | std of white noise (N) added at every tick to the normal force the controller and the contact watch read (drawn from the env's ``np_random``) |
    | width, height | 320, 240 | rendered frame size |

    Every argument is checked on construction; a bad one is a ``ValueError`` naming it.

    ## Low-level use
    :meth:`advance` runs one control period on an explicit 1 kHz reference (pose, twist,
    force per tick) and an injection, without action, reward or time limit: the task
    environments drive the simulator through it. The environment pickles (a renderer, which
    cannot, is dropped and rebuilt on the next ``render``).

    ## Version History
    * v0: initial version. Later in v0, with no change to the dynamics or the reward:
      arguments validated, ``ResetNeeded`` on a step outside an episode, ``max_episode_steps``
      in the spec, picklable after ``render``, :meth:`advance`; :meth:`advance_periods` and
      ``last_stats``, the fault checks and the start pose's IK compiled (the same bits);
      ``info["energy_refused"]``.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 100}

    def __init__(
        self,
        surface: str | Surface = "planar",
        friction: float = 0.4,
        render_mode: str | None = None,
        *,
        control_period_s: float = CONTROL_PERIOD_S,
        max_episode_s: float = EPISODE_S,
        tank_energy_j: float = 200.0,
        force_n: float = 5.0,
        gains: UficGains | None = None,
        reset_noise_scale: float = 0.0,
        record_ticks: bool = False,
        ft_noise_n: float = 0.0,
        width: int = 320,
        height: int = 240,
    ):
        # Every argument is checked before anything is built; each error names its argument.
        render_mode = render_mode_arg(render_mode)
        friction = real_arg("friction", friction, 0.0, 2.0, low_open=True)
        control_period_s = real_arg("control_period_s", control_period_s, 0.0, 1.0, low_open=True, unit="s")
        max_episode_s = real_arg("max_episode_s", max_episode_s, 0.0, None, low_open=True, unit="s", allow_inf=True)
        tank_energy_j = real_arg("tank_energy_j", tank_energy_j, *TANK_ENERGY_J, unit="J")
        force_n = real_arg("force_n", force_n, *FORCE_N, unit="N")
        reset_noise_scale = real_arg("reset_noise_scale", reset_noise_scale, 0.0, None, unit="rad")
        ft_noise_n = real_arg("ft_noise_n", ft_noise_n, 0.0, None, unit="N")
        width, height = int_arg("width", width, 1, 8192), int_arg("height", height, 1, 8192)
        if gains is not None and not isinstance(gains, UficGains):
            raise ValueError(f"gains must be a UficGains or None, got {type(gains).__name__}")
        if not isinstance(record_ticks, (bool, np.bool_)):
            raise ValueError(f"record_ticks must be True or False, got {record_ticks!r}")
        self.surface = self._registered_surface = get_surface(surface)
        self.cell = build_cell(self.surface, friction)
        self.model = self.cell.model
        self.data = mujoco.MjData(self.model)
        dt = float(self.model.opt.timestep)
        self.substeps = int(round(control_period_s / dt))
        if self.substeps < 1 or abs(self.substeps * dt - control_period_s) > 1e-9:
            raise ValueError(f"control_period_s must be a multiple of {dt} s, got {control_period_s}")
        self.control_period_s = self.substeps * dt
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.control_period_s))}
        self.max_episode_s = max_episode_s
        if np.isfinite(max_episode_s):  # the task environments' simulators run without a limit
            warn_if_cut(
                "tmskills/Wiping-v0",
                round(max_episode_s / self.control_period_s),
                f"max_episode_s = {max_episode_s:g} s",
            )
        self.default_tank_energy_j = tank_energy_j
        self.default_force_n = force_n
        self.reset_noise_scale = reset_noise_scale
        self.ft_noise_n = ft_noise_n
        self.render_mode = render_mode
        self._width, self._height = width, height
        # mujoco's Renderer and passive viewer (mujoco carries no annotations)
        self._renderer: Any = None
        self._viewer: Any = None
        self._guard = EpisodeGuard()
        # The offscreen buffer must hold the frame (MuJoCo's default is 640 x 480).
        vis = self.model.vis.global_
        vis.offwidth, vis.offheight = max(vis.offwidth, width), max(vis.offheight, height)
        self.controller = UficController(self.cell, gains, record_ticks=bool(record_ticks))
        self._force_buf = np.zeros(self.substeps)
        self._quat_buf = np.zeros(4)
        self._ik_cache: dict[bytes, tuple[np.ndarray, float]] = {}
        # Skills checked and resampled by an earlier reset, by id (see _prepared_skill).
        self._prepared: dict[int, tuple] = {}

        bounds = np.array([ACTION_BOUNDS[name] for name, length in ACTION_LAYOUT for _ in range(length)])
        self.action_space: spaces.Box = spaces.Box(low=bounds[:, 0], high=bounds[:, 1], dtype=np.float64)
        self.observation_space: spaces.Box = spaces.Box(-np.inf, np.inf, shape=(OBS_SIZE,), dtype=np.float64)

        self._ep = np.zeros(N_EP)
        self._ep[E_HALTED_AT] = np.nan
        self._ep[E_MAX_EPISODE], self._ep[E_PERIOD] = self.max_episode_s, self.control_period_s
        self.reference_version = 0  # counts the references set (the pool's table follows them)
        self._stats_job: tuple | None = None  # where a pool's compiled steps leave their stats
        self._solo: Any = None  # this env's compiled step (tmskills.envs.pool.Solo); False: none
        self.skill: Skill | None = None
        self.last_stats: PeriodStats | None = None  # the last control period's, None before the first
        self._surface_mocap = int(self.model.body("surface").mocapid[0]) if self.surface.drop is not None else -1
        self._height_bound = faults.height_bound(self.surface, self.surface.grid_m)
        self._place_fault_limits()
        self._set_reference(None)

    # The episode's state, kept in ``_ep`` (see E_*) where the compiled step reads and writes it.
    _step_index = _EpisodeField(E_STEP, int)
    _has_offset = _EpisodeField(E_HAS_OFFSET, bool)
    _offset_pos = _EpisodeField(E_OFFSET_POS, size=3)
    _offset_rot = _EpisodeField(E_OFFSET_ROT, size=3)

    @property
    def _desired(self) -> tuple[np.ndarray, np.ndarray, float]:
        """The desired pose and force the last period ended on (the observation's)."""
        ep = self._ep
        return (
            ep[E_DESIRED_POS : E_DESIRED_POS + 3].copy(),
            ep[E_DESIRED_QUAT : E_DESIRED_QUAT + 4].copy(),
            float(ep[E_DESIRED_FORCE]),
        )

    @_desired.setter
    def _desired(self, value) -> None:
        pos, quat, force = value
        self._ep[E_DESIRED_POS : E_DESIRED_POS + 3] = pos
        self._ep[E_DESIRED_QUAT : E_DESIRED_QUAT + 4] = quat
        self._ep[E_DESIRED_FORCE] = force

    @property
    def _halted_at_s(self) -> float | None:
        value = float(self._ep[E_HALTED_AT])
        return None if value != value else value

    @_halted_at_s.setter
    def _halted_at_s(self, value: float | None) -> None:
        self._ep[E_HALTED_AT] = np.nan if value is None else value

    _ref_force = _EpisodeField(E_REF_FORCE, float)
    _ref_end_s = _EpisodeField(E_REF_END, float)

    @property
    def last_stats(self) -> PeriodStats | None:
        """The last control period's :class:`PeriodStats` (None before the first)."""
        if self._stats_job is not None and self._stats_at != self._ep[E_STEP]:
            # A step compiled in a pool (tmskills.envs.pool) since: built when asked for, from
            # the pool's job row and the injection (``_stats_job``: job, array, index).
            job, injected, i = self._stats_job
            row = job.rows[0].tolist()
            self.last_stats = period_stats(
                row, float(injected[i]), row[periods.R_TANK], row[periods.R_HALTED] > 0, self.controller.dt_s
            )
        return self._last_stats

    @last_stats.setter
    def last_stats(self, value: PeriodStats | None) -> None:
        self._last_stats, self._stats_at = value, self._ep[E_STEP]

    @property
    def record_ticks(self) -> bool:
        return self.controller.record_ticks

    @property
    def last_ticks(self) -> Ticks | None:
        """The last step's per-tick record (see "Ticks" above), or None."""
        return self.controller.last_ticks

    # ----------------------------------------------------------------- reference
    def _set_reference(self, skill: Skill | None, checked: bool = False) -> None:
        """The episode's 1 kHz reference from ``skill`` (None: hold over the surface centre);
        ``checked``: the skill's checks have just passed (its rows may then be kept)."""
        dt = float(self.model.opt.timestep)
        if skill is None:
            pos, quat = self._surface_centre_pose()
            n = self.substeps + 1
            self._ref_pos = np.repeat(pos[None], n, axis=0)
            self._ref_quat = np.repeat(quat[None], n, axis=0)
            self._ref_twist = np.zeros((n, 6))
            self._ref_force = self.default_force_n
            self._start_pos = pos - START_HEIGHT_M * self._tool_axis(quat)
            self._ref_end_s = np.inf
        else:
            prepared = self._prepared_skill(skill)
            if prepared is None:
                _, pos, quat, twist = skill.resample(dt)
                # Past the end the reference holds its last pose at rest.
                hold = self.substeps
                prepared = (
                    np.concatenate([pos, np.repeat(pos[-1:], hold, axis=0)]),
                    np.concatenate([quat, np.repeat(quat[-1:], hold, axis=0)]),
                    np.concatenate([twist, np.zeros((hold, 6))]),
                )
                if checked:
                    self._prepare_skill(skill, prepared)
            self._ref_pos, self._ref_quat, self._ref_twist = prepared  # read only, shared by episodes
            self._ref_force = skill.force_n
            self._start_pos = self._ref_pos[0]
            self._ref_end_s = skill.duration_s
        self._start_quat = self._ref_quat[0]
        self.skill = skill
        self.reference_version += 1

    def _skill_state(self, skill: Skill) -> tuple | None:
        """What a skill's checks and resampling read (its four arrays as they are now, its two
        numbers) and what they depend on here (the control period, the tick, the surface's
        normal), the numbers bit for bit (``float.hex``: -0.0 is not 0.0); None where the
        skill's values are not yet the float64 arrays and floats its checks make them."""
        arrays = (skill.time_s, skill.position_m, skill.quat, skill.twist)
        if any(type(a) is not np.ndarray or a.dtype != np.float64 for a in arrays):
            return None
        if type(skill.force_n) is not float or type(skill.contact_start_s) is not float:
            return None
        numbers = (skill.force_n, skill.contact_start_s, self.control_period_s, float(self.model.opt.timestep))
        return (*arrays, tuple(float(x).hex() for x in numbers), self.surface.rotation[:, 2].tobytes())

    def _prepared_skill(self, skill: Skill) -> tuple | None:
        """The reference rows an earlier reset made of ``skill`` after checking it, where the
        skill is still what it was then, bit for bit, and so passes the same checks and gives
        the same rows: a reset of a skill seen before (the task envs draw their episodes from a
        few planned skills) skips a millisecond of checks and resampling. None where it must be
        checked and resampled."""
        entry = self._prepared.get(id(skill))
        if entry is None or entry[0] is not skill:
            return None
        now, then = self._skill_state(skill), entry[1]
        if now is None or now[4:] != then[4:]:
            return None
        for a, b in zip(now[:4], then[:4]):
            if a.shape != b.shape or not np.array_equal(a.view(np.int64), b.view(np.int64)):
                return None
        return entry[2]

    def _prepare_skill(self, skill: Skill, rows: tuple) -> None:
        """Keep ``skill``'s reference rows for its next reset (see _prepared_skill), with a copy
        of what they were made from; only after its checks have passed on these values."""
        state = self._skill_state(skill)
        if state is None:
            return
        if len(self._prepared) >= IK_CACHE_SIZE:
            self._prepared.pop(next(iter(self._prepared)))
        copies = tuple(a.copy() for a in state[:4])
        self._prepared[id(skill)] = (skill, copies + state[4:], rows)

    def _surface_centre_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Pad on the surface centre, tool axis along the inward normal (ground truth)."""
        s, h = self.surface, 1e-4
        normal = np.cross(
            s.surface_point(h, 0.0) - s.surface_point(-h, 0.0), s.surface_point(0.0, h) - s.surface_point(0.0, -h)
        )
        return s.surface_point(0.0, 0.0), mat_to_quat(tool_rotation(normal))

    def _start_joints(self) -> tuple[np.ndarray, float]:
        """The reference's start pose solved by IK, once per pose (deterministic: from the home
        pose): a task resets the same few skills thousands of times."""
        key = self._start_pos.tobytes() + self._start_quat.tobytes()
        if key not in self._ik_cache:
            if len(self._ik_cache) >= IK_CACHE_SIZE:
                self._ik_cache.pop(next(iter(self._ik_cache)))  # the oldest
            self._ik_cache[key] = solve_ik(self.cell, self._start_pos, self._start_quat)
        q, residual = self._ik_cache[key]
        return q.copy(), residual

    @staticmethod
    def _tool_axis(quat: np.ndarray) -> np.ndarray:
        return quat_to_mat(quat)[:, 2]

    # ----------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        # Every option is checked before anything changes: a failed reset leaves the env as it
        # was (its episode, skill, tank, state and random generator).
        options = reset_options(options, ("skill", "tank_energy_j", "contact_watch"))
        seed = check_seed(seed)
        watch = options.get("contact_watch")
        if watch is not None and not isinstance(watch, ContactWatch):
            raise TypeError(f"options['contact_watch'] must be a ContactWatch or None, got {type(watch).__name__}")
        skill = options.get("skill", self.skill)
        if skill is not None and not isinstance(skill, Skill):
            raise TypeError(f"options['skill'] must be a tmskills Skill, got {type(skill).__name__}")
        if skill is not None and self._prepared_skill(skill) is None:
            # The kept skill too: a Skill's arrays can be changed after a reset.
            skill.check_executable(self.control_period_s)
            skill.check_facing(-self.surface.rotation[:, 2])
        tank = real_arg(
            "options['tank_energy_j']",
            options.get("tank_energy_j", self.default_tank_energy_j),
            *TANK_ENERGY_J,
            unit="J",
        )
        previous = self.skill
        self._set_reference(skill, checked=True)
        q, residual = self._start_joints()
        if residual > 1e-3:
            self._set_reference(previous)
            raise ValueError(f"the reference's start pose is out of reach (IK residual {residual:.4f})")
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        if self.reset_noise_scale > 0:
            q = q + self.np_random.uniform(-self.reset_noise_scale, self.reset_noise_scale, 7)
        self.data.qpos[self.cell.arm_qpos] = q
        self.data.qpos[self.cell.pad_qpos] = self.cell.pad_rest_m
        # Start as the controller would hold the arm (gravity compensated), so the first F/T
        # reading is the tool's weight, not a free-fall transient.
        mujoco.mj_forward(self.model, self.data)
        self.data.ctrl[:7] = self.data.qfrc_bias[self.cell.arm_dofs]
        mujoco.mj_forward(self.model, self.data)
        self.controller.reset(q_posture=q, tank_energy_j=tank)
        self.controller.set_watch(watch)
        self._halted_at_s = None
        self._ep[E_REFUSED] = 0.0  # the controller's count starts again at its reset
        self._warning_counts = self._warnings()
        self._step_index = 0
        self.last_stats = None  # after the step count: a compiled step's stats follow the count
        self._offset_pos = np.zeros(3)
        self._offset_rot = np.zeros(3)
        self._has_offset = False
        self._desired = (self._ref_pos[0].copy(), self._ref_quat[0].copy(), self._ref_force)
        self._last_info = self._get_info(None)
        self._guard.started()
        return self._get_obs(), dict(self._last_info)

    def step(self, action):
        if self._solo is None:  # the whole step compiled where it can be (the same bits)
            from tmskills.envs.pool import PoolCore, Solo

            self._solo = Solo(self) if PoolCore.compiles(self) else False
        if self._solo:
            result = self._solo.step(action)
            if result is not None:
                return result
        ref_pos, ref_quat, ref_twist, inject_j = self._step_begin(action)
        stats, fault = self._advance(ref_pos, ref_quat, ref_twist, self._force_buf, inject_j)
        return self._step_end(stats, fault)

    # A step in two halves around its physics: the pool (tmskills.envs.pool) runs the halves
    # here, and the physics of many environments at once on its threads in between.
    def _step_begin(self, action):
        """The Python before a step's physics: checks, and the period's reference (the force in
        ``_force_buf``); returns the reference's pose and twist rows and the injection (J)."""
        self.check_running()
        action = check_action(action, self.action_space)
        ref_pos, ref_quat, ref_twist, f_d = self._reference_slice(action)
        self._force_buf[:] = f_d
        self._step_f_d = f_d
        return ref_pos, ref_quat, ref_twist, float(action[ACTION_INJECT])

    def _step_end(self, stats: PeriodStats, fault: str | None):
        """The Python after a step's physics: the end flags, observation, reward and info."""
        f_d = self._step_f_d
        unstable = fault is not None
        truncated = bool(self._time_s() >= min(self._ref_end_s, self.max_episode_s) - 1e-9)
        obs = self._get_obs()
        if unstable:
            obs = np.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0)
        info = self._get_info(stats, fault)
        self._last_info = info
        reward = self._reward(obs, f_d, stats.mean_normal_force_n) if not unstable else -100.0
        if unstable or truncated:
            self._guard.ended()
        if self.render_mode == "human":
            self.render()
        return obs, reward, unstable, truncated and not unstable, dict(info)

    def advance(
        self,
        ref_pos: np.ndarray,
        ref_quat: np.ndarray,
        ref_twist: np.ndarray,
        ref_force_n: np.ndarray,
        inject_j: float = 0.0,
    ) -> tuple[PeriodStats, str | None]:
        """Run one control period on an explicit 1 kHz reference: the task environments' entry.

        ``ref_pos`` (n, 3) m, ``ref_quat`` (n, 4), ``ref_twist`` (n, 6) m/s and rad/s, and
        ``ref_force_n`` (n,) N, one row per 1 kHz tick (n = ``substeps``); ``inject_j`` J go
        into the tank in equal parts over the ticks. No action, reward or time limit is
        applied: the caller owns the episode. Returns the period's :class:`PeriodStats` and
        the fault that ended the episode, or None (see "Episode End").
        """
        self._guard.check_started("advance")
        _check_reference(self.substeps, ref_pos, ref_quat, ref_twist, ref_force_n)
        return self._advance(ref_pos, ref_quat, ref_twist, ref_force_n, float(inject_j))

    def advance_periods(
        self, ref_pos: np.ndarray, ref_quat: np.ndarray, ref_twist: np.ndarray, ref_force_n: np.ndarray, n_periods: int
    ) -> tuple[list[PeriodStats], np.ndarray, str | None]:
        """:meth:`advance` ``n_periods`` times, nothing injected, on a reference of
        ``n_periods * substeps`` rows, stopping after a period with a fault: one compiled call
        without the GIL (:mod:`tmskills.envs.periods`), for tasks whose step is many periods.

        Returns each period's :class:`PeriodStats`, the pad face's position (world, m) at the end
        of each (``(k, 3)``), and the fault or None. The physics is :meth:`advance`'s to the bit;
        the F/T noise of all ``n_periods`` is drawn up front (after a fault, the generator has
        gone further than period by period).
        """
        self._guard.check_started("advance_periods")
        n_periods = int_arg("n_periods", n_periods, 1, 10**6)
        _check_reference(self.substeps * n_periods, ref_pos, ref_quat, ref_twist, ref_force_n)
        job = self._periods_job(ref_pos, ref_quat, ref_twist, ref_force_n, n_periods, 0.0)
        if job is None:
            # A moving surface moves between periods, and ticks are recorded period by period.
            return self._advance_one_by_one(ref_pos, ref_quat, ref_twist, ref_force_n, n_periods)
        return self._periods_finish(job, job.run())

    def _periods_job(
        self, ref_pos, ref_quat, ref_twist, ref_force_n, n_periods: int, inject_j: float
    ) -> periods.PeriodsJob | None:
        """``n_periods`` control periods on a checked reference as a :class:`periods.PeriodsJob`
        (``inject_j`` J injected in each period, spread over its ticks), its F/T noise drawn;
        None where they cannot run in one compiled call (a moving surface, ticks recorded)."""
        if self._surface_mocap >= 0 or self.record_ticks:
            return None
        ctl = self.controller
        job = periods.job_for(self, n_periods, self.ft_noise_n > 0, _WARNINGS)
        if self.ft_noise_n > 0:
            job.noise[:] = self.np_random.normal(0.0, self.ft_noise_n, n_periods * self.substeps).reshape(
                job.noise.shape
            )
        job.load(ref_pos, ref_quat, ref_twist, ref_force_n, self._warning_counts, self._fault_limits)
        ctl.state[ufic.S_INJECT_TICK] = inject_j / self.substeps
        job.inject_j = inject_j
        return job

    def _periods_finish(self, job: periods.PeriodsJob, first: int):
        """What :meth:`advance_periods` returns once ``job`` has run its periods up to ``first``
        (the periods after a false alarm of the compiled depth check run here)."""
        done, pads, fault = self._periods_rows(job, first)
        dt_s, inject_j = self.controller.dt_s, job.inject_j
        stats = [
            period_stats(row, inject_j, row[periods.R_TANK], row[periods.R_HALTED] > 0, dt_s) for row in done.tolist()
        ]
        return stats, pads, fault

    def _periods_rows(self, job: periods.PeriodsJob, first: int):
        """:meth:`_periods_finish` with each period's numbers as its row (``periods.R_*``, a
        copy) instead of a :class:`PeriodStats` (the last period's is kept in ``last_stats``):
        the rows, the pad face's position at the end of each and the fault, or None."""
        ctl, rows, n_periods = self.controller, job.rows, job.n_periods
        fault = self._fault_message(int(rows[first - 1, periods.R_FAULT]))
        while fault is None and first < n_periods:
            first = job.run(first)
            fault = self._fault_message(int(rows[first - 1, periods.R_FAULT]))
        done = rows[:first].copy()
        # _period_done of each period in turn, said once: the count, a halt's time (its first
        # period's end), and the stats and desired pose of the last period.
        start = self._step_index
        if self._halted_at_s is None and done[first - 1, periods.R_HALTED] > 0:  # a halt lasts to the reset
            halted = np.flatnonzero(done[:, periods.R_HALTED] > 0)
            self._halted_at_s = (start + int(halted[0]) + 1) * self.control_period_s
        self._step_index = start + first
        row = done[first - 1].tolist()
        self.last_stats = period_stats(row, job.inject_j, row[periods.R_TANK], row[periods.R_HALTED] > 0, ctl.dt_s)
        last = first - 1
        self._desired = (job.ref_pos[last, -1], job.ref_quat[last, -1], float(job.ref_force[last, -1]))
        return done, done[:, periods.R_TCP : periods.R_TCP + 3].copy(), fault

    def _advance_one_by_one(self, ref_pos, ref_quat, ref_twist, ref_force_n, n_periods: int):
        stats, pads, fault, n = [], [], None, self.substeps
        for k in range(n_periods):
            sl = slice(k * n, (k + 1) * n)
            period, fault = self._advance(ref_pos[sl], ref_quat[sl], ref_twist[sl], ref_force_n[sl], 0.0)
            stats.append(period)
            pads.append(self.data.site_xpos[self.cell.tcp_site].copy())
            if fault is not None:
                break
        return stats, np.array(pads), fault

    def _advance(self, ref_pos, ref_quat, ref_twist, ref_force_n, inject_j: float) -> tuple[PeriodStats, str | None]:
        """:meth:`advance` on a reference known to have the right shapes."""
        if self._surface_mocap >= 0:
            self._move_surface(self._time_s())
        noise = self.np_random.normal(0.0, self.ft_noise_n, self.substeps) if self.ft_noise_n > 0 else None
        stats = self.controller.run(
            self.data, ref_pos, ref_quat, ref_twist, ref_force_n, inject_j=inject_j, ft_noise=noise
        )
        self._period_done(stats, ref_pos[-1], ref_quat[-1], ref_force_n[-1])
        return stats, self._fault()

    def _period_done(self, stats: PeriodStats, pos: np.ndarray, quat: np.ndarray, force_n: float) -> None:
        """What the end of a control period records: its time, stats, a halt's time, and the
        desired pose and force it ended on (the observation's)."""
        self._step_index += 1
        self.last_stats = stats
        if stats.halted and self._halted_at_s is None:
            self._halted_at_s = self._time_s()
        self._desired = (pos.copy(), quat.copy(), float(force_n))

    def check_running(self) -> None:
        """Refuse to step an episode that has not begun or has ended (``ResetNeeded``)."""
        self._guard.check()

    def halt(self) -> None:
        """Halt the skill from the next tick on (see "Halt" above); only a reset lifts it."""
        self.controller.halt()

    def place_surface(self, shift_m: float = 0.0, tilt_rad: float = 0.0) -> None:
        """Put the surface ``shift_m`` along its outward normal and ``tilt_rad`` further about
        its tilt axis (world x, through its centre) from where it is registered, from the next
        reset on: the world then differs from the scan a skill was planned on (pose
        randomisation). ``place_surface()`` puts it back. The contact, the watch's ground
        truth and the faults follow the placed surface."""
        for name, value in (("shift_m", shift_m), ("tilt_rad", tilt_rad)):
            if not np.isfinite(value) or abs(value) > 0.2:
                raise ValueError(f"{name} must be finite and within +-0.2, got {value!r}")
        registered = self._registered_surface
        centre = np.asarray(registered.center_m) + float(shift_m) * registered.rotation[:, 2]
        self.surface = dataclasses.replace(
            registered,
            center_m=(float(centre[0]), float(centre[1]), float(centre[2])),
            tilt_rad=registered.tilt_rad + float(tilt_rad),
        )
        body = self.model.body("surface").id
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, self.surface.rotation.flatten())
        # A mocap surface (a drop) takes its pose from these at every mj_resetData.
        self.model.body_pos[body] = centre
        self.model.body_quat[body] = quat
        self._place_fault_limits()

    def _place_fault_limits(self) -> None:
        self._fault_limits = faults.limits(
            self.surface, DQ_MAX, FAULT_FORCE_N, FAULT_PENETRATION_M, self.surface.grid_m
        )

    def _move_surface(self, t_s: float) -> None:
        """Put a moving surface where its drop has taken it at ``t_s`` (along its normal)."""
        s = self.surface
        assert s.drop is not None  # a surface has a mocap body only when it drops
        self.data.mocap_pos[self._surface_mocap] = np.asarray(s.center_m) - s.drop.offset_m(t_s) * s.rotation[:, 2]

    def _surface_offset_m(self) -> float:
        return 0.0 if self.surface.drop is None else self.surface.drop.offset_m(self._time_s())

    def _fault(self) -> str | None:
        """Why the state can no longer be trusted, or None (see "Episode End")."""
        # MuJoCo checks every step for NaN/huge positions, velocities, accelerations and
        # controls, warns and resets the state: a new warning means the rollout blew up.
        code = faults.fault_code(
            self.data.qvel,
            self.data.warning.number,
            _WARNINGS,
            self._warning_counts,
            self.controller.wrench,
            self.data.site_xpos[self.cell.tcp_site],
            self._fault_limits,
            self._height_bound,
            self._surface_offset_m(),
        )
        return self._fault_message(code)

    def _fault_message(self, code: int) -> str | None:
        """The fault that code of :func:`faults.fault_code` stands for (the depth measured
        exactly where the compiled check could not rule it out), or None."""
        if code == faults.NO_FAULT:
            return None
        if code != faults.MAYBE_INSIDE:
            return _FAULTS[code]
        depth_m = self._penetration_m()
        if depth_m > FAULT_PENETRATION_M:
            return f"the pad is {100 * depth_m:.1f} cm inside the surface"
        return None

    def _penetration_m(self) -> float:
        """How far the pad face is below the surface it is over (m; <= 0 above or off it)."""
        s = self.surface
        x, y, z = s.world_to_local(self.data.site_xpos[self.cell.tcp_site])
        if not s.covers(x, y):
            return 0.0
        return float(s.height(np.float64(x), np.float64(y))) - self._surface_offset_m() - float(z)

    def _reference_slice(self, action: np.ndarray):
        """The next control period's 1 kHz reference, with the action's corrections."""
        n = self.substeps
        i0 = min(self._step_index * n + 1, len(self._ref_pos) - n)
        pos = self._ref_pos[i0 : i0 + n]
        quat = self._ref_quat[i0 : i0 + n]
        twist = self._ref_twist[i0 : i0 + n]
        f_d = max(0.0, self._ref_force + float(action[ACTION_FORCE]))
        dpos, drot = action[ACTION_SLICES["position_step"]], action[ACTION_SLICES["rotation_step"]]
        if not (self._has_offset or dpos.any() or drot.any()):
            return pos, quat, twist, f_d  # the common case: execute the reference as planned
        self._has_offset = True
        ramp = (np.arange(1, n + 1) / n)[:, None]
        if self._offset_pos.any() or dpos.any():
            pos = pos + self._offset_pos + ramp * dpos
            twist = twist.copy()
            twist[:, :3] += dpos / self.control_period_s
            self._offset_pos = self._offset_pos + dpos
        if self._offset_rot.any() or drot.any():
            rotvecs = self._offset_rot + ramp * drot
            quat = np.array([quat_mul(rotvec_to_quat(r), q) for r, q in zip(rotvecs, quat)])
            twist = twist.copy()
            twist[:, 3:] += drot / self.control_period_s
            self._offset_rot = self._offset_rot + drot
        return pos, quat, twist, f_d

    def _get_obs(self) -> np.ndarray:
        d, tcp, ctl = self.data, self.cell.tcp_site, self.controller
        mujoco.mju_mat2Quat(self._quat_buf, d.site_xmat[tcp])
        pos, quat, force = self._desired
        # Pose, twist and wrench are those the controller saw in its last 1 kHz step; the arm's
        # joints come first in qpos and qvel (UficController checks). In OBS_LAYOUT's order:
        return np.concatenate(
            (
                d.site_xpos[tcp],
                self._quat_buf,
                ctl.twist,
                ctl.wrench,
                pos,
                quat,
                (force, ctl.tank_energy_j, float(ctl.valve_open)),
                d.qpos[:7],
                d.qvel[:7],
            )
        )

    @staticmethod
    def _reward(obs, f_d, f_n) -> float:
        force_term = ((f_n - f_d) / max(f_d, 1.0)) ** 2 if f_d > 0 else 0.0
        e0, e1, e2 = (obs[OBS_SLICES["tcp_pos"]] - obs[OBS_SLICES["desired_pos"]]).tolist()
        return float(-force_term - (e0 * e0 + e1 * e1 + e2 * e2) / 0.01**2)

    def _get_info(self, stats: PeriodStats | None, fault: str | None = None) -> dict:
        """The step's ``info`` (at reset, ``stats`` is None: nothing has happened yet).

        The tank's keys are those :data:`tmskills.schema.STEP_INFO` records.
        """
        if stats is None:
            stats, refused = PeriodStats.idle(self.controller.tank_energy_j), 0.0
        else:
            refused = self.refused_step_j()
        return {
            "tank_energy": stats.tank_energy_j,
            "energy_drawn": stats.energy_drawn_j,
            "energy_injected": stats.energy_injected_j,
            "energy_refused": refused,
            "power": stats.mean_power_w,
            "valve": bool(self.controller.valve_open),
            "contact": stats.in_contact,
            "normal_force": stats.mean_normal_force_n,
            "time_s": self._time_s(),
            "unstable": fault is not None,
            "fault": fault,
            "valve_closed_steps": stats.valve_closed_steps,
            "saturated_steps": stats.saturated_steps,
            "halted": self.controller.halted,
            "halted_at_s": self._halted_at_s,
        }

    def refused_step_j(self) -> float:
        """The energy the tank's ceiling refused since the last call (J; since the reset at the
        first): the controller's count less what it was then. A step's ``info["energy_refused"]``;
        the pool's compiled step computes it the same way."""
        total = self.controller.state[ufic.S_REFUSED]
        step = float(total - self._ep[E_REFUSED])
        self._ep[E_REFUSED] = total
        return step

    def _time_s(self) -> float:
        return self._step_index * self.control_period_s

    def _warnings(self) -> np.ndarray:
        return self.data.warning.number[_WARNINGS].copy()

    def render(self):
        return self.render_frame()

    def render_frame(self, decorate=None) -> np.ndarray | None:
        """The frame of ``render_mode`` from the "side" camera: RGB (H, W, 3) uint8, depth
        (H, W) float32 in metres, or (human) the viewer window brought up to date (None);
        ``decorate(scene)`` may add geoms to the ``mujoco.MjvScene`` before it is drawn (a
        task's dirt, say). None without a render mode."""
        if self.render_mode is None:
            return None
        if self.render_mode == "human":
            if self._viewer is None:
                from mujoco import viewer

                self._viewer = viewer.launch_passive(self.model, self.data)
            self._viewer.sync()
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, height=self._height, width=self._width)
            if self.render_mode == "depth_array":
                self._renderer.enable_depth_rendering()
        self._renderer.update_scene(self.data, camera="side")
        if decorate is not None:
            decorate(self._renderer.scene)
        return self._renderer.render().copy()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None

    def __getstate__(self):
        # A MuJoCo Renderer holds GL pointers and cannot be pickled; a copy makes its own.
        self.last_stats  # noqa: B018 -- a pooled step's stats, built before the job is dropped
        state = self.__dict__.copy()
        state["_renderer"] = state["_viewer"] = None
        state.pop("_period_jobs", None)  # they hold this copy's raw MuJoCo addresses
        state["_stats_job"] = state["_solo"] = None
        state["_prepared"] = {}  # keyed by the skills' ids, which a copy's skills do not have
        return state


class InjectionOnly(gym.ActionWrapper, RecordConstructorArgs):
    """Narrow the action to the energy injected per step; the reference supplies pose and force.

    The action is ``Box(1,)`` in J, [0, 1]: what a tank-scheduling policy decides (a
    low-level interface with the simulator's reward; ``tmskills/TankSchedule-v1`` is the
    learning task, with normalised actions and a reward for the schedule).
    """

    def __init__(self, env: gym.Env):
        RecordConstructorArgs.__init__(self)
        gym.ActionWrapper.__init__(self, env)
        self.action_space = spaces.Box(*ACTION_BOUNDS["inject"], shape=(1,), dtype=np.float64)

    def action(self, action):
        full = np.zeros(self.env.action_space.shape)  # type: ignore[type-var]  # a Box's shape is a tuple
        full[ACTION_INJECT] = float(np.asarray(action).reshape(-1)[0])
        return full
