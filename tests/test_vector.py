"""In-process vector environments (envs/vector.py): threads, Gymnasium's and SB3's semantics,
and the same results as single environments with the same seeds."""

import threading
import time

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import tmskills  # noqa: F401  (registers the environments)
from tmskills.control import ufic
from tmskills.envs.vector import ThreadVectorEnv, thread_vec_env
from tmskills.envs.wiping import WipingEnv

IDS = ["tmskills/Wiping-v0", "tmskills/WipeDirt-v1", "tmskills/TankSchedule-v1"]
# Short episodes, so a few dozen steps cross the autoreset; a small tank catalogue.
KWARGS = {
    "tmskills/Wiping-v0": {"max_episode_steps": 7},
    "tmskills/WipeDirt-v1": {"max_episode_steps": 4},
    "tmskills/TankSchedule-v1": {"max_episode_steps": 9, "n_skills": 3},
}


def _actions(space, n_steps, n_envs, env_id):
    if env_id == "tmskills/Wiping-v0":  # physical increments: hold the reference
        return np.zeros((n_steps, n_envs) + space.shape, space.dtype)
    return np.random.default_rng(0).uniform(-1, 1, (n_steps, n_envs) + space.shape).astype(space.dtype)


def test_the_compiled_loop_releases_the_gil():
    """While one thread is inside a 3 s (3,000-tick) call of the 1 kHz loop, another runs
    Python: with the GIL held it could not run a single line until the call returned."""
    from tmskills.cell import ik
    from tmskills.envs import faults, periods
    from tmskills.tasks import dirt_grid

    for compiled in (
        ufic.run_substeps,
        periods.run_periods,
        faults.fault_code,
        ik._damped_least_squares,
        dirt_grid.clean_under,
        dirt_grid.summarise,
        dirt_grid.to_local,
    ):
        assert compiled.targetoptions.get("nogil") is True, compiled
    env = WipingEnv("planar", 0.4)
    env.reset(seed=0)
    ref_pos, ref_quat, ref_twist, f_d = env._reference_slice(np.zeros(8))
    n = 3000
    args = (np.repeat(ref_pos[-1:], n, 0), np.repeat(ref_quat[-1:], n, 0), np.zeros((n, 6)), np.full(n, f_d))
    inside = []

    def worker():
        env.controller.run(env.data, *args[:3], args[3][:10])  # warm
        inside.append(time.perf_counter())
        env.controller.run(env.data, *args)
        inside.append(time.perf_counter())

    thread = threading.Thread(target=worker)
    ticks = []
    thread.start()
    while thread.is_alive():
        ticks.append(time.perf_counter())
    thread.join()
    start, end = inside
    margin = 0.1 * (end - start)
    during = [t for t in ticks if start + margin < t < end - margin]
    assert len(during) > 100, f"the other thread ran {len(during)} lines during the call"


@pytest.mark.parametrize("backend", ["pool", "threads"])
@pytest.mark.parametrize("env_id", IDS)
def test_make_vec_reaches_the_pool_or_the_threaded_vector_env(env_id, backend):
    from tmskills.envs.pool import PoolVectorEnv

    envs = gym.make_vec(
        env_id,
        num_envs=2,
        vectorization_mode="vector_entry_point",
        backend=backend,
        **({"n_skills": 2} if "Tank" in env_id else {}),
    )
    assert isinstance(envs, PoolVectorEnv if backend == "pool" else ThreadVectorEnv) and envs.num_envs == 2
    assert (type(envs) is ThreadVectorEnv) == (backend == "threads")
    assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert envs.spec.max_episode_steps == gym.spec(env_id).max_episode_steps
    limits = envs.call("get_wrapper_attr", "_max_episode_steps")
    assert limits == (gym.spec(env_id).max_episode_steps,) * 2
    envs.close()


