"""n environments stepped on one thread per core of one process: no pipes, no pickling.

A step of these environments is a fraction of a millisecond to a few milliseconds of
compiled code (the 1 kHz loop, ``tmskills.control.ufic.run_substeps``, releases the GIL), less
than a pipe round trip to a worker process costs: threads of one process are how two cores
step environments at up to twice the rate.

* :class:`ThreadVectorEnv` is a ``gymnasium.vector.VectorEnv`` (Gymnasium's semantics exactly:
  it is :class:`gymnasium.vector.SyncVectorEnv` with the per-environment work run side by side
  on ``threads`` lanes, one per core by default, lane 0 the calling thread (:class:`Workers`),
  so autoreset modes, info merging, ``call``/``get_attr`` and seeding are Gymnasium's).
  The registered ids reach it through ``gym.make_vec(id, num_envs=n,
  vectorization_mode="vector_entry_point")`` (``threads=k`` as a keyword to choose the lanes).
* :func:`thread_vec_env` is the same for Stable-Baselines3 (its ``DummyVecEnv`` with the
  per-environment work in threads: auto-reset, ``terminal_observation`` and
  ``TimeLimit.truncated`` in the infos as SB3 expects).

Each environment is only ever touched by one thread at a time, and results are gathered in
environment order, so a run is identical to n single environments with the same seeds.
"""

from __future__ import annotations

import functools
import os
import queue
import threading
from collections.abc import Callable, Sequence
from copy import deepcopy
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.vector.utils import concatenate, iterate

# Values deepcopy returns as they are: the infos' floats, flags, counts, names and Nones.
_IMMUTABLE = frozenset({int, float, bool, str, type(None), np.float64, np.float32, np.int64, np.int32, np.bool_})


# The info values Gymnasium batches into an array of their own type (as numpy's numbers).
_SCALAR_INFO = (int, float, bool)


def is_numeric_info(value) -> bool:
    """Whether Gymnasium's ``_add_info`` keeps ``value``'s key in an array of the value's type."""
    kind = type(value)
    return kind in _SCALAR_INFO or issubclass(kind, np.number)


def empty_info_array(value, n: int) -> np.ndarray:
    """The array Gymnasium's ``_add_info`` starts for a key whose first value is ``value``."""
    if is_numeric_info(value):
        return np.zeros(n, dtype=type(value))
    if isinstance(value, np.ndarray):
        return np.zeros((n, *value.shape), dtype=value.dtype)
    return np.full(n, fill_value=None, dtype=object)


def copy_infos(infos: list[dict]) -> list[dict]:
    """``copy.deepcopy(infos)`` for a list of flat info dicts, at a fraction of the cost: the
    immutable values are shared (deepcopy shares them too), the rest deep-copied with one memo."""
    memo: dict = {}
    return [
        {key: value if type(value) in _IMMUTABLE else deepcopy(value, memo) for key, value in info.items()}
        for info in infos
    ]


