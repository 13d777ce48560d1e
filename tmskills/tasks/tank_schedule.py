"""``tmskills/TankSchedule-v1``: choose the energy tank's injection while a planned skill runs."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from tmskills.cell.surfaces import get_surface
from tmskills.cell.tool import PAD_RADIUS_M
from tmskills.envs import pool
from tmskills.envs.checks import (
    RENDER_MODES,
    EpisodeGuard,
    check_action,
    check_seed,
    int_arg,
    pair_arg,
    real_arg,
    render_mode_arg,
    reset_options,
    warn_if_cut,
)
from tmskills.envs.wiping import ACTION_INJECT, ACTION_SIZE, WipingEnv, _EpisodeField
from tmskills.envs.wiping import OBS_SLICES as SIM_OBS
from tmskills.errors import UserError
from tmskills.expert import expert_energy_j
from tmskills.limits import CONTROL_PERIOD_S, TANK_ENERGY_J
from tmskills.skill import Skill
from tmskills.skills.patterns import PATTERNS
from tmskills.skills.planner import APPROACH_S, RAMP_S, line_along_v, plan_on_surface, skill_from_path
from tmskills.skills.surface_model import scanned_surface
from tmskills.tasks.base import ActionDelay, Randomisation, friction_geoms, reward_total

SURFACES = ("planar", "inclined", "curved")
DROPOFF_PLANNED_ON, DROPOFF_EXECUTED_ON = "planar", "planar_dropoff"
FORCE_RANGE_N = (3.0, 8.0)
SPEED_RANGE_M_S = (0.03, 0.08)
WIPE_RANGE_S = (2.0, 4.0)
DROPOFF_MIN_SPEED_M_S = 0.05
DROPOFF_BEFORE_EDGE = (0.4, 0.7)  # fraction of the line before the edge
HOLD_S = 1.0  # at rest on the last pose after the plan ends
MAX_INJECT_J = 0.05  # per 10 ms step: 5 W; planned wipes draw <= 0.03 J a step
# The action's map is cubic in a > 0 and zero for a <= 0: the Box's centre injects nothing (a
# fresh Gaussian policy's mode, and the zero action, do not feed a fall), and a wipe's 1-30 mJ
# a step spread over a = 0.27 ... 0.84 instead of crowding against 0.
INJECTION_EXPONENT = 3
TANK_START_J = 1e-3  # the valve threshold: open, nothing to spend
ENERGY_SCALE_J = 0.01  # observation: log1p(E / 10 mJ)
TRACK_TOLERANCE = 0.5  # |f - f_d| <= 0.5 f_d counts as tracked for completion
COMPLETE_FRACTION = 0.9

OBS_LAYOUT = (
    ("tank", 1),
    ("drawn", 1),
    ("injected", 1),
    ("normal_force", 1),
    ("desired_force", 1),
    ("force_error", 1),
    ("contact", 1),
    ("valve", 1),
    ("touched", 1),
    ("contact_phase", 1),
    ("planned_speed", 1),
    ("planned_speed_ahead", 1),
    ("planned_turn_rate", 1),
    ("descent_speed", 1),
    ("depth", 1),
    ("progress", 1),
)
OBS_SLICES = {name: slice(i, i + 1) for i, (name, _) in enumerate(OBS_LAYOUT)}
OBS_SIZE = len(OBS_LAYOUT)
# Bounds of each entry (the observation is clipped to them).
OBS_LOW = np.array([0, -10, 0, 0, 0, -3, 0, 0, 0, 0, 0, 0, 0, -10, -10, 0], dtype=np.float32)
OBS_HIGH = np.array([20, 10, 1, 10, 5, 3, 1, 1, 1, 1, 10, 10, 10, 10, 10, 1], dtype=np.float32)
REWARD_TERMS = ("reward_track", "reward_energy", "reward_fall", "reward_board", "reward_fault")
# The info keys whose values stay the same through an episode (and the drawn world's).
EPISODE_INFO = ("desired_force", "scored_steps", "dropoff", "surface", "pattern", "skill_index")


@dataclass(frozen=True)
class Episode:
    """One catalogue entry: the skill as executed (plan + hold), where, and what is scored."""

    index: int
    surface: str  # the surface it runs on
    planned_on: str  # the surface it was planned on (differs for a drop-off)
    dropoff: bool
    skill: Skill
    scored: np.ndarray  # bool per step: the tracking reward counts (contact phase, on the surface)
    speed_m_s: np.ndarray  # planned |linear velocity| per step
    turn_rad_s: np.ndarray  # planned |angular velocity| per step


class TankScheduleEnv(gym.Env):
    """Schedule the energy tank of a planned wipe: enough to track the force, little held.

    ## Description
    The paper's idea as a learning problem (Zhang et al., *Tactile-Morph Skills*). Each
    episode executes a planned skill with the unified force-impedance controller (UFIC) at
    1 kHz (``tmskills/Wiping-v0`` underneath); the controller's power is paid from an energy
    tank whose valve shuts it off when the tank is dry. The policy chooses, every 10 ms
    control step, how much energy to inject. Too little and the controller starves: the
    pad stops pressing and falls behind the plan. Too much and the tank holds energy the
    controller could release at once if contact were lost. A quarter of the episodes
    run a line off the edge of ``planar_dropoff`` (the surface ends at its centre line, a
    rigid board 12 cm below): after the edge, energy in the tank drives the pad down onto
    the board.

    Skills come from a catalogue of ``n_skills`` (128) drawn from ``catalogue_seed``: surface
    (planar, inclined, curved, or the drop-off), pattern (line, zigzag, spiral, random;
    drop-off: a line from the robot's right to its left, 40-70 % of it before the edge), f_d
    ``U(3, 8)`` N, speed ``U(0.03, 0.08)`` m/s (drop-off: at least 0.05), a ``U(2, 4)`` s
    wipe after the planner's 0.6 s approach, then ``hold_s`` (1 s) at rest on the last pose, pressing.
    Each entry is planned on a scan of its surface the first time it is drawn (0.1-0.3 s),
    then cached. Use another ``catalogue_seed`` for held-out skills.

    ## Action Space
    ``Box(-1, 1, (1,), float32)``: the energy injected this step, ``max(a, 0)^3 x
    max_inject_j`` = 0 ... 0.05 J (0-5 W), spread over the step's ten 1 kHz ticks. The centre
    of the Box and everything below it inject nothing (the zero action, and a fresh Gaussian
    policy's mode, leave the tank alone). Planned wipes draw 0.001-0.03 J per step (a = 0.27
    ... 0.84); the cubic gives millijoule resolution where a wipe needs it.
    ``env.unwrapped.injection_j(a)`` and ``action_for(inject_j)`` convert.

    ## Observation Space
    ``Box(low, high, (16,), float32)``, scaled for a default MLP and clipped to the bounds:

    | index | meaning | scale | bounds |
    |---|---|---|---|
    | 0 | tank energy E | log1p(E / 0.01 J) | 0-20 |
    | 1 | energy drawn in the last step | / max_inject_j | ±10 |
    | 2 | energy injected in the last step | / max_inject_j | 0-1 |
    | 3 | measured normal force f_n (mean of the step) | / 10 N | 0-10 |
    | 4 | desired normal force f_d | / 10 N | 0-5 |
    | 5 | force error (f_n - f_d) / f_d | - | ±3 |
    | 6 | pad in contact | 0/1 | 0-1 |
    | 7 | valve open | 0/1 | 0-1 |
    | 8 | the pad has touched a surface this episode | 0/1 | 0-1 |
    | 9 | the skill is past its approach (t >= contact_start_s) | 0/1 | 0-1 |
    | 10 | planned speed now | / 0.1 m/s | 0-10 |
    | 11 | planned speed 0.1 s ahead | / 0.1 m/s | 0-10 |
    | 12 | planned angular speed now | / 1 rad/s | 0-10 |
    | 13 | pad velocity along the tool axis (into the surface) | / 0.1 m/s | ±10 |
    | 14 | pad offset from the plan along the tool axis (deeper than planned > 0) | / 0.01 m | ±10 |
    | 15 | progress through the episode | - | 0-1 |

    ## Rewards
    The reward of a step is the sum of five terms, each in ``info`` under its name:

    * ``reward_track`` = ``track_weight`` (100) x ``score / N``, where, on a *scored* step
      (past the approach, the planned point over the surface: for a drop-off, the pad wholly
      before the edge), ``score = contact x max(0, 1 - |f_n - f_d| / f_d)`` and N is the
      episode's number of scored steps: perfect tracking of the whole skill earns 100.
    * ``reward_energy`` = -``energy_weight`` (10 per J s) x E x 0.01 s: the energy held in the
      tank after the step (what the controller could release at once if contact were lost).
      Holding 200 J for 5 s costs 10,000; holding 5 mJ costs 0.25.
    * ``reward_fall`` = -``fall_weight`` (100 per J) x the energy the tank paid this step if
      the pad had touched the surface and is now off it: the energy that feeds a fall after
      contact loss (0.01-0.05 J a step while falling; the approach before the first touch is
      free).
    * ``reward_board`` = -``board_penalty`` (100) when the pad touches the board (any 1 kHz
      tick of the step); the episode ends.
    * ``reward_fault`` = -``fault_penalty`` (100) on a step that ends the episode on a fault
      (numerical instability, joint speed, implausible force, pad through the surface).

    ## Starting State
    ``reset(seed=s)`` draws the catalogue entry from ``s`` (the same seed, the same episode);
    the arm starts at rest at the skill's first pose (3 mm above the surface), the tank holds
    ``tank_energy_j`` (1 mJ, the valve threshold). ``options``: ``"skill_index"`` picks an
    entry, ``"tank_energy_j"`` sets the starting tank (J, or ``"expert"``: the expert's
    estimate ``∫ mu |f_d| |xdot_d| dt`` of the skill, a scalar-budget baseline).

    ## Episode End
    Terminated at the end of the skill and its hold (the task is over: nothing is left to
    bootstrap from; at most 6.1 s, within the registered ``max_episode_steps`` of 700), when
    the pad hits the board, or on a fault. Truncated only by a ``TimeLimit`` shorter than the
    skill (``gym.make(..., max_episode_steps=n)``).
    ``info["is_success"]``: the skill ran to its end without either, and the pad was in contact
    with ``|f_n - f_d| <= 0.5 f_d`` on at least 90 % of the scored steps (the skill was
    completed). ``step`` outside an episode raises ``gymnasium.error.ResetNeeded``.

    ## Info
    The five ``reward_*`` terms; ``tank_energy``, ``energy_drawn``, ``energy_injected``,
    ``energy_refused`` (J this step: what the tank's ceiling did not store), ``power`` (W),
    ``valve``, ``contact``, ``normal_force``, ``desired_force`` (N), ``valve_closed_steps``,
    ``scored``, ``tracked`` (this step), ``scored_steps``, ``tracked_steps``,
    ``held_energy_mean`` (J, mean over the episode so far), ``hit_board``, ``dropoff``,
    ``surface``, ``pattern``, ``skill_index``, ``time_s``, ``is_success``, ``fault``,
    ``friction``, ``ft_noise_n``, ``surface_shift_m``, ``surface_tilt_deg`` and
    ``latency_steps`` (this episode's world: :class:`tmskills.tasks.base.Randomisation`; the
    plain task's without).

    ## Arguments
    | keyword | default | meaning |
    |---|---|---|
    | surfaces | ("planar", "inclined", "curved") | surfaces of the non-drop-off skills |
    | friction | 0.4 | Coulomb friction of pad and surface |
    | render_mode | None | None, "rgb_array", "depth_array" (m, float32) or "human" (a viewer window; refused without a display) |
    | dropoff_prob | 0.25 | share of drop-off skills in the catalogue |
    | n_skills | 128 | catalogue size |
    | catalogue_seed | 0 | which catalogue |
    | force_range_n, speed_range_m_s, wipe_range_s | (3, 8), (0.03, 0.08), (2, 4) | skill parameters |
    | hold_s | 1.0 | rest after the plan |
    | max_inject_j | 0.05 | injection at action +1 (J per step) |
    | tank_energy_j | 0.001 | the tank at the start |
    | track_weight, energy_weight, fall_weight, board_penalty, fault_penalty | 100, 10, 100, 100, 100 | reward weights |
    | width, height | 320, 240 | rendered frame size |
    | friction_range | None | (low, high): each episode's friction drawn ``U(low, high)`` (replaces ``friction``; the expert budget uses it) |
    | ft_noise_range_n | None | (low, high) N: each episode's F/T normal-force noise σ drawn ``U(low, high)`` |
    | surface_shift_range_m | None | (low, high) m, within ±0.02: the surface moved along its normal from the scan the skills are planned on |
    | surface_tilt_range_deg | None | (low, high) deg, within ±5: the surface turned about its tilt axis (world x) |
    | latency_range_steps | None | (low, high) whole steps, 0-10: each action acts that many 10 ms steps late (nothing is injected until the first arrives) |

    ## Version History
    * v1: the end of the skill is ``terminated`` (v0: ``truncated``); the action maps to
      ``max(a, 0)^3 x max_inject_j`` (v0: ``((a + 1) / 2)^3 x max_inject_j``, whose zero action
      injected 6.25 mJ a step).
    * v0: initial version.

    The environment pickles with its state (renderers are dropped and rebuilt).
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 100}

    def __init__(
        self,
        surfaces=SURFACES,
        friction: float = 0.4,
        render_mode: str | None = None,
        *,
        dropoff_prob: float = 0.25,
        n_skills: int = 128,
        catalogue_seed: int = 0,
        force_range_n=FORCE_RANGE_N,
        speed_range_m_s=SPEED_RANGE_M_S,
        wipe_range_s=WIPE_RANGE_S,
        hold_s: float = HOLD_S,
        max_inject_j: float = MAX_INJECT_J,
        tank_energy_j: float = TANK_START_J,
        track_weight: float = 100.0,
        energy_weight: float = 10.0,
        fall_weight: float = 100.0,
        board_penalty: float = 100.0,
        fault_penalty: float = 100.0,
        width: int = 320,
        height: int = 240,
        friction_range=None,
        ft_noise_range_n=None,
        surface_shift_range_m=None,
        surface_tilt_range_deg=None,
        latency_range_steps=None,
    ):
        render_mode = render_mode_arg(render_mode)
        if isinstance(surfaces, str) or not surfaces:
            raise UserError(f"surfaces must be a non-empty sequence of names, got {surfaces!r}")
        for name in surfaces:
            if get_surface(name).end_y_m is not None:
                raise UserError(
                    f"surfaces are wiped whole; {name!r} has a drop-off (drop-off episodes come from dropoff_prob)"
                )
        self.surfaces = tuple(surfaces)
        self.friction = real_arg("friction", friction, 0.0, 2.0, low_open=True)
        # Randomisation, drawn per episode after the skill; off by default (nothing drawn).
        self.randomisation = Randomisation(
            friction_range, ft_noise_range_n, surface_shift_range_m, surface_tilt_range_deg, latency_range_steps
        )
        self.physics: dict = {}
        self._delay = ActionDelay()
        self.dropoff_prob = real_arg("dropoff_prob", dropoff_prob, 0.0, 1.0)
        self.n_skills = int_arg("n_skills", n_skills, 1, 100_000)
        self.catalogue_seed = int_arg("catalogue_seed", catalogue_seed, 0, 2**63 - 1)
        self.force_range_n = pair_arg("force_range_n", force_range_n, 0.5, 50.0, "N")
        self.speed_range_m_s = pair_arg("speed_range_m_s", speed_range_m_s, 0.005, 0.1, "m/s")
        self.wipe_range_s = pair_arg("wipe_range_s", wipe_range_s, 1.0, 20.0, "s")
        self.hold_s = real_arg("hold_s", hold_s, 0.0, 10.0, unit="s")
        # The longest skill the catalogue can draw: approach, wipe (the planner may lengthen it
        # by up to a ramp), hold. Beyond the registered TimeLimit it would be cut without a word.
        longest_s = APPROACH_S + self.wipe_range_s[1] + RAMP_S + self.hold_s
        warn_if_cut(
            "tmskills/TankSchedule-v1",
            math.ceil(longest_s / CONTROL_PERIOD_S - 1e-9),
            f"the longest skill of wipe_range_s = {self.wipe_range_s} and hold_s = "
            f"{self.hold_s:g} s ({longest_s:.1f} s)",
        )
        self.max_inject_j = real_arg("max_inject_j", max_inject_j, 0.0, 1.0, low_open=True, unit="J")
        self.tank_energy_j = real_arg("tank_energy_j", tank_energy_j, *TANK_ENERGY_J, unit="J")
        self.weights = {
            name: real_arg(name, value, 0.0, None)
            for name, value in (
                ("track_weight", track_weight),
                ("energy_weight", energy_weight),
                ("fall_weight", fall_weight),
                ("board_penalty", board_penalty),
                ("fault_penalty", fault_penalty),
            )
        }
        self.render_mode = render_mode
        self._render_size = (int_arg("width", width, 1, 8192), int_arg("height", height, 1, 8192))
        self.action_space: spaces.Box = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space: spaces.Box = spaces.Box(OBS_LOW, OBS_HIGH, dtype=np.float32)
        self._sims: dict[str, WipingEnv] = {}
        self._friction_geoms: dict[str, np.ndarray] = {}
        self._catalogue: dict[int, Episode] = {}
        self._guard = EpisodeGuard()
        self.episode: Episode | None = None
        # The episode's state and the task's parameters in the layouts of tmskills.envs.pool
        # (TS_*, TP_*), and the episode's rows (ER_*): the pool's compiled step reads and
        # writes them as this class's Python does.
        self._ts = np.zeros(pool.N_TS)
        self._tp = np.zeros(pool.N_TP)
        self._episode_rows: dict[int, np.ndarray | None] = {}
        self.episode_rows: np.ndarray | None = None
        self.episode_info: dict = {}  # the info values that stay the same through the episode
        self.sim = self._sim(self.surfaces[0])

    def _fill_params(self, episode: Episode) -> None:
        """``_tp`` for ``episode``: its f_d and period, the weights, the map and the bounds
        (read again at every reset, as the Python step reads them at every step)."""
        w = self.weights
        for index, value in (
            (pool.TP_FORCE, episode.skill.force_n),
            (pool.TP_PERIOD, self.sim.control_period_s),
            (pool.TP_CAP, self.max_inject_j),
            (pool.TP_W_TRACK, w["track_weight"]),
            (pool.TP_W_ENERGY, w["energy_weight"]),
            (pool.TP_W_FALL, w["fall_weight"]),
            (pool.TP_W_BOARD, w["board_penalty"]),
            (pool.TP_W_FAULT, w["fault_penalty"]),
            (pool.TP_ENERGY_SCALE, ENERGY_SCALE_J),
            (pool.TP_TOLERANCE, TRACK_TOLERANCE),
            (pool.TP_COMPLETE, COMPLETE_FRACTION),
            (pool.TP_EXPONENT, INJECTION_EXPONENT),
            (pool.TP_LOW, float(self.action_space.low[0])),
            (pool.TP_HIGH, float(self.action_space.high[0])),
        ):
            self._tp[index] = value

    # ----------------------------------------------------------------- catalogue
    def _sim(self, surface: str) -> WipingEnv:
        if surface not in self._sims:
            w, h = self._render_size
            self._sims[surface] = WipingEnv(
                surface, self.friction, self.render_mode, max_episode_s=np.inf, width=w, height=h
            )
            self._friction_geoms[surface] = friction_geoms(self._sims[surface])
        return self._sims[surface]

    def entry(self, index: int) -> Episode:
        """Catalogue entry ``index`` (planned on first use, then cached)."""
        index = int_arg("skill_index", index, 0, self.n_skills - 1)
        if index not in self._catalogue:
            self._catalogue[index] = self._plan(index)
        return self._catalogue[index]

    def _plan(self, index: int) -> Episode:
        rng = np.random.default_rng([self.catalogue_seed, index])
        dropoff = bool(rng.uniform() < self.dropoff_prob)
        force = float(rng.uniform(*self.force_range_n))
        speed = float(rng.uniform(*self.speed_range_m_s))
        seed = int(rng.integers(2**31))
        wipe_s = float(rng.uniform(*self.wipe_range_s))
        if dropoff:
            model = scanned_surface(DROPOFF_PLANNED_ON)
            uc = model.centre_uv[0]
            # As long as the other skills, and at least 5 cm/s, so the edge is well inside it.
            speed = max(speed, min(DROPOFF_MIN_SPEED_M_S, self.speed_range_m_s[1]))
            length = speed * (wipe_s - RAMP_S)
            before = float(rng.uniform(*DROPOFF_BEFORE_EDGE))
            du = float(rng.uniform(-0.05, 0.05))
            edge_v = model.to_uvw(get_surface(DROPOFF_EXECUTED_ON).local_to_world(np.zeros(3)))[1]
            path = line_along_v(uc + du, edge_v + (0.5 - before) * length, length)
            plan = skill_from_path(
                model, path, force, speed, meta={"surface": DROPOFF_PLANNED_ON, "pattern": "line", "seed": seed}
            )
            surface, planned_on = DROPOFF_EXECUTED_ON, DROPOFF_PLANNED_ON
        else:
            surface = self.surfaces[int(rng.integers(len(self.surfaces)))]
            pattern = PATTERNS[int(rng.integers(len(PATTERNS)))]
            fitted: Skill | None = None
            for _ in range(20):  # a long path may not fit its pattern: shorten it
                try:
                    fitted = plan_on_surface(surface, pattern, seed, force, speed, wipe_s)
                    break
                except UserError:
                    wipe_s = max(self.wipe_range_s[0], 0.8 * wipe_s)
                    seed += 1
            if fitted is None:
                raise UserError(f"catalogue entry {index}: no {pattern} path fits on {surface}")
            plan, planned_on = fitted, surface
        skill = with_hold(plan, self.hold_s)
        return Episode(
            index,
            surface,
            planned_on,
            dropoff,
            skill,
            self._scored(skill, surface),
            np.linalg.norm(skill.twist[:, :3], axis=1),
            np.linalg.norm(skill.twist[:, 3:], axis=1),
        )

    @staticmethod
    def _scored(skill: Skill, surface: str) -> np.ndarray:
        """Steps whose tracking counts: past the approach, the pad wholly over the surface."""
        s = get_surface(surface)
        scored = skill.time_s >= skill.contact_start_s - 1e-9
        if s.end_y_m is not None:
            y = s.world_to_local(skill.position_m)[:, 1]
            scored &= y <= s.end_y_m - PAD_RADIUS_M
        scored[0] = False  # row 0 is the start, not a step
        return scored

    _k = _EpisodeField(pool.TS_STEP, int, array="_ts")
    _touched = _EpisodeField(pool.TS_TOUCHED, bool, array="_ts")
    _tracked = _EpisodeField(pool.TS_TRACKED, int, array="_ts")
    _scored_so_far = _EpisodeField(pool.TS_SCORED, int, array="_ts")
    _held_sum = _EpisodeField(pool.TS_HELD, float, array="_ts")
    _hit = _EpisodeField(pool.TS_HIT, bool, array="_ts")
    _n_scored = _EpisodeField(pool.TS_N_SCORED, int, array="_ts")

    def _rows_of(self, ep: Episode) -> np.ndarray | None:
        """The episode's per-step rows for the pool's compiled step (``pool.ER_*``), or None
        where its arrays differ in length (the pool then runs this class's Python)."""
        if ep.index not in self._episode_rows:
            time_s = ep.skill.time_s
            columns = (ep.scored, time_s >= ep.skill.contact_start_s, ep.speed_m_s, ep.turn_rad_s)
            same = len({len(c) for c in columns}) == 1 and len(time_s) >= 2
            self._episode_rows[ep.index] = (
                np.ascontiguousarray(np.stack([np.asarray(c, dtype=np.float64) for c in columns])) if same else None
            )
        return self._episode_rows[ep.index]

    @property
    def skill(self) -> Skill | None:
        """The skill the current episode executes (plan + hold)."""
        return None if self.episode is None else self.episode.skill

    # ----------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = reset_options(options, ("skill_index", "tank_energy_j"))
        seed = check_seed(seed)
        tank = options.get("tank_energy_j", self.tank_energy_j)
        if not (isinstance(tank, str) and tank == "expert"):
            tank = real_arg("options['tank_energy_j']", tank, *TANK_ENERGY_J, unit="J")
        if "skill_index" in options:
            int_arg("skill_index", options["skill_index"], 0, self.n_skills - 1)
        super().reset(seed=seed)
        index = options.get("skill_index", int(self.np_random.integers(self.n_skills)))
        episode = self.entry(index)
        sim = self._sim(episode.surface)
        self.physics = self.randomisation.draw(
            self.np_random, sim, self._friction_geoms[episode.surface], self.friction
        )
        self._delay.reset(self.physics["latency_steps"], idle=np.zeros(1, dtype=np.float32))
        if tank == "expert":
            tank = expert_energy_j(episode.skill, self.physics["friction"])
        obs, info = sim.reset(options={"skill": episode.skill, "tank_energy_j": tank})
        self.sim, self.episode = sim, episode
        self._k = 0
        self._n_scored = max(int(episode.scored.sum()), 1)
        self._tracked = self._scored_so_far = 0
        self._held_sum = 0.0
        self._touched = False
        self._hit = False
        self._fill_params(episode)
        self.episode_rows = self._rows_of(episode)
        task_info = self._info(info, {t: 0.0 for t in REWARD_TERMS}, False, False, None)
        self.episode_info = {key: task_info[key] for key in EPISODE_INFO + tuple(self.physics)}
        self._guard.started()
        return self._obs(obs, info), task_info

    def step(self, action):
        return self._step_end(self.sim.step(self._task_begin(action)))

    # A step in two halves around the simulator's (the pool, tmskills.envs.pool, runs the
    # simulator's steps of many environments at once in between).
    def _task_begin(self, action) -> np.ndarray:
        """Checks and the injection: the simulator's action for this step."""
        self._guard.check()
        a = self._delay(check_action(action, self.action_space))
        full = np.zeros(ACTION_SIZE)
        full[ACTION_INJECT] = self.injection_j(a[0])
        return full

    def _step_begin(self, action):
        """:meth:`_task_begin`, and the simulator's half before its physics
        (:meth:`WipingEnv._step_begin`'s reference and injection)."""
        return self.sim._step_begin(self._task_begin(action))

    def _step_end(self, sim_step):
        """The task's step from the simulator's (``WipingEnv.step``'s five results)."""
        sim_obs, _, terminated, truncated, info = sim_step
        self._k += 1
        ep, k = self.episode, self._k
        assert ep is not None  # reset made it
        fault = info["fault"]
        # Energy the controller spent with the pad off the surface after it had touched it:
        # what feeds a fall after contact loss (the approach, before the first touch, is free).
        falling = self._touched and not info["contact"]
        self._touched = self._touched or info["contact"]
        stats = self.sim.last_stats
        assert stats is not None  # the step just ran
        hit = stats.board_steps > 0
        self._hit = self._hit or hit
        scored = bool(ep.scored[k]) if k < len(ep.scored) else False
        f_d, f_n = ep.skill.force_n, info["normal_force"]
        score = float(info["contact"]) * max(0.0, 1.0 - abs(f_n - f_d) / f_d)
        tracked = scored and info["contact"] and abs(f_n - f_d) <= TRACK_TOLERANCE * f_d
        self._tracked += tracked
        self._scored_so_far += scored
        tank = info["tank_energy"]
        self._held_sum += tank
        w = self.weights
        terms = {
            "reward_track": w["track_weight"] * score / self._n_scored if scored else 0.0,
            "reward_energy": -w["energy_weight"] * tank * self.sim.control_period_s,
            "reward_fall": -w["fall_weight"] * max(info["energy_drawn"], 0.0) if falling else 0.0,
            "reward_board": -w["board_penalty"] if hit else 0.0,
            "reward_fault": -w["fault_penalty"] if fault is not None else 0.0,
        }
        # The simulator truncates at the end of the skill (its own time limit is off): for the
        # task that is the end of the task, not a cut.
        completed = bool(truncated and not terminated and not hit)
        terminated = bool(terminated or hit or completed)
        if terminated:
            self._guard.ended()
        success = completed and self._tracked >= COMPLETE_FRACTION * self._n_scored
        obs = self._obs(sim_obs, info)
        if self.render_mode == "human":
            self.render()
        return obs, reward_total(terms), terminated, False, self._info(info, terms, scored, tracked, success)

    def injection_j(self, a: float) -> float:
        """The energy action ``a`` injects: ``max_inject_j * max(a, 0) ** 3`` (J)."""
        return self.max_inject_j * min(max(float(a), 0.0), 1.0) ** INJECTION_EXPONENT

    def action_for(self, inject_j: float) -> float:
        """The action that injects ``inject_j`` (clipped to [0, max_inject_j]): the inverse map
        (0 for nothing, the Box's centre)."""
        x = float(np.clip(inject_j / self.max_inject_j, 0.0, 1.0))
        return x ** (1.0 / INJECTION_EXPONENT)

    # ----------------------------------------------------------------- observation, info
    def _obs(self, sim_obs: np.ndarray, info: dict) -> np.ndarray:
        ep, k = self.episode, self._k
        assert ep is not None  # reset made it
        n = len(ep.skill)
        f_d = ep.skill.force_n
        # Python floats, not numpy scalars: a step's observation costs microseconds, not tens.
        s = sim_obs.tolist()
        w, x, y, z = s[SIM_OBS["desired_quat"]]
        axis = (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))  # the tool's z
        pos, desired, twist = s[SIM_OBS["tcp_pos"]], s[SIM_OBS["desired_pos"]], s[SIM_OBS["tcp_twist"]]
        depth = (pos[0] - desired[0]) * axis[0] + (pos[1] - desired[1]) * axis[1] + (pos[2] - desired[2]) * axis[2]
        descent = twist[0] * axis[0] + twist[1] * axis[1] + twist[2] * axis[2]
        cap, f_n, now = self.max_inject_j, info["normal_force"], min(k, n - 1)
        o = [
            math.log1p(max(info["tank_energy"], 0.0) / ENERGY_SCALE_J),
            info["energy_drawn"] / cap,
            info["energy_injected"] / cap,
            f_n / 10.0,
            f_d / 10.0,
            min(max((f_n - f_d) / f_d, -3.0), 3.0),
            float(info["contact"]),
            float(info["valve"]),
            float(self._touched),
            float(ep.skill.time_s[now] >= ep.skill.contact_start_s),
            float(ep.speed_m_s[now]) / 0.1,
            float(ep.speed_m_s[min(k + 10, n - 1)]) / 0.1,
            float(ep.turn_rad_s[now]),
            descent / 0.1,
            depth / 0.01,
            k / (n - 1),
        ]
        obs = np.array([0.0 if v != v else v for v in o], dtype=np.float32)  # NaN -> 0
        return np.minimum(np.maximum(obs, OBS_LOW), OBS_HIGH)

    def _info(self, info: dict, terms: dict, scored: bool, tracked: bool, success: bool | None) -> dict:
        ep = self.episode
        assert ep is not None  # reset made it
        return {
            **terms,
            "tank_energy": info["tank_energy"],
            "energy_drawn": info["energy_drawn"],
            "energy_injected": info["energy_injected"],
            "energy_refused": info["energy_refused"],
            "power": info["power"],
            "valve": info["valve"],
            "contact": info["contact"],
            "normal_force": info["normal_force"],
            "desired_force": ep.skill.force_n,
            "valve_closed_steps": info["valve_closed_steps"],
            "scored": bool(scored),
            "tracked": bool(tracked),
            "scored_steps": self._n_scored,
            "tracked_steps": self._tracked,
            "held_energy_mean": self._held_sum / max(self._k, 1),
            "hit_board": self._hit,
            "dropoff": ep.dropoff,
            "surface": ep.surface,
            "pattern": ep.skill.meta.get("pattern"),
            "skill_index": ep.index,
            "time_s": info["time_s"],
            "is_success": bool(success),
            "fault": info["fault"],
            **self.physics,
        }

    def render(self):
        return self.sim.render_frame()

    def close(self):
        for sim in self._sims.values():
            sim.close()


def with_hold(skill: Skill, hold_s: float) -> Skill:
    """``skill`` followed by ``hold_s`` at rest on its last pose (the controller keeps pressing)."""
    n = int(round(hold_s / skill.dt_s))
    if n == 0:
        return skill
    t = np.round(skill.time_s[-1] + skill.dt_s * np.arange(1, n + 1), 9)
    return Skill(
        time_s=np.concatenate([skill.time_s, t]),
        position_m=np.vstack([skill.position_m, np.repeat(skill.position_m[-1:], n, 0)]),
        quat=np.vstack([skill.quat, np.repeat(skill.quat[-1:], n, 0)]),
        twist=np.vstack([skill.twist, np.zeros((n, 6))]),
        force_n=skill.force_n,
        contact_start_s=skill.contact_start_s,
        meta={**skill.meta, "hold_s": float(hold_s)},
    )