@pytest.mark.parametrize("env_id", IDS)
def test_the_threaded_vector_env_equals_single_envs_with_the_same_seeds(env_id):
    """Every observation, reward and end flag bit for bit, across the autoreset (NEXT_STEP:
    the step after an end resets that env, reward 0)."""
    kwargs = KWARGS[env_id]
    envs = gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point", backend="threads", **kwargs)
    singles = [gym.make(env_id, **kwargs) for _ in range(2)]
    obs, _ = envs.reset(seed=[3, 8])
    single_obs = [e.reset(seed=s)[0] for e, s in zip(singles, (3, 8))]
    np.testing.assert_array_equal(obs, np.stack(single_obs))
    done = [False, False]
    ends = 0
    for actions in _actions(envs.single_action_space, 14, 2, env_id):
        obs, reward, terminated, truncated, _ = envs.step(actions)
        for i, env in enumerate(singles):
            if done[i]:
                o, _ = env.reset()
                r, te, tr = 0.0, False, False
            else:
                o, r, te, tr, _ = env.step(actions[i])
            np.testing.assert_array_equal(obs[i], o)
            assert (reward[i], terminated[i], truncated[i]) == (r, te, tr)
            done[i] = te or tr
            ends += done[i]
    assert ends >= 2, "no episode ended: the autoreset went untested"
    envs.close()


def test_the_sb3_adapter_equals_sb3s_dummy_vec_env():
    """Auto-reset, terminal_observation and TimeLimit.truncated as SB3's own DummyVecEnv."""
    vec_env = pytest.importorskip("stable_baselines3.common.vec_env")
    env_id = "tmskills/WipeDirt-v1"
    fns = [lambda: gym.make(env_id, max_episode_steps=4)] * 2
    threaded, dummy = thread_vec_env(fns), vec_env.DummyVecEnv(fns)
    for venv in (threaded, dummy):
        venv.seed(5)
    np.testing.assert_array_equal(threaded.reset(), dummy.reset())
    ends = 0
    for actions in _actions(threaded.action_space, 10, 2, env_id):
        a, b = threaded.step(actions), dummy.step(actions)
        for x, y in zip(a[:3], b[:3]):
            np.testing.assert_array_equal(x, y)
        for ia, ib in zip(a[3], b[3]):
            assert ia["TimeLimit.truncated"] == ib["TimeLimit.truncated"]
            assert ("terminal_observation" in ia) == ("terminal_observation" in ib)
            if "terminal_observation" in ia:
                np.testing.assert_array_equal(ia["terminal_observation"], ib["terminal_observation"])
                ends += 1
    assert ends >= 2
    threaded.close()
    dummy.close()


def test_the_sb3_adapters_info_copy_is_a_deep_copy():
    from copy import deepcopy

    from tmskills.envs.vector import copy_infos

    shared = np.arange(3.0)
    infos = [{"a": 1.0, "b": None, "c": "x", "d": shared, "e": [shared], "f": np.float64(2)}, {"d": shared}]
    copied = copy_infos(infos)
    assert copied == [
        {"a": 1.0, "b": None, "c": "x", "d": copied[0]["d"], "e": [copied[0]["d"]], "f": 2.0},
        {"d": copied[0]["d"]},
    ]
    assert copied[0]["d"] is not shared and copied[0]["e"][0] is copied[0]["d"]  # deepcopy's aliasing
    np.testing.assert_array_equal(copied[0]["d"], deepcopy(infos)[0]["d"])
    shared[0] = 7.0
    assert copied[0]["d"][0] == 0.0


def test_workers_return_in_order_and_raise_after_every_call_has_returned():
    from tmskills.envs.vector import Workers

    workers = Workers(3, "test", threads=3)
    assert workers.map(lambda i: (i, threading.current_thread().name)) == [
        (0, threading.current_thread().name),
        (1, "test-1"),
        (2, "test-2"),
    ]
    finished = []

    def fail_on_one(i):
        if i == 1:
            raise KeyError("lane 1")
        time.sleep(0.05)
        finished.append(i)
        return i

    with pytest.raises(KeyError, match="lane 1"):
        workers.map(fail_on_one)
    assert sorted(finished) == [0, 2]  # the others ran to their end before the raise
    assert workers.map(lambda i: i * i) == [0, 1, 4]  # and the lanes still serve
    workers.close()