def default_threads() -> int:
    """The cores this process may run on (its CPU affinity), which is how many threads step."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


class Workers:
    """Run ``fn(0), ..., fn(n - 1)`` side by side on ``threads`` lanes (default: one per core,
    at most n): lane 0 is the calling thread, each other a persistent thread of its own; call i
    runs on lane ``i % lanes``, a lane's calls one after another; the results in order.

    A step of a short-period environment is a quarter of a millisecond, so the hand-off counts:
    ``ThreadPoolExecutor.map`` of two calls that do nothing took 55 us, these queues 13 us
    (and a vector step of two do-nothing environments 110-124 us through the pool against
    17 us without threads). More envs than lanes keep the cores busy (one env's Python runs
    while another lane's compiled loop does), more threads than cores only contend for the
    GIL: 8 envs of ``Wiping-v0`` on 2 cores stepped about 0.8x as fast in 8 threads as in 2
    lanes (docs/benchmarks.md). An exception in any call is raised after all calls have returned, so no environment is
    left in the middle of a step.
    """

    def __init__(self, n: int, name: str, threads: int | None = None):
        n = int(n)
        if threads is not None and int(threads) < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        lanes = max(1, min(n, default_threads() if threads is None else int(threads)))
        self._n = n
        self._lanes: list[tuple[queue.SimpleQueue, queue.SimpleQueue]] = [
            (queue.SimpleQueue(), queue.SimpleQueue()) for _ in range(lanes - 1)
        ]
        self._threads = [
            threading.Thread(target=self._serve, args=lane, name=f"{name}-{i + 1}", daemon=True)
            for i, lane in enumerate(self._lanes)
        ]
        for thread in self._threads:
            thread.start()

    @property
    def n_lanes(self) -> int:
        return len(self._lanes) + 1

    @staticmethod
    def _run(fn: Callable[[int], Any], calls: range) -> list:
        """``(ok, result or exception)`` of each call, every call run whatever the others do."""
        done = []
        for i in calls:
            try:
                done.append((True, fn(i)))
            except BaseException as error:  # noqa: BLE001 -- handed to the caller, raised there
                done.append((False, error))
        return done

    @classmethod
    def _serve(cls, inbox: queue.SimpleQueue, outbox: queue.SimpleQueue) -> None:
        while (task := inbox.get()) is not None:
            outbox.put(cls._run(*task))

    def map(self, fn: Callable[[int], Any]) -> list:
        step = self.n_lanes
        for lane, (inbox, _) in enumerate(self._lanes, start=1):
            inbox.put((fn, range(lane, self._n, step)))
        done: list = [None] * self._n
        done[0::step] = self._run(fn, range(0, self._n, step))
        for lane, (_, outbox) in enumerate(self._lanes, start=1):
            done[lane::step] = outbox.get()
        for ok, value in done:
            if not ok:
                raise value
        return [value for _, value in done]

    def each_lane(self, fn: Callable[[int], Any]) -> list:
        """``fn(0), ..., fn(lanes - 1)``, call k on lane k, side by side; the results in order
        (an exception raised after every call has returned, as in :meth:`map`)."""
        for lane, (inbox, _) in enumerate(self._lanes, start=1):
            inbox.put((fn, range(lane, lane + 1)))
        done = self._run(fn, range(0, 1))
        for _, outbox in self._lanes:
            done += outbox.get()
        for ok, value in done:
            if not ok:
                raise value
        return [value for _, value in done]

    def close(self) -> None:
        for inbox, _ in self._lanes:
            inbox.put(None)
        for thread in self._threads:
            thread.join()
        self._lanes, self._threads = [], []


class ThreadVectorEnv(SyncVectorEnv):
    """``SyncVectorEnv`` whose sub-environments reset and step concurrently on ``threads``
    threads (default: one per core; :class:`Workers`)."""

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], threads: int | None = None, **kwargs):
        super().__init__(env_fns, **kwargs)
        self._workers = Workers(self.num_envs, "tmskills-env", threads)

    def _add_info(self, vector_infos: dict[str, Any], env_info: dict[str, Any], env_num: int) -> dict[str, Any]:
        """Gymnasium's ``VectorEnv._add_info`` (the same arrays, dtypes and masks: tested), which
        runs in the calling thread after every step, allocating each key's mask once per step
        rather than once per env and key: eight ``TankSchedule-v1`` envs' infos (32 keys) merge
        in about half the time (134 against 256 us), and the vector env steps 4-13 % faster."""
        n = self.num_envs
        for key, value in env_info.items():
            if key == "final_obs":  # kept unbatched: an object array of observations
                array = vector_infos.get(key)
                if array is None:
                    array = np.full(n, fill_value=None, dtype=object)
                array[env_num] = value
            elif isinstance(value, dict):
                array = self._add_info(vector_infos.get(key, {}), value, env_num)
            else:
                array = vector_infos.get(key)
                if array is None:
                    array = empty_info_array(value, n)
                array[env_num] = value
            mask = vector_infos.get(f"_{key}")
            if mask is None:
                mask = np.zeros(n, dtype=np.bool_)
            mask[env_num] = True
            vector_infos[key], vector_infos[f"_{key}"] = array, mask
        return vector_infos

    def _map(self, fn, *columns) -> list:
        """``[fn(i, *row) for each env i]``, the calls in parallel, the results in env order."""
        return self._workers.map(lambda i: fn(i, *(column[i] for column in columns)))

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        if seed is None:
            seed = [None] * self.num_envs
        elif isinstance(seed, int):
            seed = [seed + i for i in range(self.num_envs)]
        if len(seed) != self.num_envs:
            raise ValueError(
                f"If seeds are passed as a list the length must match "
                f"num_envs={self.num_envs} but got length={len(seed)}."
            )
        options = None if options is None else dict(options)
        if options is not None and "reset_mask" in options:
            mask = options.pop("reset_mask")
            # Gymnasium's own checks of the mask, on a throw-away call that resets nothing.
            if not (
                isinstance(mask, np.ndarray)
                and mask.shape == (self.num_envs,)
                and mask.dtype == np.bool_
                and mask.any()
            ):
                return super().reset(seed=seed, options={**options, "reset_mask": mask})
        else:
            mask = np.ones(self.num_envs, dtype=np.bool_)
        if mask.all():
            self._terminations = np.zeros((self.num_envs,), dtype=np.bool_)
            self._truncations = np.zeros((self.num_envs,), dtype=np.bool_)
            self._autoreset_envs = np.zeros((self.num_envs,), dtype=np.bool_)
        else:
            self._terminations[mask] = self._truncations[mask] = self._autoreset_envs[mask] = False

        def one(i, s, m):
            return self.envs[i].reset(seed=s, options=options) if m else None

        infos: dict = {}
        for i, result in enumerate(self._map(one, seed, mask)):
            if result is not None:
                self._env_obs[i], info = result
                infos = self._add_info(infos, info, i)
        self._observations = concatenate(self.single_observation_space, self._env_obs, self._observations)
        return deepcopy(self._observations) if self.copy else self._observations, infos

    def step(self, actions):
        mode = self.autoreset_mode
        restart = self._autoreset_envs.copy()

        def one(i, action):
            env = self.envs[i]
            if mode == AutoresetMode.NEXT_STEP and restart[i]:
                obs, info = env.reset()
                return obs, 0.0, False, False, info, None
            if mode == AutoresetMode.DISABLED:
                assert not restart[i], f"{self._autoreset_envs=}"
            obs, reward, terminated, truncated, info = env.step(action)
            final = None
            if mode == AutoresetMode.SAME_STEP and (terminated or truncated):
                final = {"final_obs": obs, "final_info": info}
                obs, info = env.reset()
            return obs, reward, terminated, truncated, info, final

        infos: dict = {}
        for i, (obs, reward, terminated, truncated, info, final) in enumerate(
            self._map(one, list(iterate(self.action_space, actions)))
        ):
            self._env_obs[i] = obs
            self._rewards[i], self._terminations[i], self._truncations[i] = reward, terminated, truncated
            if final is not None:
                infos = self._add_info(infos, final, i)
            infos = self._add_info(infos, info, i)
        self._observations = concatenate(self.single_observation_space, self._env_obs, self._observations)
        self._autoreset_envs = np.logical_or(self._terminations, self._truncations)
        return (
            deepcopy(self._observations) if self.copy else self._observations,
            np.copy(self._rewards),
            np.copy(self._terminations),
            np.copy(self._truncations),
            infos,
        )

    def close_extras(self, **kwargs):
        self._workers.close()
        super().close_extras(**kwargs)


def vector_entry(env_id: str) -> Callable[..., ThreadVectorEnv]:
    """The ``vector_entry_point`` of ``env_id``: ``gym.make_vec`` calls it with ``num_envs``,
    the registered (or given) ``max_episode_steps`` and the environment's keyword arguments;
    each thread's environment is ``gym.make(env_id, ...)``, wrappers and all."""

    def make_vector(
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        threads: int | None = None,
        **kwargs,
    ) -> ThreadVectorEnv:
        def make_one():
            return gym.make(env_id, max_episode_steps=max_episode_steps, **kwargs)

        return ThreadVectorEnv([make_one] * int(num_envs), threads=threads, autoreset_mode=autoreset_mode)

    make_vector.__name__ = make_vector.__qualname__ = f"make_vector[{env_id}]"
    return make_vector


# The registered ids' vector entry points (tmskills/__init__.py names them).
wiping_v0 = vector_entry("tmskills/Wiping-v0")
wipe_dirt_v1 = vector_entry("tmskills/WipeDirt-v1")
tank_schedule_v1 = vector_entry("tmskills/TankSchedule-v1")


def thread_vec_env(env_fns: Sequence[Callable[[], gym.Env]], threads: int | None = None):
    """Stable-Baselines3's ``DummyVecEnv`` with its environments stepped on ``threads`` threads
    (default: one per core): an instance of :func:`thread_vec_env_class`."""
    return thread_vec_env_class()(env_fns, threads)


@functools.cache
def thread_vec_env_class() -> type:
    """The SB3 adapter's class, defined on first use (Stable-Baselines3 is the optional ``[rl]``
    extra: importing this module must not need it)."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    class ThreadVecEnv(DummyVecEnv):
        """SB3 semantics (auto-reset, ``terminal_observation``, ``TimeLimit.truncated``), the
        environments' steps and resets side by side on :class:`Workers` lanes."""

        def __init__(self, fns, threads: int | None = None):
            super().__init__(list(fns))
            self._workers = Workers(self.num_envs, "tmskills-sb3", threads)

        def step_wait(self):
            def one(i):
                env = self.envs[i]
                obs, reward, terminated, truncated, info = env.step(self.actions[i])
                info["TimeLimit.truncated"] = truncated and not terminated
                reset_info = None
                if terminated or truncated:
                    info["terminal_observation"] = obs
                    obs, reset_info = env.reset()
                return obs, reward, terminated or truncated, info, reset_info

            for i, (obs, reward, done, info, reset_info) in enumerate(self._workers.map(one)):
                self.buf_rews[i], self.buf_dones[i], self.buf_infos[i] = reward, done, info
                if reset_info is not None:
                    self.reset_infos[i] = reset_info
                self._save_obs(i, obs)
            return (self._obs_from_buf(), np.copy(self.buf_rews), np.copy(self.buf_dones), copy_infos(self.buf_infos))

        def reset(self):
            def one(i):
                options = {"options": self._options[i]} if self._options[i] else {}
                return self.envs[i].reset(seed=self._seeds[i], **options)

            for i, (obs, info) in enumerate(self._workers.map(one)):
                self.reset_infos[i] = info
                self._save_obs(i, obs)
            self._reset_seeds()
            self._reset_options()
            return self._obs_from_buf()

        def close(self):
            self._workers.close()
            super().close()

    ThreadVecEnv.__module__ = __name__
    return ThreadVecEnv
