"""``tmskills/WipeDirt-v1``: wipe the dirt off a surface, pressing within a force band."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from tmskills.cell import linalg
from tmskills.cell.geometry import mat_to_quat, tool_rotation
from tmskills.cell.tool import PAD_RADIUS_M
from tmskills.control import ufic
from tmskills.envs import periods
from tmskills.envs.checks import (
    RENDER_MODES,
    EpisodeGuard,
    check_action,
    check_seed,
    int_arg,
    pair_arg,
    real_arg,
    reset_options,
    warn_if_cut,
)
from tmskills.envs.wiping import WipingEnv
from tmskills.errors import UserError
from tmskills.skill import Skill
from tmskills.tasks import dirt_grid, dirt_step
from tmskills.tasks.base import ActionDelay, Randomisation, friction_geoms, reward_total, unit_to_range

POLICY_PERIOD_S = 0.1  # 10 Hz: one action = 10 control periods = 100 UFIC/physics ticks
EPISODE_S = 15.0  # 150 actions: the registered TimeLimit, and the scale of the time observation
REGION_M = 0.20  # the dirty square's side, centred on the surface
CELL_M = 0.01  # dirt grid: 1 x 1 cm cells (20 x 20)
MAP_CELLS = 10  # the observation's coarse map: 10 x 10 blocks of 2 x 2 cells
SPEED_MAX_M_S = 0.10  # the planned skills' range is 0.02-0.1 m/s
FORCE_RANGE_N = (1.0, 15.0)  # commanded pressing force
CLEAN_BAND_N = (3.0, 10.0)  # a cell is cleaned when the pad passes pressing within this band
START_HEIGHT_M = 0.005  # the pad starts 5 mm above the surface
TANK_ENERGY_J = 20.0  # ample for 15 s (a zigzag at 0.1 m/s and 5 N draws ~7 J)
PATCHES = (2, 4)  # dirt patches per episode
PATCH_SEMI_AXES_M = (0.02, 0.05)
MIN_DIRT_CELLS = 8
FORCE_SCALE_N = 10.0  # observation scale of forces

OBS_LAYOUT = (
    ("pad_xy", 2),
    ("pad_velocity", 2),
    ("target_xy", 2),
    ("target_velocity", 2),
    ("normal_force", 1),
    ("force_command", 1),
    ("contact", 1),
    ("tank", 1),
    ("time", 1),
    ("cleaned", 1),
    ("nearest_dirt_direction", 2),
    ("nearest_dirt_distance", 1),
    ("to_dirt_centroid", 2),
    ("dirt_map", MAP_CELLS * MAP_CELLS),
)
OBS_SLICES: dict[str, slice] = {}
_i = 0
for _name, _n in OBS_LAYOUT:
    OBS_SLICES[_name] = slice(_i, _i + _n)
    _i += _n
OBS_SIZE = _i
# Bounds of each entry (the observation is clipped to them; only a fault reaches beyond).
OBS_BOUNDS = {
    "pad_xy": 2.0,
    "pad_velocity": 5.0,
    "target_xy": 1.0,
    "target_velocity": 1.0,
    "normal_force": 10.0,
    "force_command": 5.0,
    "contact": 1.0,
    "tank": 2.0,
    "time": 40.0,
    "cleaned": 1.0,
    "nearest_dirt_direction": 1.0,
    "nearest_dirt_distance": 3.0,
    "to_dirt_centroid": 2.0,
    "dirt_map": 1.0,
}
OBS_LOW, OBS_HIGH = np.zeros(OBS_SIZE, np.float32), np.zeros(OBS_SIZE, np.float32)
for _name, _bound in OBS_BOUNDS.items():
    OBS_HIGH[OBS_SLICES[_name]] = _bound
    OBS_LOW[OBS_SLICES[_name]] = (
        -_bound
        if _name
        in ("pad_xy", "pad_velocity", "target_xy", "target_velocity", "nearest_dirt_direction", "to_dirt_centroid")
        else 0.0
    )
REWARD_TERMS = ("reward_clean", "reward_energy", "reward_force", "reward_contact", "reward_fault")


class WipeDirtEnv(gym.Env):
    """Wipe the dirt off a surface with the Panda's felt pad, pressing within a force band.

    ## Description
    A square of ``region_m`` (20 cm) at the centre of the surface carries dirt on a grid of
    1 x 1 cm cells, in two to four elliptical patches drawn from the seed. A cell is cleaned
    when the centre of the Ø 40 mm pad passes within 20 mm of it while the pad touches the
    surface and presses, averaged over a 10 ms control period, within ``clean_band_n``
    (3-10 N). The policy steers the pad along the surface and sets how hard it presses; the
    unified force-impedance controller (UFIC) and its energy tank, simulated at 1 kHz as in
    ``tmskills/Wiping-v0``, execute the command, so the friction the pad works against is
    paid from the tank and shows in the reward. This is robosuite's Wipe task with a
    measured contact force, a force band and an energy account.

    One step is ``policy_period_s`` = 0.1 s (10 Hz): 10 control periods of 10 ms, 100 UFIC
    and physics ticks.

    ## Action Space
    ``Box(-1, 1, (3,), float32)``, mapped linearly to:

    | index | meaning | -1 | 0 | 1 | unit |
    |---|---|---|---|---|---|
    | 0 | velocity of the pad's target along the surface's local x (away from the robot) | -0.1 | 0 | 0.1 | m/s |
    | 1 | velocity of the target along local y (the robot's right to its left) | -0.1 | 0 | 0.1 | m/s |
    | 2 | desired pressing force f_d along the tool axis | 1 | 8 | 15 | N |

    The target is a point on the surface; within a step its velocity and f_d ramp linearly
    from the previous command to the new one (acceleration <= 2 m/s²), and it stops at the
    edge of the dirty square (it never leaves it, and nothing accumulates beyond it). The
    controller's reference is the surface point under the target, the tool axis along the
    inward normal, and the target's velocity as feed-forward. A zero action holds the pad
    where it is at 8 N.

    ## Observation Space
    ``Box(low, high, (119,), float32)``; positions and velocities in the surface's local frame
    (x away from the robot, y to its left), scaled so a default MLP can use them, and clipped
    to the bounds below:

    | index | meaning | scale | bounds |
    |---|---|---|---|
    | 0-1 | pad-face centre (x, y) | / (region_m / 2): [-1, 1] over the dirty square | ±2 |
    | 2-3 | pad velocity along the surface | / 0.1 m/s | ±5 |
    | 4-5 | target (x, y) | / (region_m / 2) | ±1 |
    | 6-7 | target velocity (the last command) | / 0.1 m/s | ±1 |
    | 8 | measured normal force (mean of the last control period) | / 10 N | 0-10 |
    | 9 | commanded f_d | / 10 N | 0-5 |
    | 10 | contact (fraction of the step's control periods ending in contact) | - | 0-1 |
    | 11 | tank energy | / initial tank energy | 0-2 |
    | 12 | time since the reset | / 15 s | 0-40 |
    | 13 | fraction of the dirt cleaned | - | 0-1 |
    | 14-15 | unit vector from the pad to the nearest dirty cell's centre (x, y) | - | ±1 |
    | 16 | distance from the pad to that centre | / (region_m / 2) | 0-3 |
    | 17-18 | from the pad to the centroid of the remaining dirt (robosuite's ``gripper_to_wipe_centroid``) | / (region_m / 2) | ±2 |
    | 19-118 | dirt map: 10 x 10 blocks of 2 x 2 cells, the dirty fraction of each block, row-major with rows along x (index ``19 + 10 i + j``: block i along x, j along y) | - | 0-1 |

    (14-18 are zero once the dirt is gone.)

    ## Rewards
    The reward of a step is the sum of five terms, each in ``info`` under its name:

    * ``reward_clean`` = ``clean_weight`` (100) x the dirt cleaned this step / all the dirt of
      the episode: an episode that cleans everything earns 100 from it.
    * ``reward_energy`` = -``energy_weight`` (2 per J) x the energy the tank paid this step
      (``info["energy_paid"]``, J: the sum over its 10 ms control periods of what each drew
      from the tank, a period that returned energy counting as zero): friction, damping and
      reorientation cost. Energy returned to the tank (``info["energy_drawn"]`` is the net,
      refunds included) never earns reward: a policy cannot farm it by pumping the pad.
    * ``reward_force`` = -``force_weight`` (1) x the mean over the step's control periods of
      ``max(0, f_n - 10 N) / 10 N``: pressing harder than the band.
    * ``reward_contact`` = -``contact_weight`` (1) x the fraction of the step's control periods
      out of contact, counted from the first touch on.
    * ``reward_fault`` = -``fault_penalty`` (50) on a step that ends the episode on a fault
      (numerical instability, joint speed, implausible force, pad through the surface).

    ## Starting State
    Dirt: ``U{2..4}`` ellipses with semi-axes ``U(2, 5)`` cm, centres uniform over the dirty
    square, orientations uniform (redrawn until at least 8 cells are dirty). The pad starts
    at rest 5 mm above a point drawn uniformly from the central 80 % of the square, tool axis
    along the inward normal; the tank holds ``tank_energy_j`` (20 J). ``reset(seed=s)``
    draws all of it from ``s``: the same seed gives the same episode.
    With randomisation (``friction_range``, ``ft_noise_range_n``, ``clean_band_jitter_n``,
    ``surface_shift_range_m``, ``surface_tilt_range_deg``, ``latency_range_steps``), the reset
    draws this episode's friction, F/T noise, clean band, surface pose and latency from the
    same seed (in ``info``); with none (the default) nothing more is drawn.
    ``options={"dirt": mask, "start_xy": (x, y)}`` sets them instead (a (20, 20) mask of
    true/false or 0/1 -- NaN is no dirt -- indexed [x, y], and a start point in m in the local
    frame inside the square).

    ## Episode End
    Terminated when at least ``success_fraction`` (95 %) of the dirt is clean
    (``info["is_success"]``), or on a fault (``info["fault"]`` says which). Truncated by the
    time limit: ``gym.make``'s ``TimeLimit``, 150 steps (15 s) as registered, or
    ``gym.make(..., max_episode_steps=n)``'s n, which governs (the environment itself sets no
    limit unless given ``episode_s``; made directly, ``WipeDirtEnv(episode_s=15.0)`` ends its
    episodes itself). ``step`` outside an episode raises ``gymnasium.error.ResetNeeded``.

    ## Info
    The five ``reward_*`` terms; ``cleaned_fraction``, ``cleaned_cm2``, ``dirt_cm2``,
    ``newly_cleaned_cm2``; ``energy_paid`` (J this step, what the reward charges),
    ``energy_drawn`` (J this step, net of refunds), ``energy_total`` (J this episode, net),
    ``energy_refused`` (J this step: what the tank's ceiling did not store),
    ``tank_energy`` (J), ``normal_force`` (N, mean of the step), ``force_command`` (N),
    ``contact`` (fraction), ``pad_xy`` (m, local), ``time_s``, ``is_success``, ``fault``.

    ## Arguments
    | keyword | default | meaning |
    |---|---|---|
    | surface | "planar" | "planar", "inclined" or "curved" (ground-truth height, ~2-3x the cost per step) |
    | friction | 0.4 | Coulomb friction of pad and surface |
    | render_mode | None | None, "rgb_array" (dirty cells drawn in brown), "depth_array" (m, float32) or "human" (a viewer window; refused without a display) |
    | episode_s | None | the environment's own time limit (s); None: the ``TimeLimit`` alone ends episodes |
    | policy_period_s | 0.1 | one step (a multiple of 10 ms) |
    | region_m | 0.2 | side of the dirty square (m; a multiple of 2 cm, <= 0.3) |
    | speed_max_m_s | 0.1 | the target speed at |action| = 1 per axis |
    | force_range_n | (1, 15) | f_d at action -1 and +1 |
    | clean_band_n | (3, 10) | the normal force that cleans |
    | patches | (2, 4) | fewest and most dirt patches |
    | tank_energy_j | 20.0 | the tank at the start |
    | clean_weight, energy_weight, force_weight, contact_weight, fault_penalty | 100, 2, 1, 1, 50 | reward weights |
    | success_fraction | 0.95 | the clean fraction that ends the episode as a success |
    | friction_range | None | (low, high): each episode's friction drawn ``U(low, high)`` (replaces ``friction``) |
    | ft_noise_range_n | None | (low, high) N: each episode's F/T normal-force noise σ drawn ``U(low, high)`` |
    | clean_band_jitter_n | 0.0 | each episode's clean band: each bound of ``clean_band_n`` moved by ``U(-j, j)`` N |
    | surface_shift_range_m | None | (low, high) m, within ±0.02: the surface moved along its normal (the reference still follows the registered surface) |
    | surface_tilt_range_deg | None | (low, high) deg, within ±5: the surface turned about its tilt axis (world x) |
    | latency_range_steps | None | (low, high) whole steps, 0-10: each action acts that many steps late (the Box's centre acts until the first arrives) |
    | width, height | 320, 240 | rendered frame size |

    ## Version History
    * v1: the energy term charges the energy paid, never rewarding a refund (v0: the net,
      so a step that returned energy earned reward); ``max_episode_steps`` given to
      ``gym.make`` governs (v0: the environment's own 15 s cut first); observation 12 is the
      time since the reset / 15 s (v0: the time left / ``episode_s``).
    * v0: initial version.

    The environment pickles with its state (the renderer is dropped and rebuilt).
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 10}

    def __init__(
        self,
        surface: str = "planar",
        friction: float = 0.4,
        render_mode: str | None = None,
        *,
        episode_s: float | None = None,
        policy_period_s: float = POLICY_PERIOD_S,
        region_m: float = REGION_M,
        speed_max_m_s: float = SPEED_MAX_M_S,
        force_range_n=FORCE_RANGE_N,
        clean_band_n=CLEAN_BAND_N,
        patches=PATCHES,
        tank_energy_j: float = TANK_ENERGY_J,
        clean_weight: float = 100.0,
        energy_weight: float = 2.0,
        force_weight: float = 1.0,
        contact_weight: float = 1.0,
        fault_penalty: float = 50.0,
        success_fraction: float = 0.95,
        friction_range=None,
        ft_noise_range_n=None,
        clean_band_jitter_n: float = 0.0,
        surface_shift_range_m=None,
        surface_tilt_range_deg=None,
        latency_range_steps=None,
        width: int = 320,
        height: int = 240,
    ):
        self.episode_s = (
            None if episode_s is None else real_arg("episode_s", episode_s, 0.0, 600.0, low_open=True, unit="s")
        )
        region_m = real_arg("region_m", region_m, 0.02, 0.30, unit="m")
        self.speed_max_m_s = real_arg("speed_max_m_s", speed_max_m_s, 0.0, 0.5, low_open=True, unit="m/s")
        self.force_range_n = pair_arg("force_range_n", force_range_n, 0.0, 50.0, "N")
        self.clean_band_n = pair_arg("clean_band_n", clean_band_n, 0.0, 50.0, "N")
        try:
            lo, hi = (int_arg("patches", p, 1, 20) for p in patches)
        except TypeError:
            raise UserError(f"patches must be a pair (fewest, most), got {patches!r}") from None
        if lo > hi:
            raise UserError(f"patches must be (fewest, most) with fewest <= most, got {patches!r}")
        self.patches = (lo, hi)
        self.weights = {
            name: real_arg(name, value, 0.0, None)
            for name, value in (
                ("clean_weight", clean_weight),
                ("energy_weight", energy_weight),
                ("force_weight", force_weight),
                ("contact_weight", contact_weight),
                ("fault_penalty", fault_penalty),
            )
        }
        self.success_fraction = real_arg("success_fraction", success_fraction, 0.0, 1.0, low_open=True)
        n_cells = int(round(region_m / CELL_M))
        if abs(n_cells * CELL_M - region_m) > 1e-9 or n_cells % MAP_CELLS:
            raise UserError(f"region_m must be a multiple of {MAP_CELLS * CELL_M:g} m, got {region_m}")
        self.region_m, self.n_cells = region_m, n_cells
        # Randomisation, drawn per episode from reset(seed)'s generator; off by default, and then
        # nothing is drawn, so the episodes are those of an environment without the options.
        self.randomisation = Randomisation(
            friction_range, ft_noise_range_n, surface_shift_range_m, surface_tilt_range_deg, latency_range_steps
        )
        self._delay = ActionDelay()
        self.physics: dict = {}
        self.clean_band_jitter_n = real_arg(
            "clean_band_jitter_n", clean_band_jitter_n, 0.0, (self.clean_band_n[1] - self.clean_band_n[0]) / 2, unit="N"
        )
        self.sim = WipingEnv(
            surface,
            friction,
            render_mode,
            max_episode_s=np.inf,
            tank_energy_j=tank_energy_j,
            width=width,
            height=height,
        )
        self._friction_geoms = friction_geoms(self.sim)
        self.friction = self.sim.cell.friction
        s = self.sim.surface
        if s.end_y_m is not None or region_m / 2 + PAD_RADIUS_M > min(s.size_m) / 2:
            raise UserError(f"surface {s.name!r} cannot carry a {region_m} m dirty square")
        self.surface = s
        self.tank_energy_j = self.sim.default_tank_energy_j
        period = self.sim.control_period_s
        self.repeat = int(
            round(real_arg("policy_period_s", policy_period_s, 0.0, 1.0, low_open=True, unit="s") / period)
        )
        if self.repeat < 1 or abs(self.repeat * period - policy_period_s) > 1e-9:
            raise UserError(f"policy_period_s must be a multiple of {period:g} s, got {policy_period_s}")
        self.policy_period_s = self.repeat * period
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.policy_period_s))}
        self.max_steps = None  # the environment's own limit (steps), if episode_s sets one
        if self.episode_s is not None:
            self.max_steps = int(np.ceil(self.episode_s / self.policy_period_s - 1e-9))
            warn_if_cut("tmskills/WipeDirt-v1", self.max_steps, f"episode_s = {self.episode_s:g} s")

        self.action_space: spaces.Box = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self.observation_space = spaces.Box(OBS_LOW, OBS_HIGH, dtype=np.float32)

        self._tick_s = float(self.sim.model.opt.timestep)
        self._ticks = self.repeat * self.sim.substeps
        self._frac = np.arange(1, self._ticks + 1) / self._ticks
        centres = (np.arange(n_cells) + 0.5) * CELL_M - region_m / 2
        self._cx, self._cy = np.meshgrid(centres, centres, indexing="ij")
        self._centre, self._rotation = np.asarray(s.center_m, dtype=float), s.rotation
        self._local = np.zeros(3)
        self._sums = np.zeros(6)  # dirt_grid.clean_periods' sums of a step
        self._features = np.zeros(dirt_grid.N_FEATURES)
        self._blocks = np.zeros((MAP_CELLS, MAP_CELLS))
        self._head = np.zeros(6)  # the observation's entries 8-13 (_get_obs)
        self._glide_v, self._glide_xy = np.zeros((self._ticks, 2)), np.zeros((self._ticks, 2))  # glide_flat's scratch
        self._flat_quat = None if not s.is_flat else mat_to_quat(tool_rotation(self._normal(0.0, 0.0)))
        self._guard = EpisodeGuard()

    # ----------------------------------------------------------------- geometry
    def _normal(self, x: float, y: float) -> np.ndarray:
        """Outward unit normal (world) of the true surface at local (x, y)."""
        s, h = self.surface, 1e-4
        n = np.cross(
            s.surface_point(x + h, y) - s.surface_point(x - h, y), s.surface_point(x, y + h) - s.surface_point(x, y - h)
        )
        return n / linalg.norm(n)

    def _quat_at(self, x: float, y: float) -> np.ndarray:
        return self._flat_quat if self._flat_quat is not None else mat_to_quat(tool_rotation(self._normal(x, y)))

    # ----------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = reset_options(options, ("dirt", "start_xy"))
        seed = check_seed(seed)
        dirt = start = None
        if "dirt" in options:
            dirt = np.asarray(options["dirt"])
            # Only true/false or 0/1: NaN (or 0.5) cast to bool would count as dirt.
            binary = dirt.dtype == bool or (np.issubdtype(dirt.dtype, np.number) and bool(np.isin(dirt, (0, 1)).all()))
            if dirt.shape != (self.n_cells, self.n_cells) or not binary or not dirt.any():
                raise ValueError(
                    f"options['dirt'] must be a ({self.n_cells}, {self.n_cells}) mask "
                    f"of true/false (or 0/1) with at least one dirty cell, got shape "
                    f"{dirt.shape}, dtype {dirt.dtype}"
                )
            dirt = dirt.astype(bool)
        if "start_xy" in options:
            start = np.asarray(options["start_xy"], dtype=float)
            half = self.region_m / 2
            if start.shape != (2,) or not np.all(np.isfinite(start)) or np.any(np.abs(start) > half):
                raise ValueError(
                    f"options['start_xy'] must be (x, y) in m within +-{half:g}, got {options['start_xy']!r}"
                )
        super().reset(seed=seed)
        rng = self.np_random
        if dirt is None:
            dirt = self._draw_dirt(rng)
        if start is None:
            start = rng.uniform(-0.4 * self.region_m, 0.4 * self.region_m, 2)
        self._randomise(rng)
        # The simulator starts at rest above the start point: a one-sample "hold" skill.
        normal = self._normal(*start)
        pos = self.surface.surface_point(*start) + START_HEIGHT_M * normal
        quat = self._quat_at(*start)
        f0 = unit_to_range(0.0, *self.force_range_n)
        hold = Skill(
            time_s=np.array([0.0, self.sim.control_period_s]),
            position_m=np.array([pos, pos]),
            quat=np.array([quat, quat]),
            twist=np.zeros((2, 6)),
            force_n=f0,
            meta={"task": "WipeDirt-v1"},
        )
        self.sim.reset(options={"skill": hold, "tank_energy_j": self.tank_energy_j})

        self._dirt0 = dirt.copy()
        self._dirt = dirt.copy()
        self._dirt_total = int(dirt.sum())
        self._dirt_left = self._dirt_total  # kept by _step_tail: a sum of the grid three times a step was 5 % of it
        self._target = np.array(start, dtype=float)
        self._velocity = np.zeros(2)
        self._force_cmd = f0
        self._last_point = self.surface.surface_point(*start)
        self._last_quat = quat
        self._touched = False
        self._steps = 0
        self._energy_total = 0.0
        self._last = {"normal_force": 0.0, "contact": 0.0}
        self._guard.started()
        return self._get_obs(), self._get_info({t: 0.0 for t in REWARD_TERMS}, 0, 0.0, None)

    def _randomise(self, rng: np.random.Generator) -> None:
        """This episode's draws of the randomised quantities (none drawn when all are off)."""
        self.physics = self.randomisation.draw(rng, self.sim, self._friction_geoms, self.sim.cell.friction)
        self.friction = self.physics["friction"]
        self._delay.reset(self.physics["latency_steps"], idle=np.zeros(3, dtype=np.float32))
        j = self.clean_band_jitter_n
        self._clean_band = (
            self.clean_band_n if j == 0.0 else tuple(float(b + rng.uniform(-j, j)) for b in self.clean_band_n)
        )

    def _draw_dirt(self, rng: np.random.Generator) -> np.ndarray:
        half = self.region_m / 2
        while True:
            dirt = np.zeros((self.n_cells, self.n_cells), dtype=bool)
            for _ in range(int(rng.integers(self.patches[0], self.patches[1] + 1))):
                cx, cy = rng.uniform(-half, half, 2)
                a, b = rng.uniform(*PATCH_SEMI_AXES_M, 2)
                phi = rng.uniform(0.0, np.pi)
                dx, dy = self._cx - cx, self._cy - cy
                u = dx * math.cos(phi) + dy * math.sin(phi)
                v = -dx * math.sin(phi) + dy * math.cos(phi)
                dirt |= (u / a) ** 2 + (v / b) ** 2 <= 1.0
            if dirt.sum() >= MIN_DIRT_CELLS:
                return dirt

    def step(self, action):
        pos, quat, twist, force = self._step_begin(action)
        # The step's control periods in one compiled call; the dirt is cleaned after it, period
        # by period, where the pad was at the end of each (the bookkeeping moves no physics).
        return self._step_end(*self.sim.advance_periods(pos, quat, twist, force, self.repeat))

    # A step in two halves around its physics (the pool, tmskills.envs.pool, runs the physics
    # of many environments at once in between).
    def _step_begin(self, action):
        """Checks and the step's 1 kHz reference (pose, twist, force rows of ``repeat`` periods)."""
        self._guard.check()
        a = self._delay(check_action(action, self.action_space))
        v_cmd = a[:2] * self.speed_max_m_s
        f_cmd = unit_to_range(a[2], *self.force_range_n)
        return self._reference(v_cmd, f_cmd)

    def _step_end(self, periods, pads, fault):
        """The step's bookkeeping once its periods have run (:meth:`WipingEnv.advance_periods`'s
        results): dirt, reward terms, end flags, observation, info."""
        drawn = paid = excess = 0.0
        contact_steps = lost_steps = cleaned = 0
        forces = []
        lo, hi = self._clean_band
        for stats, pad in zip(periods, pads):
            drawn += stats.energy_drawn_j
            paid += max(stats.energy_drawn_j, 0.0)
            f_n = stats.mean_normal_force_n
            forces.append(f_n)
            excess += max(0.0, f_n - hi) / hi
            self._touched = self._touched or stats.in_contact
            contact_steps += stats.in_contact
            lost_steps += self._touched and not stats.in_contact
            if stats.in_contact and lo <= f_n <= hi:
                cleaned += self._clean(pad)
        return self._step_tail(drawn, paid, excess, contact_steps, lost_steps, cleaned, forces, fault)

    def _step_end_rows(self, rows, pads, fault):
        """:meth:`_step_end` from the periods' rows (``WipingEnv._periods_rows``, as the pool
        runs it): the loop over the periods in one compiled call
        (:func:`dirt_grid.clean_periods`), the same arithmetic in the same order."""
        sums, forces = self._sums, np.empty(len(rows))
        lo, hi = self._clean_band
        self._touched = dirt_grid.clean_periods(
            rows,
            ufic.O_DRAWN,
            ufic.O_FN_SUM,
            ufic.O_N,
            ufic.O_CONTACT_LAST,
            periods.R_TCP,
            self._dirt,
            self._cx,
            self._cy,
            self._centre,
            self._rotation,
            self._local,
            PAD_RADIUS_M,
            lo,
            hi,
            self._touched,
            sums,
            forces,
        )
        drawn, paid, excess, contact_steps, lost_steps, cleaned = sums.tolist()
        return self._step_tail(
            drawn,
            paid,
            excess,
            int(contact_steps),
            int(lost_steps),
            int(cleaned),
            forces.tolist(),
            fault,
        )

    def _step_tail(self, drawn, paid, excess, contact_steps, lost_steps, cleaned, forces, fault):
        """The step's end after its periods' sums: reward terms, end flags, observation, info."""
        done_periods = len(forces)
        self._dirt_left -= cleaned
        self._steps += 1
        self._energy_total += drawn
        self._last = {"normal_force": forces[-1], "contact": contact_steps / done_periods}
        w = self.weights
        terms = {
            "reward_clean": w["clean_weight"] * cleaned / self._dirt_total,
            "reward_energy": -w["energy_weight"] * paid,
            "reward_force": -w["force_weight"] * excess / done_periods,
            "reward_contact": -w["contact_weight"] * lost_steps / done_periods,
            "reward_fault": -w["fault_penalty"] if fault is not None else 0.0,
        }
        success = self._cleaned_fraction() >= self.success_fraction - 1e-12
        terminated = fault is not None or success
        truncated = not terminated and self.max_steps is not None and self._steps >= self.max_steps
        if terminated or truncated:
            self._guard.ended()
        obs = self._get_obs()
        mean_force = float(np.asarray(forces).sum()) / done_periods  # np.mean's bits without its Python layers
        info = self._get_info(terms, cleaned, drawn, fault, mean_force, paid, self.sim.refused_step_j())
        if self.render_mode == "human":
            self.render()
        return obs, reward_total(terms), bool(terminated), bool(truncated), info

    def _reference(self, v_cmd: np.ndarray, f_cmd: float):
        """The step's 1 kHz reference: the target glides on the surface, velocity and force ramp."""
        dt, half = self._tick_s, self.region_m / 2
        if self._flat_quat is not None:  # one compiled call (dirt_step.glide_flat: the same bits)
            t = self._ticks
            pos, quat, twist, force = np.empty((t, 3)), np.empty((t, 4)), np.empty((t, 6)), np.empty(t)
            dirt_step.glide_flat(
                self._velocity,
                np.asarray(v_cmd, dtype=np.float64),  # a latency's idle action is float32 zeros
                self._frac,
                self._target,
                dt,
                half,
                self._rotation,
                self._centre,
                self._last_point,
                self._flat_quat,
                self._force_cmd,
                f_cmd,
                self._glide_v,
                self._glide_xy,
                pos,
                quat,
                twist,
                force,
            )
            self._force_cmd = f_cmd
            return pos, quat, twist, force
        return self._glide_numpy(v_cmd, f_cmd)

    def _glide_numpy(self, v_cmd: np.ndarray, f_cmd: float):
        """:meth:`_reference` in numpy, on any surface (the curved panel's orientation changes
        along the glide; a flat surface's reference is :func:`dirt_step.glide_flat`'s, whose
        bits this gives too: ``tests/test_tasks.py``)."""
        dt, half = self._tick_s, self.region_m / 2
        v = self._velocity + (v_cmd - self._velocity) * self._frac[:, None]
        xy = self._target + np.cumsum(v, axis=0) * dt
        if np.any(np.abs(xy) > half):
            xy = self._integrate_clipped(v, dt, half)  # the target stops at the square's edge
        end = xy[-1]
        at_wall = (np.abs(end) >= half - 1e-12) & (np.sign(v_cmd) == np.sign(end))
        self._velocity = np.where(at_wall, 0.0, v_cmd)
        self._target = end.copy()
        point = self.surface.surface_point(xy[:, 0], xy[:, 1])
        twist = np.zeros((self._ticks, 6))
        twist[:, :3] = np.diff(np.vstack([self._last_point, point]), axis=0) / dt
        self._last_point = point[-1].copy()
        n = self.sim.substeps
        if self._flat_quat is not None:
            quat = np.repeat(self._flat_quat[None], self._ticks, axis=0)
        else:  # the curved panel: orientation per control period, its angular velocity as twist
            quat = np.empty((self._ticks, 4))
            rel, inv, omega = np.zeros(4), np.zeros(4), np.zeros(3)
            for c in range(self.repeat):
                q = self._quat_at(*xy[(c + 1) * n - 1])
                mujoco.mju_negQuat(inv, self._last_quat)
                mujoco.mju_mulQuat(rel, q, inv)
                mujoco.mju_quat2Vel(omega, rel, n * dt)
                quat[c * n : (c + 1) * n] = q
                twist[c * n : (c + 1) * n, 3:] = omega
                self._last_quat = q
        force = self._force_cmd + (f_cmd - self._force_cmd) * self._frac
        self._force_cmd = f_cmd
        return point, quat, twist, force

    def _integrate_clipped(self, v: np.ndarray, dt: float, half: float) -> np.ndarray:
        xy = np.empty_like(v)
        p = self._target.copy()
        for k in range(len(v)):
            p = np.clip(p + v[k] * dt, -half, half)
            xy[k] = p
        return xy

    def _clean(self, pad_world: np.ndarray) -> int:
        """Clean the dirty cells under the pad at ``pad_world``; returns how many."""
        x, y = self._pad_local(pad_world)
        return dirt_grid.clean_under(self._dirt, self._cx, self._cy, x, y, PAD_RADIUS_M)

    def _pad_local(self, pad_world: np.ndarray | None = None) -> tuple[float, float]:
        """The pad face's local (x, y) (m), now or at ``pad_world``."""
        if pad_world is None:
            pad_world = self.sim.data.site_xpos[self.sim.cell.tcp_site]
        dirt_grid.to_local(pad_world, self._centre, self._rotation, self._local)
        return float(self._local[0]), float(self._local[1])

    def _cleaned_fraction(self) -> float:
        return 1.0 - np.int64(self._dirt_left) / self._dirt_total  # as 1.0 - dirt.sum() / total

    # ----------------------------------------------------------------- observation, info
    def pad_xy(self) -> np.ndarray:
        """The pad-face centre in the surface's local (x, y), m."""
        return np.array(self._pad_local())

    def _get_obs(self) -> np.ndarray:
        """The observation (the class docstring's table), in one compiled call
        (:func:`dirt_step.observe`: the numpy version's bits)."""
        head = self._head
        head[0] = self._last["normal_force"] / FORCE_SCALE_N
        head[1] = self._force_cmd / FORCE_SCALE_N
        head[2] = self._last["contact"]
        head[3] = self.sim.controller.tank_energy_j / max(self.tank_energy_j, 1e-9)
        head[4] = self._steps * self.policy_period_s / EPISODE_S
        head[5] = self._cleaned_fraction()
        obs = np.empty(OBS_SIZE, dtype=np.float32)
        sim = self.sim
        dirt_step.observe(
            self._dirt,
            self._cx,
            self._cy,
            sim.data.site_xpos[sim.cell.tcp_site],
            self._centre,
            self._rotation,
            self._local,
            self.n_cells // MAP_CELLS,
            self._features,
            self._blocks,
            sim.controller.twist,
            self.region_m / 2,
            self.speed_max_m_s,
            self._target,
            self._velocity,
            head,
            OBS_LOW,
            OBS_HIGH,
            obs,
        )
        return obs

    def _get_info(
        self,
        terms: dict,
        cleaned: int,
        drawn: float,
        fault: str | None,
        normal_force: float | None = None,
        paid: float = 0.0,
        refused: float = 0.0,
    ) -> dict:
        cell_cm2 = (CELL_M * 100) ** 2
        fraction = self._cleaned_fraction()
        return {
            **terms,
            "cleaned_fraction": fraction,
            "cleaned_cm2": (self._dirt_total - self._dirt_left) * cell_cm2,
            "dirt_cm2": self._dirt_total * cell_cm2,
            "newly_cleaned_cm2": cleaned * cell_cm2,
            "energy_paid": paid,
            "energy_drawn": drawn,
            "energy_total": self._energy_total,
            "energy_refused": refused,
            "tank_energy": self.sim.controller.tank_energy_j,
            "normal_force": self._last["normal_force"] if normal_force is None else normal_force,
            "force_command": self._force_cmd,
            "contact": self._last["contact"],
            "pad_xy": self._local[:2].copy(),  # where _get_obs, called just before, found the pad
            "time_s": self._steps * self.policy_period_s,
            "is_success": fraction >= self.success_fraction - 1e-12,
            "fault": fault,
            "unstable": fault is not None,
            **self.physics,
            "clean_band_n": self._clean_band,
        }

    @property
    def dirt(self) -> np.ndarray:
        """The dirt still on the surface: a (n, n) bool mask indexed [x, y] (a copy)."""
        return self._dirt.copy()

    def render(self):
        return self.sim.render_frame(decorate=self._draw_dirt_geoms)

    def _draw_dirt_geoms(self, scene: mujoco.MjvScene) -> None:
        """Each dirty cell as a thin brown tile on the surface."""
        rot = self.surface.rotation.reshape(9)
        size = np.array([CELL_M / 2, CELL_M / 2, 0.0005])
        rgba = np.array([0.45, 0.3, 0.1, 1.0], dtype=np.float32)
        for i, j in zip(*np.nonzero(self._dirt)):
            if scene.ngeom >= scene.maxgeom:
                return
            x, y = self._cx[i, j], self._cy[i, j]
            pos = self.surface.surface_point(x, y) + 0.0006 * self._normal(x, y)
            mujoco.mjv_initGeom(scene.geoms[scene.ngeom], int(mujoco.mjtGeom.mjGEOM_BOX), size, pos, rot, rgba)
            scene.ngeom += 1

    def close(self):
        self.sim.close()