def test_workers_spread_more_calls_than_threads_over_lanes_in_order():
    from tmskills.envs.vector import Workers

    with pytest.raises(ValueError, match="threads must be >= 1"):
        Workers(2, "test", threads=0)
    workers = Workers(5, "lane", threads=2)
    assert workers.n_lanes == 2
    me = threading.current_thread().name
    assert workers.map(lambda i: (i, threading.current_thread().name)) == [
        (0, me),
        (1, "lane-1"),
        (2, me),
        (3, "lane-1"),
        (4, me),
    ]
    ran = []

    def fail_on_two(i):
        ran.append(i)
        if i == 2:
            raise KeyError("call 2")
        return i

    with pytest.raises(KeyError, match="call 2"):
        workers.map(fail_on_two)
    assert sorted(ran) == [0, 1, 2, 3, 4]  # the lane went on past the failing call
    workers.close()
    assert Workers(3, "one", threads=1).map(lambda i: threading.current_thread().name) == [me] * 3


def _assert_infos_equal(a: dict, b: dict):
    assert list(sorted(a)) == list(sorted(b))
    for key, value in a.items():
        if isinstance(value, dict):
            _assert_infos_equal(value, b[key])
        else:
            assert value.dtype == b[key].dtype and value.shape == b[key].shape, key
            for x, y in zip(value, b[key]):
                np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_more_envs_than_threads_equal_gymnasiums_sync_vector_env(mode):
    """Five envs on two threads: observations, rewards, end flags and infos (final ones too)
    as SyncVectorEnv steps them one after another."""
    from gymnasium.vector import SyncVectorEnv

    fns = [lambda: gym.make("tmskills/Wiping-v0", max_episode_steps=3)] * 5
    threaded = ThreadVectorEnv(fns, threads=2, autoreset_mode=mode)
    sync = SyncVectorEnv(fns, autoreset_mode=mode)
    a, b = threaded.reset(seed=4), sync.reset(seed=4)
    np.testing.assert_array_equal(a[0], b[0])
    _assert_infos_equal(a[1], b[1])
    finals = 0
    for actions in _actions(threaded.single_action_space, 7, 5, "tmskills/Wiping-v0"):
        a, b = threaded.step(actions), sync.step(actions)
        for x, y in zip(a[:4], b[:4]):
            np.testing.assert_array_equal(x, y)
        _assert_infos_equal(a[4], b[4])
        finals += "final_info" in a[4]
    assert finals >= 1 if mode == AutoresetMode.SAME_STEP else finals == 0
    threaded.close()
    sync.close()


def test_make_vec_passes_the_thread_count_and_defaults_to_one_lane_per_core():
    from tmskills.envs.vector import default_threads

    one = gym.make_vec("tmskills/Wiping-v0", num_envs=3, vectorization_mode="vector_entry_point", threads=1)
    cores = gym.make_vec("tmskills/Wiping-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert one._workers.n_lanes == 1
    assert cores._workers.n_lanes == min(3, default_threads())
    one.close()
    cores.close()


def test_the_info_merge_is_gymnasiums():
    """Keys only some envs have, a first value that fixes an array's type, None, arrays, numpy
    scalars, nested dicts and final observations: the threaded env's merge gives Gymnasium's
    arrays, dtypes and masks."""
    from gymnasium.vector import VectorEnv

    threaded = ThreadVectorEnv([lambda: gym.make("tmskills/Wiping-v0")] * 5, threads=1)
    infos = [
        {"a": 1.0, "b": None, "v": np.arange(3.0), "n": np.float32(2)},
        {"a": 2.5, "odd": 7, "c": 1, "final_obs": np.ones(2), "final_info": {"x": 1.0}},
        {"a": 3.0, "b": 0.5, "c": 0.5, "v": np.ones(3), "flag": np.bool_(True)},
        {"b": 2, "odd": 9, "final_obs": np.zeros(2), "final_info": {"x": 2.0, "y": True}},
        {"a": 4.0, "halted_at_s": 0.3, "fault": "a fault"},
    ]
    ours: dict = {}
    gymnasiums: dict = {}
    for i, info in enumerate(infos):
        ours = threaded._add_info(ours, info, i)
        gymnasiums = VectorEnv._add_info(threaded, gymnasiums, info, i)
    _assert_infos_equal(ours, gymnasiums)
    assert ours["c"].dtype == np.int64 and ours["c"][2] == 0  # env 1's int truncates env 2's 0.5
    assert ours["b"].dtype == object and ours["flag"].dtype == object
    threaded.close()
