"""Benchmark: how much the 1 kHz control loop costs next to the physics it drives.

Measures, on the same compiled cell and the same in-contact state:
  raw_steps_per_s   -- bare ``mujoco.mj_step`` (constant torques)
  loop_steps_per_s  -- the compiled UFIC + tank + physics loop alone
  env_steps_per_s   -- physics steps per second through ``WipingEnv.step`` (everything)
  ratio             -- env / raw (1.0 = the controller is free)
  rollout_ratio     -- the ceiling beside it: ``mujoco.rollout`` of the same model and state on
                       one thread over raw (no Python per step at all), in the same minutes
  realtime_factor   -- simulated seconds per wall second through the environment (target >= 50)

    python scripts/bench_env.py [--surface planar|inclined|curved|all] [--seconds 5] [--repeats 5] [--json]

With ``--vector`` it measures instead what vectorised training gets, for every registered id
(``--ids`` to choose): environment steps per second of one env in a plain loop, of two envs in
the pool (``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``,
tmskills.envs.pool, and its Stable-Baselines3 adapter, if installed), in two threads
(``backend="threads"``, tmskills.envs.vector), and in two worker processes
(``vectorization_mode="async"``; SB3's ``SubprocVecEnv``), and of eight envs in the pool and
in threads, one per core (Gymnasium and SB3, ``8``; and SB3's with a thread per env, ``8 in
8``), with random actions and auto-reset; ``x`` is that rate over one env's, ``/ceil`` that
over the physical ceiling measured in the same windows (``roll 2`` and ``roll 8``:
``mujoco.rollout`` of the same model, 2 states on 2 threads and 8 on 2, over 1 on 1);
``serial`` the GIL-held share of the 8-env pool's steps and ``16 cores`` the Amdahl projection
it gives; ``cores`` the compiled loop alone in two threads over one, measured in the
same minutes (2.0 on two free cores); ``nogil`` the
share of one env's step spent in compiled code that runs without the GIL (the 1 kHz loop, the
fault checks, the IK, the dirt grid), and ``bound``
what two threads can give at most with the rest serialised. Before and after the table,
``cores free``: two processes of a pure-Python loop over one (2.0 when two cores were free; a
lower figure says the machine was shared); and what a vector step of two
do-nothing environments costs, in one thread and in threads (the hand-offs' price).

    python scripts/bench_env.py --vector [--ids tmskills/WipeDirt-v1 ...] [--seconds 4] [--json]

``--single`` prints only the first of those figures, one env's steps/s per id; it needs
nothing but the registered ids, so it also measures an older checkout put first on
``PYTHONPATH`` (a before/after on one machine, alternating the two).

    python scripts/bench_env.py --single [--ids ...] [--seconds 4] [--json]

``--anatomy`` times the parts of a vector step of two envs in two threads (the SB3 adapter):
when each env's step, Python, compiled loop and Python again begin and end (median us).

    python scripts/bench_env.py --anatomy [--ids tmskills/Wiping-v0 ...] [--json]

``--serial`` measures only the serial (GIL-held) share of eight envs (``--envs``) in the pool
(Gymnasium's vector env, ``--threads`` lanes, default one per core), per id: the calling thread's CPU time
outside its lane over all CPU time of the steps, the Python and the compiled step per env step
(us, on the threads' own clocks) and the Amdahl projection for 16 cores; it is a ratio of CPU
times in one run, so a loaded machine moves it less than wall figures. ``--profile`` adds where
the serial time goes: ``cProfile`` of the calling thread over the same steps (on one lane, so
the profile holds every env's Python), the functions with the most time of their own, each as a
share of the profiled Python (the profiler's own cost inflates every figure alike).

    python scripts/bench_env.py --serial [--profile] [--ids ...] [--steps 400] [--envs 8] [--threads k] [--json]

With ``--per-sim-second`` it compares the task ``WipeDirt-v1`` (random actions) with the
simulator ``Wiping-v0`` (sliding on the planar box) in wall seconds per simulated second
(target: the task within 1.3x: its dirt bookkeeping costs less than the physics).

    python scripts/bench_env.py --per-sim-second [--seconds 5] [--repeats 5] [--json]
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import time

# Workers (and this process) step environments only: one thread each, no oversubscription.
for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import mujoco
import numpy as np

from tmskills.envs.wiping import WipingEnv


def best_rate(run, steps: int, repeats: int, setup=lambda: None) -> float:
    """Steps per second of the fastest of ``repeats`` runs (the least disturbed by other load)."""
    best = float("inf")
    for _ in range(repeats):
        setup()
        t0 = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - t0)
    return steps / best


def bench_surface(surface: str, seconds: float, repeats: int = 5) -> dict:
    env = WipingEnv(surface=surface, friction=0.4)
    env.reset(seed=0)
    slide = np.array([0, 0.0003, 0, 0, 0, 0, 0, 0.0])
    for _ in range(100):  # settle into sliding contact (and compile the loop)
        env.step(slide)
    n_env = max(int(seconds / env.control_period_s), 10)
    physics_steps = n_env * env.substeps

    start = copy.copy(env.data)  # the same in-contact state for every measurement

    def raw_steps():
        data = copy.copy(start)
        for _ in range(physics_steps):
            mujoco.mj_step(env.model, data)

    ctl = env.controller
    ref = env._reference_slice(np.zeros(8))
    force = np.full(env.substeps, ref[3])

    def loop_steps():
        data = copy.copy(start)
        for _ in range(n_env):
            ctl.run(data, ref[0], ref[1], ref[2], force)

    def env_steps():
        for _ in range(n_env):
            env.step(slide)

    ceiling = Rollout(env.model, start)
    own = OwnStates(env, slide, n_env)
    raw = best_rate(raw_steps, physics_steps, repeats)
    loop = best_rate(loop_steps, physics_steps, repeats)
    full = best_rate(env_steps, physics_steps, repeats, setup=lambda: env.reset(seed=0))
    rollout = max(ceiling.rate(1, 1, physics_steps) for _ in range(repeats))
    own_raw = max(own.raw_rate() for _ in range(repeats))
    own_rollout = max(own.rollout_rate() for _ in range(repeats))
    dt = float(env.model.opt.timestep)
    return {
        "surface": surface,
        "raw_steps_per_s": raw,
        "loop_steps_per_s": loop,
        "env_steps_per_s": full,
        "ratio": full / raw,
        "realtime_factor": full * dt,
        "rollout_steps_per_s": rollout,
        "rollout_ratio": rollout / raw,
        "own_raw_steps_per_s": own_raw,
        "own_ratio": full / own_raw,
        "own_rollout_ratio": own_rollout / own_raw,
    }


class OwnStates:
    """Raw ``mj_step`` on the states the env itself visits: ``raw_steps`` above steps one held
    state, whose contact costs less physics per tick than a sliding pad's (planar: ~0.75 of it,
    measured), so env/raw there understates how close the env is to its own physics. Here every
    control period of the measured episode starts again from the env's state at that period
    (full physics state, the solver's warm start and the torques), and ``mj_step`` runs its 10
    ticks; the setting of each state is not timed. ``rollout_rate`` is ``mujoco.rollout`` of
    the same periods, one thread."""

    def __init__(self, env: WipingEnv, action: np.ndarray, n_env: int):
        from mujoco import rollout

        self.model, self._rollout, self.ticks = env.model, rollout, env.substeps
        spec = self.spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        size = mujoco.mj_stateSize(env.model, spec)
        self.states, self.ctrls = np.zeros((n_env, size)), np.zeros((n_env, env.model.nu))
        self.warmstarts = np.zeros((n_env, env.model.nv))
        env.reset(seed=0)
        for k in range(n_env):
            mujoco.mj_getState(env.model, env.data, self.states[k], spec)
            self.ctrls[k], self.warmstarts[k] = env.data.ctrl, env.data.qacc_warmstart
            env.step(action)
        self.data = mujoco.MjData(env.model)

    def raw_rate(self) -> float:
        model, data, total = self.model, self.data, 0.0
        for state, ctrl, warmstart in zip(self.states, self.ctrls, self.warmstarts):
            mujoco.mj_setState(model, data, state, self.spec)
            data.ctrl[:], data.qacc_warmstart[:] = ctrl, warmstart
            t0 = time.perf_counter()
            for _ in range(self.ticks):
                mujoco.mj_step(model, data)
            total += time.perf_counter() - t0
        return len(self.states) * self.ticks / total

    def rollout_rate(self) -> float:
        control = np.repeat(self.ctrls[:, None, :], self.ticks, axis=1)
        t0 = time.perf_counter()
        self._rollout.rollout(self.model, [self.data], self.states, control, initial_warmstart=self.warmstarts)
        return len(self.states) * self.ticks / (time.perf_counter() - t0)


class Rollout:
    """The physical ceiling of stepping a model on this machine: ``mujoco.rollout`` of the same
    model from the same state (its C++ threads, no Python per step), k states on t threads."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData):
        from mujoco import rollout

        self.model, self._rollout = model, rollout
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.state = np.zeros(mujoco.mj_stateSize(model, spec))
        mujoco.mj_getState(model, data, self.state, spec)
        self.ctrl = data.ctrl.copy()
        self._datas = [mujoco.MjData(model) for _ in range(8)]

    def rate(self, states: int, threads: int, steps: int) -> float:
        """Physics steps per second of ``states`` rollouts of ``steps // states`` steps each."""
        nstep = max(steps // states, 10)
        initial = np.repeat(self.state[None], states, axis=0)
        control = np.broadcast_to(self.ctrl, (states, nstep, len(self.ctrl))).copy()
        t0 = time.perf_counter()
        self._rollout.rollout(self.model, self._datas[:threads], initial, control)
        return states * nstep / (time.perf_counter() - t0)


VECTOR_IDS = ("tmskills/Wiping-v0", "tmskills/WipeDirt-v1", "tmskills/TankSchedule-v1")
# The tank task plans a catalogue entry the first time it is drawn: a small catalogue,
# planned during the warm-up, measures stepping rather than planning.
VECTOR_KWARGS = {"tmskills/TankSchedule-v1": {"n_skills": 8}}


def _make(env_id: str):
    import gymnasium as gym

    import tmskills  # noqa: F401  (registers the ids in a fresh worker)

    return gym.make(env_id, **VECTOR_KWARGS.get(env_id, {}))


class _Factory:
    """A picklable env factory (the workers rebuild the env from it)."""

    def __init__(self, env_id: str):
        self.env_id = env_id

    def __call__(self):
        return _make(self.env_id)


def _rate(step, n_calls: int, per_call: int, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n_calls):
            step()
        best = min(best, time.perf_counter() - t0)
    return n_calls * per_call / best


def _actions(env_id: str, space, rng, n: int) -> np.ndarray:
    """Random actions for the tasks; the zero action (hold on the centre) for the simulator,
    whose random physical increments would walk the pad off the surface into resets."""
    if env_id == "tmskills/Wiping-v0":
        return np.zeros((n,) + space.shape, dtype=space.dtype)
    return rng.uniform(-1, 1, (n,) + space.shape).astype(space.dtype)


def _busy(n: int) -> float:
    t0 = time.perf_counter()
    s = 0
    for i in range(n):
        s += i * i
    return time.perf_counter() - t0


def free_cores(n: int = 3_000_000) -> float:
    """Two processes of a pure-Python loop over one: how many cores this machine gave now."""
    import multiprocessing as mp

    one = _busy(n)
    with mp.get_context("spawn").Pool(2) as pool:
        pool.map(_busy, [1000, 1000])
        t0 = time.perf_counter()
        pool.map(_busy, [n, n])
        two = time.perf_counter() - t0
    return 2 * one / two


class _LoopPair:
    """The ceiling of every thread scaling: the compiled 1 kHz loop alone (no Python between
    its calls) on one env, and on two envs in two threads at once. On a machine whose cores
    are free, two threads run it at 2.0x; a shared machine's cores slow each other down."""

    TICKS = 100

    def __init__(self):
        self.envs = [WipingEnv("planar", 0.4) for _ in range(2)]
        self.refs = []
        for env in self.envs:
            env.reset(seed=0)
            pos, quat, _, f_d = env._reference_slice(np.zeros(env.action_space.shape))
            n = self.TICKS
            self.refs.append((np.repeat(pos[-1:], n, 0), np.repeat(quat[-1:], n, 0), np.zeros((n, 6)), np.full(n, f_d)))

    def _loop(self, i: int, calls: int) -> None:
        env, ref = self.envs[i], self.refs[i]
        for _ in range(calls):
            env.controller.run(env.data, *ref)

    def one(self, calls: int) -> float:
        t0 = time.perf_counter()
        self._loop(0, calls)
        return calls / (time.perf_counter() - t0)

    def two(self, calls: int) -> float:
        import threading

        other = threading.Thread(target=self._loop, args=(1, calls))
        t0 = time.perf_counter()
        other.start()
        self._loop(0, calls)
        other.join()
        return 2 * calls / (time.perf_counter() - t0)


def _nogil_entries():
    """The compiled functions a step calls from Python that run without the GIL."""
    from tmskills.cell import ik
    from tmskills.control import ufic
    from tmskills.envs import faults, periods, pool
    from tmskills.tasks import dirt_grid

    return [
        (ufic, "run_substeps"),
        (periods, "run_periods"),
        (faults, "fault_code"),
        (ik, "_damped_least_squares"),
        (dirt_grid, "clean_under"),
        (dirt_grid, "summarise"),
        (dirt_grid, "to_local"),
        (pool, "run_lane"),
    ]


def nogil_share(step, n: int) -> float:
    """The share of ``n`` calls of ``step``'s wall time spent inside compiled functions that
    run without the GIL (the 1 kHz loop, the fault checks, the IK, the dirt grid; the rest,
    Python, holds it)."""
    entries = _nogil_entries()
    originals = [getattr(module, name) for module, name in entries]
    inside = [0.0]

    def timed(inner):
        def call(*args):
            t0 = time.perf_counter()
            result = inner(*args)
            inside[0] += time.perf_counter() - t0
            return result

        return call

    for (module, name), inner in zip(entries, originals):
        setattr(module, name, timed(inner))
    try:
        t0 = time.perf_counter()
        for _ in range(n):
            step()
        return inside[0] / (time.perf_counter() - t0)
    finally:
        for (module, name), inner in zip(entries, originals):
            setattr(module, name, inner)


def _one_env(env_id: str, seconds: float):
    """One env of ``env_id`` stepping random actions with auto-reset, warmed up (every tank
    skill planned and its start pose solved once): (env, actions, step function, steps that
    take about ``seconds``)."""
    env = _make(env_id)
    env.reset(seed=0)
    if hasattr(env.unwrapped, "entry"):  # plan every skill and solve its start pose's IK once
        for i in range(env.unwrapped.n_skills):
            env.reset(options={"skill_index": i})
    pool = _actions(env_id, env.action_space, np.random.default_rng(0), 256)
    counter = [0]

    def one():
        counter[0] += 1
        _, _, terminated, truncated, _ = env.step(pool[counter[0] % len(pool)])
        if terminated or truncated:
            env.reset()

    t0 = time.perf_counter()
    for _ in range(50):
        one()
    per_step = (time.perf_counter() - t0) / 50
    return env, pool, one, max(int(seconds / per_step), 20)


def bench_single(ids, seconds: float, repeats: int) -> dict:
    """One env's steps/s per id, as ``bench_vector``'s first column, and nothing else: it runs
    on any tmskills with these ids (an older checkout on PYTHONPATH, for a before/after)."""
    rates = {}
    for env_id in ids:
        env, _, one, n = _one_env(env_id, seconds)
        rates[env_id] = _rate(one, n, 1, repeats)
        env.close()
    return rates


def bench_vector(env_id: str, seconds: float, repeats: int = 3) -> dict:
    """Env steps/s of one env, and of two envs: in two threads (tmskills.envs.vector, Gymnasium
    and SB3) and in two worker processes (Gymnasium async, SB3 SubprocVecEnv); and of eight
    envs in threads, one thread per core (``*8``: more envs than cores, so that one env's
    Python runs while another's compiled loop does), and for comparison one thread per env
    (``sb3_thread8x8``).

    The shared machine's free cores come and go within seconds, so every configuration is
    measured in ``4 * repeats`` short windows taken in turn (one env, then each vector env, then
    again), and the fastest window of each counts: every figure then comes from the moments
    the machine was least disturbed, in the same minutes for all.
    """
    import gymnasium as gym

    from tmskills.envs.vector import thread_vec_env

    env, pool, one, n = _one_env(env_id, seconds)
    share = nogil_share(one, n)
    # Amdahl: the share of a step spent outside the nogil loop runs one thread at a time.
    row = {"id": env_id, "nogil_share": share, "two_thread_bound": 1.0 / ((1.0 - share) + share / 2)}
    plan = hasattr(env.unwrapped, "entry")
    counter = [0]

    def stepper(venv, k):
        groups = pool[: len(pool) // k * k].reshape((-1, k) + pool.shape[1:])

        def step():
            counter[0] += 1
            venv.step(groups[counter[0] % len(groups)])

        return step

    def ready(venv, gymnasium_api: bool, k: int):
        for i in range(env.unwrapped.n_skills if plan else 0):  # plan, and solve each start's IK
            if gymnasium_api:
                venv.reset(options={"skill_index": i})
            else:
                venv.set_options({"skill_index": i})
                venv.reset()
                venv.set_options(None)
        if gymnasium_api:
            venv.reset(seed=list(range(k)))
        else:
            venv.seed(0)
            venv.reset()
        step = stepper(venv, k)
        for _ in range(50):
            step()
        return venv, step, k

    from tmskills.envs.pool import pool_vec_env

    def make_vec(k, backend):
        return gym.make_vec(env_id, num_envs=k, vectorization_mode="vector_entry_point", backend=backend, **kwargs)

    kwargs = VECTOR_KWARGS.get(env_id, {})
    runs = {
        "single": (env, one, 1),
        "gym_pool": ready(make_vec(2, "pool"), True, 2),
        "gym_thread": ready(make_vec(2, "threads"), True, 2),
        "gym_async": ready(gym.vector.AsyncVectorEnv([_Factory(env_id)] * 2), True, 2),
        "gym_pool8": ready(make_vec(8, "pool"), True, 8),
        "gym_thread8": ready(make_vec(8, "threads"), True, 8),
    }
    try:
        from stable_baselines3.common.vec_env import SubprocVecEnv
    except ImportError:
        for key in ("sb3_pool", "sb3_thread", "sb3_subproc", "sb3_pool8", "sb3_thread8", "sb3_thread8x8"):
            row[f"{key}_steps_per_s"] = None
    else:
        runs.update(
            sb3_pool=ready(pool_vec_env([_Factory(env_id)] * 2), False, 2),
            sb3_thread=ready(thread_vec_env([_Factory(env_id)] * 2), False, 2),
            sb3_subproc=ready(SubprocVecEnv([_Factory(env_id)] * 2), False, 2),
            sb3_pool8=ready(pool_vec_env([_Factory(env_id)] * 8), False, 8),
            sb3_thread8=ready(thread_vec_env([_Factory(env_id)] * 8), False, 8),
            sb3_thread8x8=ready(thread_vec_env([_Factory(env_id)] * 8, threads=8), False, 8),
        )
    pooled = runs["gym_pool8"][0].core
    pooled.cpu_clocks = True  # the threads' CPU clocks, read only where measured
    for key in pooled.timing:  # the serial share: from the timed windows only
        pooled.timing[key] = 0
    # The physical ceiling, in the same windows: mujoco.rollout of this id's model from the
    # state its env is in, 1 state on 1 thread, 2 on 2, 8 on 2.
    sim = env.unwrapped if isinstance(env.unwrapped, WipingEnv) else env.unwrapped.sim
    ceiling, roll_steps = Rollout(sim.model, sim.data), 4000
    windows = 4 * repeats
    best = dict.fromkeys(runs, 0.0)
    roll_best = {"1": 0.0, "2": 0.0, "8": 0.0}
    loops, loop_best = _LoopPair(), [0.0, 0.0]
    loop_calls = max(int(seconds / windows / (_LoopPair.TICKS * 2e-5)), 5)  # ~20 us a tick
    for _ in range(windows):
        for key, (_, step, k) in runs.items():
            best[key] = max(best[key], _rate(step, max(n // windows // k, 10), k, 1))
        loop_best = [max(loop_best[0], loops.one(loop_calls)), max(loop_best[1], loops.two(loop_calls))]
        for key, (states, threads) in (("1", (1, 1)), ("2", (2, 2)), ("8", (8, 2))):
            roll_best[key] = max(roll_best[key], ceiling.rate(states, threads, roll_steps))
    for venv, _, _ in runs.values():
        venv.close()
    row["loop_cores"] = loop_best[1] / loop_best[0]
    row["rollout_2_threads"] = roll_best["2"] / roll_best["1"]
    row["rollout_8_on_2"] = roll_best["8"] / roll_best["1"]
    t = pooled.timing
    serial = t["serial_cpu_s"] / max(t["serial_cpu_s"] + t["physics_cpu_s"], 1e-12)
    row["pool_serial_share"] = serial
    row["amdahl_16"] = 1.0 / (serial + (1.0 - serial) / 16)
    row["single_steps_per_s"] = single = best.pop("single")
    for key, rate in best.items():
        row[f"{key}_steps_per_s"] = rate
    for key in VECTOR_COLUMNS:
        rate = row[f"{key}_steps_per_s"]
        row[f"{key}_scaling"] = rate / single if rate else None
        ceiling_x = row["rollout_8_on_2" if key.endswith(("8", "8x8")) else "rollout_2_threads"]
        row[f"{key}_of_ceiling"] = rate / single / ceiling_x if rate else None
    return row


# bench_vector's columns: key, title.
VECTOR_COLUMNS = {
    "gym_pool": "2 in pool/s",
    "gym_thread": "2 threads/s",
    "gym_async": "2 async/s",
    "sb3_pool": "SB3 pool/s",
    "sb3_thread": "SB3 threads/s",
    "sb3_subproc": "SB3 subproc/s",
    "gym_pool8": "8 in pool/s",
    "gym_thread8": "8 in threads/s",
    "sb3_pool8": "SB3 8 pool/s",
    "sb3_thread8": "SB3 8 thr./s",
    "sb3_thread8x8": "SB3 8 in 8/s",
}


def bench_per_sim_second(seconds: float, repeats: int) -> dict:
    """Wall s per simulated s of WipeDirt-v1 (random actions) and of Wiping-v0 (sliding)."""
    from tmskills.tasks import WipeDirtEnv

    task = WipeDirtEnv()
    actions = np.random.default_rng(0).uniform(-1, 1, (4096, 3)).astype(np.float32)
    n_task = min(max(int(seconds / task.policy_period_s), 10), len(actions))

    def task_steps():
        for a in actions[:n_task]:
            _, _, terminated, truncated, _ = task.step(a)
            if terminated or truncated:
                task.reset()

    sim = WipingEnv("planar", 0.4)
    slide = np.array([0, 0.0003, 0, 0, 0, 0, 0, 0.0])
    n_sim = max(int(seconds / sim.control_period_s), 10)

    def sim_steps():
        for _ in range(n_sim):
            _, _, terminated, truncated, _ = sim.step(slide)
            if terminated or truncated:
                sim.reset(seed=0)

    # Resets (the simulator's plans its default skill) are set-up, outside the timing.
    task_cost = 1.0 / best_rate(task_steps, n_task, repeats, setup=lambda: task.reset(seed=0)) / task.policy_period_s
    sim_cost = 1.0 / best_rate(sim_steps, n_sim, repeats, setup=lambda: sim.reset(seed=0)) / sim.control_period_s
    return {"wipe_dirt_wall_s_per_sim_s": task_cost, "wiping_wall_s_per_sim_s": sim_cost, "ratio": task_cost / sim_cost}


def _do_nothing_env():
    """An environment whose step costs nothing: what is left is the vector env's own cost."""
    import gymnasium as gym

    class DoNothing(gym.Env):
        observation_space = gym.spaces.Box(-1.0, 1.0, (42,), np.float64)
        action_space = gym.spaces.Box(-1.0, 1.0, (8,), np.float64)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return np.zeros(42), {"power": 0.0}

        def step(self, action):
            return np.zeros(42), 0.0, False, False, {"power": 0.0}

    return DoNothing()


def handoff_us(steps: int = 3000, repeats: int = 5) -> dict:
    """µs per vector step of two do-nothing envs: in one thread (Gymnasium's SyncVectorEnv,
    SB3's DummyVecEnv) and in threads (tmskills.envs.vector): the price of the hand-offs."""
    from gymnasium.vector import SyncVectorEnv

    from tmskills.envs.vector import ThreadVectorEnv, thread_vec_env

    venvs = {
        "gym_sync": (SyncVectorEnv([_do_nothing_env] * 2), True),
        "gym_thread": (ThreadVectorEnv([_do_nothing_env] * 2), True),
    }
    try:
        from stable_baselines3.common.vec_env import DummyVecEnv

        venvs.update(
            sb3_dummy=(DummyVecEnv([_do_nothing_env] * 2), False),
            sb3_thread=(thread_vec_env([_do_nothing_env] * 2), False),
        )
    except ImportError:
        pass
    actions, out = np.zeros((2, 8)), {}
    for key, (venv, gymnasium_api) in venvs.items():
        venv.reset(seed=0) if gymnasium_api else venv.reset()
        out[key] = 1e6 / _rate(lambda venv=venv: venv.step(actions), steps, 1, repeats)
        venv.close()
    return out


def vector_step_anatomy(env_id: str = "tmskills/Wiping-v0", steps: int = 2000) -> dict:
    """Where a vector step of two envs in two threads (the SB3 adapter) goes, median us from
    the step's start: when each env's step begins, its compiled loop begins and ends, and its
    step ends; and when the vector step returns. Python before and after each loop holds the
    GIL, so only the loops overlap."""
    import threading

    from tmskills.control import ufic
    from tmskills.envs.vector import thread_vec_env

    venv = thread_vec_env([_Factory(env_id)] * 2)
    venv.seed(0)
    venv.reset()
    marks: list = []
    clock, inner = time.perf_counter_ns, ufic.run_substeps

    def loop(*args):
        t0 = clock()
        inner(*args)
        marks.append(("loop", threading.get_ident(), t0, clock()))

    def timed_step(step):
        def call(action):
            t0 = clock()
            result = step(action)
            marks.append(("step", threading.get_ident(), t0, clock()))
            return result

        return call

    for env in venv.envs:
        env.step = timed_step(env.step)
    actions = _actions(env_id, venv.action_space, np.random.default_rng(0), 2)
    ufic.run_substeps = loop
    try:
        for _ in range(200):
            venv.step(actions)
        marks.clear()
        spans = []
        for _ in range(steps):
            t0 = clock()
            venv.step(actions)
            spans.append((t0, clock()))
    finally:
        ufic.run_substeps = inner
        venv.close()
    main, rows = threading.get_ident(), []
    for start, end in spans:
        inside = [m for m in marks if start <= m[2] <= end]
        by = {(kind, ident == main): (t0 - start, t1 - start) for kind, ident, t0, t1 in inside}
        if len(inside) == 4 and len(by) == 4:
            rows.append([*by["step", True], *by["loop", True], *by["step", False], *by["loop", False], end - start])
    med = np.median(np.array(rows), axis=0) / 1000
    keys = ("step_start", "step_end", "loop_start", "loop_end")
    return {
        "id": env_id,
        "steps": len(rows),
        "vector_step": med[8],
        "env_0": dict(zip(keys, med[0:4])),
        "env_1": dict(zip(keys, med[4:8])),
    }


def bench_serial(env_id: str, steps: int, threads: int | None, profile: bool, n: int = 8, top: int = 14) -> dict:
    """The serial share of ``steps`` vector steps of ``n`` envs in the pool (module docstring)."""
    import cProfile
    import pstats

    import gymnasium as gym

    venv = gym.make_vec(
        env_id, num_envs=n, vectorization_mode="vector_entry_point", threads=threads, **VECTOR_KWARGS.get(env_id, {})
    )
    plan = hasattr(venv.envs[0].unwrapped, "entry")
    for i in range(venv.envs[0].unwrapped.n_skills if plan else 0):  # plan, and solve each start's IK
        venv.reset(options={"skill_index": i})
    venv.reset(seed=list(range(n)))
    rng = np.random.default_rng(0)
    batches = [_actions(env_id, venv.single_action_space, rng, n) for _ in range(steps)]
    for a in batches[:50]:
        venv.step(a)
    core = venv.core
    core.cpu_clocks = True  # the threads' CPU clocks (their reading counts as serial time)
    for key in core.timing:
        core.timing[key] = 0
    for a in batches:
        venv.step(a)
    t = core.timing
    serial = t["serial_cpu_s"] / max(t["serial_cpu_s"] + t["physics_cpu_s"], 1e-12)
    row = {
        "id": env_id,
        "envs": n,
        "lanes": core._workers.n_lanes,
        "steps": steps,
        "serial_share": serial,
        "serial_us_per_env_step": 1e6 * t["serial_cpu_s"] / (n * steps),
        "compiled_us_per_env_step": 1e6 * t["physics_cpu_s"] / (n * steps),
        "amdahl_16": 1.0 / (serial + (1.0 - serial) / 16),
    }
    venv.close()
    if profile:
        # One lane: every env's compiled step then runs in the profiled thread, and is left out.
        venv = gym.make_vec(
            env_id, num_envs=n, vectorization_mode="vector_entry_point", threads=1, **VECTOR_KWARGS.get(env_id, {})
        )
        for i in range(venv.envs[0].unwrapped.n_skills if plan else 0):
            venv.reset(options={"skill_index": i})
        venv.reset(seed=list(range(n)))
        for a in batches[:50]:
            venv.step(a)
        profiler = cProfile.Profile()
        profiler.enable()
        for a in batches:
            venv.step(a)
        profiler.disable()
        venv.close()
        stats = pstats.Stats(profiler).stats
        # The compiled steps' time is left out of every caller's cumulative time too.
        lanes = [func for func in stats if func[2] == "run_lane"]
        compiled_s = sum(stats[func][3] for func in lanes)
        callers, seen = list(lanes), set()
        while callers:
            func = callers.pop()
            for caller in stats.get(func, (None,) * 5)[4] or ():
                if caller not in seen:
                    seen.add(caller)
                    callers.append(caller)
        own = {
            f"{os.path.relpath(f, os.getcwd()) if f.startswith('/') else f}:{line}({name})": (
                tt,
                ct - compiled_s if (f, line, name) in seen else ct,
                calls,
            )
            for (f, line, name), (calls, _, tt, ct, _) in stats.items()
            if name != "run_lane"
        }
        python_s = sum(tt for tt, _, _ in own.values())
        ranked = sorted(own.items(), key=lambda kv: -kv[1][0])[:top]
        row["profile"] = [
            {"function": key, "own_share": tt / python_s, "cumulative_share": ct / python_s, "calls": calls}
            for key, (tt, ct, calls) in ranked
        ]
    return row


def main_serial(args) -> None:
    load_before = os.getloadavg()[0]
    rows = [bench_serial(env_id, args.steps, args.threads, args.profile, args.envs) for env_id in args.ids]
    load_after = os.getloadavg()[0]
    if args.json:
        result = {"serial": rows, "cpus": os.cpu_count(), "load_before": load_before, "load_after": load_after}
        print(json.dumps(result))
        return
    print(f"{os.cpu_count()} CPUs; 1-min load average {load_before:.2f} before, {load_after:.2f} after")
    print(f"{'id':>26} {'envs':>4} {'lanes':>5} {'serial':>7} {'Python us':>9} {'compiled us':>11} {'16 cores':>8}")
    for r in rows:
        print(
            f"{r['id']:>26} {r['envs']:>4} {r['lanes']:>5} {r['serial_share']:>7.3f} "
            f"{r['serial_us_per_env_step']:>9.1f} {r['compiled_us_per_env_step']:>11.1f} {r['amdahl_16']:>8.1f}"
        )
    for r in rows:
        if "profile" not in r:
            continue
        print(f"\n{r['id']}: the calling thread's Python, functions by their own time (share of the profiled Python)")
        for p in r["profile"]:
            print(f"  {p['own_share']:>6.1%} own {p['cumulative_share']:>6.1%} with callees  {p['function']}")
    print(
        "serial: CPU time of the calling thread outside its lane over all CPU time of the pooled steps; "
        "Python / compiled us: per env step; 16 cores: Amdahl's 1 / (serial + (1 - serial) / 16)"
    )


def main_vector(args) -> None:
    # Two workers need two idle cores: the load before and after says whether they had them.
    load_before, cores_before = os.getloadavg()[0], free_cores()
    rows = [bench_vector(env_id, args.seconds, args.repeats) for env_id in args.ids]
    handoff = handoff_us()
    load_after, cores_after = os.getloadavg()[0], free_cores()
    if args.json:
        print(
            json.dumps(
                {
                    "vector": rows,
                    "cpus": os.cpu_count(),
                    "load_before": load_before,
                    "load_after": load_after,
                    "cores_before": cores_before,
                    "cores_after": cores_after,
                    "handoff_us": handoff,
                    "machine": platform.processor() or platform.machine(),
                }
            )
        )
        return
    print(
        f"{os.cpu_count()} CPUs; 1-min load average {load_before:.2f} before, {load_after:.2f} after; "
        f"cores free (two pure-Python processes over one) {cores_before:.2f} before, {cores_after:.2f} after"
    )
    cols = VECTOR_COLUMNS.items()
    print(
        f"{'id':>26} {'1 env/s':>9} {'nogil':>6} {'bound':>6} {'cores':>6} {'roll 2':>6} {'roll 8':>6} "
        f"{'serial':>6} {'16 cores':>8}"
    )
    for r in rows:
        print(
            f"{r['id']:>26} {r['single_steps_per_s']:>9,.0f} {r['nogil_share']:>6.2f} "
            f"{r['two_thread_bound']:>6.2f} {r['loop_cores']:>6.2f} {r['rollout_2_threads']:>6.2f} "
            f"{r['rollout_8_on_2']:>6.2f} {r['pool_serial_share']:>6.3f} {r['amdahl_16']:>8.1f}"
        )
    print(f"{'id':>26} " + " ".join(f"{title:>14} {'x':>5} {'/ceil':>5}" for _, title in cols))
    for r in rows:
        cells = [
            f"{r[k + '_steps_per_s']:>14,.0f} {r[k + '_scaling']:>5.2f} {r[k + '_of_ceiling']:>5.2f}"
            if r[k + "_steps_per_s"]
            else f"{'-':>14} {'-':>5} {'-':>5}"
            for k, _ in cols
        ]
        print(f"{r['id']:>26} " + " ".join(cells))
    print(
        "nogil: share of one env's step inside compiled code that runs without the GIL; "
        "bound: the most two threads can give, 1 / ((1 - nogil) + nogil / 2); cores: the compiled "
        "loop alone in two threads over one, in the same minutes (2.00 on two free cores); "
        "roll 2 / roll 8: mujoco.rollout of the same model, 2 states on 2 threads / 8 on 2, over "
        "1 on 1, in the same windows (the physical ceiling); x: over one env; /ceil: x over "
        "roll 2 (2 envs) or roll 8 (8 envs); serial: the GIL-held share of the 8-env pool's steps "
        "(CPU time of the calling thread outside its lane over all CPU time); 16 cores: Amdahl's "
        "1 / (serial + (1 - serial) / 16)"
    )
    print("a vector step of two do-nothing envs (us): " + ", ".join(f"{key} {us:.1f}" for key, us in handoff.items()))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--surface", default="planar", help="planar, inclined, curved or all")
    p.add_argument(
        "--seconds",
        type=float,
        default=None,
        help="simulated seconds per measurement (default 5); with --vector or --single, wall seconds (4)",
    )
    p.add_argument(
        "--repeats",
        type=int,
        default=None,
        help="measurements per figure, the fastest counts (default 5; with --vector or --single 3)",
    )
    p.add_argument("--vector", action="store_true", help="one env vs two vectorised workers")
    p.add_argument("--single", action="store_true", help="only one env's steps/s per id (--vector's first column)")
    p.add_argument("--ids", nargs="+", default=list(VECTOR_IDS), help="with --vector or --single: env ids")
    p.add_argument(
        "--anatomy",
        action="store_true",
        help="where a vector step of two envs in two threads goes (one-loop ids: Wiping-v0, TankSchedule-v1)",
    )
    p.add_argument(
        "--per-sim-second", action="store_true", help="WipeDirt-v1 against Wiping-v0, wall seconds per simulated second"
    )
    p.add_argument("--serial", action="store_true", help="only the serial share of eight envs in the pool, per id")
    p.add_argument("--profile", action="store_true", help="with --serial: where the serial time goes (cProfile)")
    p.add_argument("--steps", type=int, default=400, help="with --serial: vector steps timed (default 400)")
    p.add_argument("--threads", type=int, default=None, help="with --serial: lanes (default one per core)")
    p.add_argument("--envs", type=int, default=8, help="with --serial: envs in the pool (default 8)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args()
    if args.profile and not args.serial:
        p.error("--profile goes with --serial")
    if args.steps < 1:
        p.error(f"--steps must be >= 1, got {args.steps}")
    if args.threads is not None and args.threads < 1:
        p.error(f"--threads must be >= 1, got {args.threads}")
    if not 1 <= args.envs <= 4096:
        p.error(f"--envs must be in [1, 4096], got {args.envs}")
    if args.serial:
        main_serial(args)
        return
    if args.anatomy:
        ids = [i for i in args.ids if i != "tmskills/WipeDirt-v1"]  # its periods run in one call
        rows = [vector_step_anatomy(env_id) for env_id in ids]
        if args.json:
            print(json.dumps(rows))
            return
        for r in rows:
            print(f"{r['id']}: a vector step of two envs, median of {r['steps']}: {r['vector_step']:.0f} us")
            for env in ("env_0", "env_1"):
                e = r[env]
                print(
                    f"  {env} ({'calling thread' if env == 'env_0' else 'worker thread'}): step starts at "
                    f"{e['step_start']:.0f}, Python to {e['loop_start']:.0f}, compiled loop to {e['loop_end']:.0f}, "
                    f"Python to {e['step_end']:.0f} us"
                )
        return
    if args.vector or args.single:
        args.seconds = 4.0 if args.seconds is None else args.seconds
        args.repeats = 3 if args.repeats is None else args.repeats
        if args.vector:
            main_vector(args)
            return
        rates = bench_single(args.ids, args.seconds, args.repeats)
        print(
            json.dumps(rates)
            if args.json
            else "\n".join(f"{env_id:>26} {rate:>9,.0f} steps/s" for env_id, rate in rates.items())
        )
        return
    args.seconds = 5.0 if args.seconds is None else args.seconds
    args.repeats = 5 if args.repeats is None else args.repeats
    if args.per_sim_second:
        r = bench_per_sim_second(args.seconds, args.repeats)
        if args.json:
            print(json.dumps(r))
        else:
            print(
                f"wall s per simulated s: WipeDirt-v1 {r['wipe_dirt_wall_s_per_sim_s']:.4f}, "
                f"Wiping-v0 {r['wiping_wall_s_per_sim_s']:.4f}: {r['ratio']:.2f}x (target <= 1.3)"
            )
        return
    names = ["planar", "inclined", "curved"] if args.surface == "all" else [args.surface]
    rows = [bench_surface(name, args.seconds, args.repeats) for name in names]
    if args.json:
        result = dict(rows[0]) if len(rows) == 1 else {"surfaces": rows, **rows[0]}
        result["machine"] = platform.processor() or platform.machine()
        print(json.dumps(result))
        return
    print(
        f"{'surface':>9} {'raw mj_step/s':>14} {'loop/s':>10} {'env/s':>10} {'ratio':>6} "
        f"{'ceiling':>8} {'own raw/s':>10} {'ratio':>6} {'ceiling':>8} {'x real time':>12}"
    )
    for r in rows:
        print(
            f"{r['surface']:>9} {r['raw_steps_per_s']:>14,.0f} {r['loop_steps_per_s']:>10,.0f} "
            f"{r['env_steps_per_s']:>10,.0f} {r['ratio']:>6.2f} {r['rollout_ratio']:>8.2f} "
            f"{r['own_raw_steps_per_s']:>10,.0f} {r['own_ratio']:>6.2f} {r['own_rollout_ratio']:>8.2f} "
            f"{r['realtime_factor']:>12.1f}"
        )
    print(
        "ratio: env / raw mj_step of one held in-contact state; ceiling: mujoco.rollout of the "
        "same model and state on one thread / raw mj_step, in the same minutes (no Python per "
        "step at all); own raw: mj_step from the states the env's own episode visits (each "
        "control period restarted from its state), with its ratio and rollout ceiling"
    )


if __name__ == "__main__":
    main()
