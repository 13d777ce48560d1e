"""The pool (envs/pool.py): N environments stepped in one call, their physics on every lane
at once, with the same results as N single environments with the same seeds."""

import _thread
import signal
import threading

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ClosedEnvironmentError
from gymnasium.vector import AutoresetMode

import tmskills  # noqa: F401  (registers the environments)
from tmskills.envs import faults, pool
from tmskills.envs.lazy_infos import LazyInfos
from tmskills.envs.pool import MAX_ENVS, NAN_ACTION, PoolVectorEnv, pool_vec_env

IDS = ["tmskills/Wiping-v0", "tmskills/WipeDirt-v1", "tmskills/TankSchedule-v1"]
# Short episodes, so a few dozen steps cross the autoreset; F/T noise and latency drawn per
# episode on the tasks (the generator's draws must follow the single env's exactly).
KWARGS = {
    "tmskills/Wiping-v0": {"max_episode_steps": 7, "ft_noise_n": 0.2},
    "tmskills/WipeDirt-v1": {"max_episode_steps": 4, "ft_noise_range_n": (0.0, 0.5), "latency_range_steps": (0, 1)},
    "tmskills/TankSchedule-v1": {"max_episode_steps": 9, "n_skills": 3, "ft_noise_range_n": (0.0, 0.5)},
}


def _actions(space, n_steps, n_envs, env_id):
    rng = np.random.default_rng(0)
    if env_id == "tmskills/Wiping-v0":  # physical units: small pose increments and injections
        a = np.zeros((n_steps, n_envs) + space.shape)
        a[..., :3] = rng.uniform(-1e-3, 1e-3, (n_steps, n_envs, 3))
        a[..., 7] = rng.uniform(0, 0.02, (n_steps, n_envs))
        return a
    return rng.uniform(-1, 1, (n_steps, n_envs) + space.shape).astype(space.dtype)


def _assert_info_equal(infos, i, info):
    """Env i's entries of the batched infos are the single env's info, key by key."""
    for key, value in info.items():
        assert infos[f"_{key}"][i], key
        got = infos[key][i]
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(got, value)
        else:
            assert got == value and type(got == value) in (bool, np.bool_), (key, got, value)


def _pool(env_id, n=3, **kwargs):
    return gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **{**KWARGS[env_id], **kwargs})


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("env_id", IDS)
def test_the_pool_equals_single_envs_with_the_same_seeds(env_id, mode):
    """Three envs on two lanes: every observation, reward, end flag and info number bit for bit
    against three single envs, across the autoreset of either mode."""
    envs = _pool(env_id, threads=2, autoreset_mode=mode)
    assert isinstance(envs, PoolVectorEnv) and envs.core._workers.n_lanes == 2
    singles = [gym.make(env_id, **KWARGS[env_id]) for _ in range(3)]
    obs, _ = envs.reset(seed=[3, 8, 11])
    np.testing.assert_array_equal(obs, np.stack([e.reset(seed=s)[0] for e, s in zip(singles, (3, 8, 11))]))
    restart, ends = [False] * 3, 0
    for actions in _actions(envs.single_action_space, 14, 3, env_id):
        obs, reward, terminated, truncated, infos = envs.step(actions)
        for i, env in enumerate(singles):
            if restart[i]:
                o, info = env.reset()
                r, te, tr = 0.0, False, False
            else:
                o, r, te, tr, info = env.step(actions[i])
                if mode == AutoresetMode.SAME_STEP and (te or tr):
                    np.testing.assert_array_equal(infos["final_obs"][i], o)
                    assert infos["final_info"]["energy_drawn"][i] == info["energy_drawn"]
                    o, info = env.reset()
            np.testing.assert_array_equal(obs[i], o)
            assert (reward[i], terminated[i], truncated[i]) == (r, te, tr)
            _assert_info_equal(infos, i, info)
            restart[i] = (te or tr) and mode == AutoresetMode.NEXT_STEP
            ends += te or tr
    assert ends >= 3, "no episode ended: the autoreset went untested"
    timing = envs.core.timing
    assert timing["steps"] > 0 and 0 < timing["physics_wall_s"] < timing["step_s"]
    # Wiping-v0's whole step ran compiled (no rotation offsets here), and TankSchedule-v1's
    # simulator step; the dirt task's halves run in Python around its compiled periods.
    assert (timing["compiled_steps"] > 0) == (env_id != "tmskills/WipeDirt-v1")
    envs.close()


def test_compiled_and_python_steps_mix_and_equal_single_envs():
    """Wiping-v0 with rotation steps on some envs and steps (those run in Python) and halts and
    pose offsets on others (compiled): the same bits as single envs, the stats asked for after
    a compiled step those of the single env's step."""
    env_id = "tmskills/Wiping-v0"
    envs = _pool(env_id, n=4, threads=2)
    singles = [gym.make(env_id, **KWARGS[env_id]) for _ in range(4)]
    envs.reset(seed=[1, 2, 3, 4])
    for e, s in zip(singles, (1, 2, 3, 4)):
        e.reset(seed=s)
    rng = np.random.default_rng(3)
    for step in range(6):
        actions = np.zeros((4, 8))
        actions[:, :3] = rng.uniform(-2e-3, 2e-3, (4, 3))
        actions[:, 6] = rng.uniform(-3, 3, 4)
        actions[1, 3:6] = rng.uniform(-0.01, 0.01, 3) if step % 2 else 0.0
        if step == 2:
            envs.envs[2].unwrapped.halt()
            singles[2].unwrapped.halt()
        obs, reward, terminated, truncated, infos = envs.step(actions)
        for i, env in enumerate(singles):
            o, r, te, tr, info = env.step(actions[i])
            np.testing.assert_array_equal(obs[i], o)
            assert (reward[i], terminated[i], truncated[i]) == (r, te, tr)
            _assert_info_equal(infos, i, info)
            assert envs.envs[i].unwrapped.last_stats == env.unwrapped.last_stats
    assert infos["halted"][2] and infos["halted_at_s"][2] == pytest.approx(0.03)
    assert 0 < envs.core.timing["compiled_steps"] < 24
    envs.close()


@pytest.mark.parametrize("halted", [0, 1])
def test_a_halt_among_compiled_steps_gives_gymnasiums_halted_at_array(halted):
    """Every env compiled, one of them halted: ``halted_at_s`` is the array Gymnasium's merge
    makes of the single envs' infos, of the first env's type (the first halted: floats, the
    other's None a NaN; the second: objects, None and the halt's time), every other info too."""
    env_id = "tmskills/Wiping-v0"
    envs = _pool(env_id, n=2, threads=2, max_episode_steps=50)
    singles = [gym.make(env_id, **{**KWARGS[env_id], "max_episode_steps": 50}) for _ in range(2)]
    envs.reset(seed=[0, 1])
    for env, seed in zip(singles, (0, 1)):
        env.reset(seed=seed)
    for step in range(4):
        if step == 1:
            envs.envs[halted].unwrapped.halt()
            singles[halted].unwrapped.halt()
        _, _, _, _, infos = envs.step(np.zeros((2, 8)))
        reference: dict = {}
        for i, env in enumerate(singles):
            reference = gym.vector.VectorEnv._add_info(envs, reference, env.step(np.zeros(8))[4], i)
        assert envs.core.timing["compiled_steps"] == 2 * (step + 1)
        assert infos.keys() == reference.keys()
        for key, want in reference.items():
            assert infos[key].dtype == want.dtype, key
            np.testing.assert_array_equal(infos[key], want, err_msg=key)
    at = infos["halted_at_s"]
    assert at[halted] == pytest.approx(0.02)
    assert np.isnan(at[1]) if halted == 0 else (at.dtype == object and at[0] is None)
    envs.close()


def test_the_pools_refused_energy_is_the_python_steps():
    """A tank filled past its ceiling: the compiled steps on the lanes report each step's
    refused energy (``info["energy_refused"]``) to the bit as single envs' Python steps do."""
    from tmskills.control import UficGains

    kwargs = {"tank_energy_j": 0.02, "gains": UficGains(tank_max_j=0.05)}
    envs = gym.make_vec("tmskills/Wiping-v0", num_envs=2, vectorization_mode="vector_entry_point", threads=2, **kwargs)
    singles = [gym.make("tmskills/Wiping-v0", **kwargs) for _ in range(2)]
    envs.reset(seed=[0, 1])
    for env, seed in zip(singles, (0, 1)):
        env.reset(seed=seed)
        env.unwrapped._solo = False  # the single envs' steps in Python
    refused = 0.0
    for k in range(8):
        actions = np.zeros((2, 8))
        actions[:, 7] = [0.02, 0.01 * (k % 3)]
        obs, reward, _, _, infos = envs.step(actions)
        for i, env in enumerate(singles):
            o, r, _, _, info = env.step(actions[i])
            np.testing.assert_array_equal(obs[i], o)
            assert reward[i] == r
            _assert_info_equal(infos, i, info)
        refused += infos["energy_refused"].sum()
    assert refused > 0.05 and envs.core.timing["compiled_steps"] == 16
    assert refused == pytest.approx(sum(e.unwrapped.controller.energy_refused_j for e in singles), rel=1e-12)
    envs.close()


@pytest.mark.parametrize("surface, noise", [("planar", 0.0), ("inclined", 0.3), ("curved", 0.0)])
def test_the_compiled_step_is_the_python_step(surface, noise):
    """``WipingEnv.step`` (its compiled step, :class:`pool.Solo`) against the same env's step
    in Python (``_step_begin``, ``_advance``, ``_step_end``): pose offsets, force offsets,
    injections, rotation steps (which run in Python), a halt, F/T noise and a dry tank, every
    observation, reward, flag, info value and the stats, bit for bit."""
    from tmskills.envs.wiping import WipingEnv
    from tmskills.skills.planner import line_across_centre

    skill = line_across_centre(surface)
    fast, slow = (WipingEnv(surface, ft_noise_n=noise) for _ in range(2))
    for env in (fast, slow):
        env.reset(seed=4, options={"skill": skill, "tank_energy_j": 0.05})
    rng = np.random.default_rng(2)
    for step in range(40):
        a = np.zeros(8)
        a[:3] = rng.uniform(-1e-3, 1e-3, 3) if step % 3 else 0.0
        a[3:6] = rng.uniform(-0.01, 0.01, 3) if step in (30, 31) else 0.0
        a[6], a[7] = rng.uniform(-3, 3), rng.uniform(0, 0.002) if step % 4 else 0.0
        if step == 25:
            fast.halt()
            slow.halt()
        got = fast.step(a)
        want = slow._step_end(*slow._advance(*slow._step_begin(a)[:3], slow._force_buf, float(np.clip(a[7], 0, 1))))
        np.testing.assert_array_equal(got[0], want[0])
        assert got[1:4] == want[1:4] and got[4] == want[4], step
        assert fast.last_stats == slow.last_stats
        assert fast._time_s() == slow._time_s()
        if got[2] or got[3]:
            break
    assert fast._solo and fast._solo.steps >= 30


def test_the_steady_single_step_follows_noise_switched_on_mid_episode():
    """``Solo`` skips setting up its row while nothing it copied has changed: F/T noise switched
    on mid-episode (drawn in Python each step) is seen, and drawn as the Python step draws it."""
    from tmskills.envs.wiping import WipingEnv
    from tmskills.skills.planner import line_across_centre

    skill = line_across_centre("planar")
    fast, slow = WipingEnv("planar"), WipingEnv("planar")
    for env in (fast, slow):
        env.reset(seed=1, options={"skill": skill})
    for step in range(12):
        if step == 6:
            fast.ft_noise_n = slow.ft_noise_n = 0.5
        a = np.zeros(8)
        got = fast.step(a)
        want = slow._step_end(*slow._advance(*slow._step_begin(a)[:3], slow._force_buf, 0.0))
        np.testing.assert_array_equal(got[0], want[0])
        assert got[1:5] == want[1:5], step
    assert fast._solo.steps == 12


def test_a_compiled_steps_stats_follow_a_reset():
    """The stats of a compiled step are built from the step count: after an episode of one
    step and a reset, the next step's stats are there (not the reset's None)."""
    from tmskills.envs.wiping import WipingEnv

    env = WipingEnv()
    for _ in range(2):
        env.reset(seed=0)
        env.step(np.zeros(8))
        assert env.last_stats is not None and env.last_stats.steps == env.substeps


def test_advance_periods_after_a_halt_records_the_halt_as_period_by_period():
    """advance_periods' bookkeeping said once for its periods: the halt's time, the count, the
    desired pose and the stats are those of advance period by period."""
    from tmskills.envs.wiping import WipingEnv

    one, twin = WipingEnv(), WipingEnv()
    for env in (one, twin):
        env.reset(seed=1)
        env.step(np.zeros(8))
        env.halt()
    n = one.substeps * 4
    ref = (np.repeat(one._ref_pos[:1], n, 0), np.repeat(one._ref_quat[:1], n, 0), np.zeros((n, 6)), np.full(n, 5.0))
    stats, _, _ = one.advance_periods(*ref, 4)
    twin_stats = [twin.advance(*(r[k * 10 : (k + 1) * 10] for r in ref))[0] for k in range(4)]
    assert stats == twin_stats and one.last_stats == twin.last_stats
    assert one._halted_at_s == twin._halted_at_s == pytest.approx(0.02)
    assert one._time_s() == twin._time_s()
    np.testing.assert_array_equal(one._get_obs(), twin._get_obs())


@pytest.mark.parametrize("env_id", ["tmskills/WipeDirt-v1", "tmskills/TankSchedule-v1"])
def test_the_pools_info_merge_is_gymnasiums_env_by_env(env_id):
    """The pool merges its envs' infos key by key; Gymnasium's _add_info env by env: the same
    keys, arrays, dtypes and masks (an env with fewer keys, a NaN action's, among them)."""
    envs = _pool(env_id, n=4, threads=1)
    envs.reset(seed=0)
    singles = [gym.make(env_id, **KWARGS[env_id]) for _ in range(4)]
    full = [(i, e.reset(seed=i)[1]) for i, e in enumerate(singles)]
    for i, e in enumerate(singles[:2]):  # infos of a step, beside those of a reset
        full[i] = (i, e.step(e.action_space.sample() * 0)[4])
    mixed = full[:3] + [(3, {"fault": pool.NAN_ACTION, "unstable": True})]
    for pairs in (full, mixed):  # every env alike (one column per key), and not
        merged, reference = envs._merge_infos({}, pairs), {}
        for i, info in pairs:
            reference = gym.vector.VectorEnv._add_info(envs, reference, info, i)
        assert merged.keys() == reference.keys()
        for key, want in reference.items():
            got = merged[key]
            assert got.dtype == want.dtype and got.shape == want.shape, key
            assert all(np.array_equal(g, w) if isinstance(w, np.ndarray) else g == w for g, w in zip(got, want)), key
    envs.close()


def test_a_new_process_loads_the_compiled_steps_from_numbas_cache():
    """The pool's lane and advance_periods' call come from numba's disk cache in a new process
    (they were compiled afresh in every process while they held a dispatcher in their closure,
    whose cache key changes from process to process: seconds on every first step)."""
    import subprocess
    import sys

    code = (
        "import numpy as np; from tmskills.envs import periods, pool; from tmskills.tasks import WipeDirtEnv; "
        "from tmskills.envs.wiping import WipingEnv; e = WipeDirtEnv(); e.reset(seed=0); "
        "e.step(np.zeros(3, np.float32)); w = WipingEnv(); w.reset(seed=0); w.step(np.zeros(8)); "
        "print(sum(periods.run_periods.stats.cache_misses.values()) + "
        "sum(pool.run_lane.stats.cache_misses.values()))"
    )
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True) for _ in range(2)]
    assert runs[1].stdout.split()[-1] == "0", runs[1].stdout


def test_the_compiled_square_is_pythons():
    """Python's ``x ** 2`` (the reward's force term) is the C library's pow, which differs from
    x * x in the last bit now and then: the compiled step calls that pow."""
    x = np.random.default_rng(0).uniform(-30, 30, 20000)
    assert any(v**2 != v * v for v in x.tolist()), "no case where pow and x * x differ"
    assert all(pool._call_pow(pool.C_FUNCTIONS, v) == v**2 for v in x.tolist())


def test_the_sb3_adapter_equals_sb3s_dummy_vec_env():
    """SB3 semantics (auto-reset in the step, terminal_observation, TimeLimit.truncated) and the
    same numbers as its own DummyVecEnv over the same factories."""
    vec_env = pytest.importorskip("stable_baselines3.common.vec_env")
    env_id = "tmskills/TankSchedule-v1"
    fns = [lambda: gym.make(env_id, **KWARGS[env_id])] * 3
    pooled, dummy = pool_vec_env(fns, threads=2), vec_env.DummyVecEnv(fns)
    for venv in (pooled, dummy):
        venv.seed(5)
    np.testing.assert_array_equal(pooled.reset(), dummy.reset())
    ends = 0
    for actions in _actions(pooled.action_space, 20, 3, env_id):
        a, b = pooled.step(actions), dummy.step(actions)
        for x, y in zip(a[:3], b[:3]):
            np.testing.assert_array_equal(x, y)
        for ia, ib in zip(a[3], b[3]):
            assert ia["TimeLimit.truncated"] == ib["TimeLimit.truncated"]
            assert ia["tank_energy"] == ib["tank_energy"]
            assert ("terminal_observation" in ia) == ("terminal_observation" in ib)
            if "terminal_observation" in ia:
                np.testing.assert_array_equal(ia["terminal_observation"], ib["terminal_observation"])
                ends += 1
    assert ends >= 3
    pooled.close()
    pooled.close()  # closing twice is harmless
    with pytest.raises(ClosedEnvironmentError, match="closed pool"):
        pooled.step(np.zeros((3, 1), np.float32))
    dummy.close()


@pytest.mark.parametrize("latency", [None, (0, 2)])
def test_the_tank_tasks_compiled_step_is_its_python_step(latency):
    """TankSchedule-v1's whole step compiled on the lanes (its injection map, scoring, reward
    terms, ends and observation beside its simulator's step): every number and every info key,
    dtype and mask as single envs' Python steps batched by Gymnasium's _add_info, and all of it
    per env through the SB3 adapter. An action still waiting in a latency queue (and the step
    that follows a reset into one) runs the Python step instead, with the same bits."""
    env_id = "tmskills/TankSchedule-v1"
    kwargs = {**KWARGS[env_id], "max_episode_steps": 12}
    if latency:
        kwargs["latency_range_steps"] = latency
    envs = _pool(env_id, n=4, threads=2, **kwargs)
    singles = [gym.make(env_id, **kwargs) for _ in range(4)]
    seeds = [2, 5, 7, 9]
    envs.reset(seed=seeds)
    for env, seed in zip(singles, seeds):
        env.reset(seed=seed)
    restart, compiled_steps, all_compiled = [False] * 4, 0, 0
    for actions in _actions(envs.single_action_space, 30, 4, env_id):
        obs, reward, terminated, truncated, infos = envs.step(actions)
        compiled_steps += len(envs.core.task_compiled)
        reference: dict = {}
        for i, env in enumerate(singles):
            if restart[i]:
                o, info = env.reset()
                r, te, tr = 0.0, False, False
            else:
                o, r, te, tr, info = env.step(actions[i])
            np.testing.assert_array_equal(obs[i], o)
            assert obs[i].tobytes() == o.tobytes() and (reward[i], terminated[i], truncated[i]) == (r, te, tr)
            reference = gym.vector.VectorEnv._add_info(envs, reference, info, i)
            restart[i] = te or tr
        all_compiled += len(envs.core.task_compiled) == 4
        assert infos.keys() == reference.keys()
        for key, want in reference.items():
            got = infos[key]
            assert got.dtype == want.dtype and got.shape == want.shape, key
            assert all(g == w for g, w in zip(got, want)), key
    assert compiled_steps > (40 if latency else 80) and (all_compiled > 0) == (latency is None)
    envs.close()


def _assert_same_sb3_step(pooled_step, dummy_step) -> int:
    """One SB3 ``VecEnv.step`` of the pool's adapter and of DummyVecEnv: observations, rewards
    and dones the same to the byte, each env's info dict the same key by key and type by type.
    Returns how many envs ended (a terminal observation in their info)."""
    for x, y in zip(pooled_step[:3], dummy_step[:3]):
        assert x.tobytes() == y.tobytes()
    ends = 0
    for ia, ib in zip(pooled_step[3], dummy_step[3]):
        assert ia.keys() == ib.keys()
        ends += "terminal_observation" in ib
        for key, value in ib.items():
            if isinstance(value, np.ndarray):
                np.testing.assert_array_equal(ia[key], value)
            else:
                assert ia[key] == value and type(ia[key]) is type(value), key
    return ends


def test_the_sb3_adapters_compiled_tank_steps_are_dummy_vec_envs():
    """The SB3 adapter over compiled TankSchedule-v1 steps: each env's info dict is the one its
    own step gives under SB3's DummyVecEnv, key by key and type by type."""
    vec_env = pytest.importorskip("stable_baselines3.common.vec_env")
    env_id = "tmskills/TankSchedule-v1"
    fns = [lambda: gym.make(env_id, **KWARGS[env_id])] * 2
    pooled, dummy = pool_vec_env(fns, threads=2), vec_env.DummyVecEnv(fns)
    for venv in (pooled, dummy):
        venv.seed(3)
    pooled.reset(), dummy.reset()
    compiled = 0
    for actions in _actions(pooled.action_space, 12, 2, env_id):
        a, b = pooled.step(actions), dummy.step(actions)
        compiled += len(pooled.core.task_compiled)
        _assert_same_sb3_step(a, b)
    assert compiled >= 18
    pooled.close()
    dummy.close()


def test_the_dirt_tasks_compiled_period_loop_cleans_as_its_python_step():
    """WipeDirt-v1 in the pool sums its ten periods and cleans under the pad in one compiled
    call (dirt_grid.clean_periods): while it wipes, the same dirt, rewards and infos to the bit
    as single envs' Python loop over PeriodStats."""
    env_id = "tmskills/WipeDirt-v1"
    envs = _pool(env_id, n=2, threads=2, max_episode_steps=60)
    singles = [gym.make(env_id, **{**KWARGS[env_id], "max_episode_steps": 60}) for _ in range(2)]
    envs.reset(seed=[4, 6])
    for env, seed in zip(singles, (4, 6)):
        env.reset(seed=seed)
    rng = np.random.default_rng(1)
    cleaned = 0.0
    for _ in range(40):
        actions = np.stack([[rng.uniform(-1, 1), rng.uniform(-1, 1), 0.0] for _ in range(2)]).astype(np.float32)
        obs, reward, terminated, truncated, infos = envs.step(actions)
        for i, env in enumerate(singles):
            o, r, te, tr, info = env.step(actions[i])
            assert obs[i].tobytes() == o.tobytes() and (reward[i], terminated[i], truncated[i]) == (r, te, tr)
            _assert_info_equal(infos, i, info)
            np.testing.assert_array_equal(envs.envs[i].unwrapped.dirt, env.unwrapped.dirt)
            assert not (te or tr)
        cleaned += infos["newly_cleaned_cm2"].sum()
    assert cleaned > 1.0, "nothing was cleaned: the compiled cleaning went untested"
    envs.close()


def test_a_fault_ends_only_its_envs_episode_and_the_autoreset_starts_the_next():
    """Env 1's arm given an impossible joint speed: its step ends on the fault, the others step
    on as their single twins do; the next step resets env 1. A NaN action ends env 2's episode
    as a fault without stepping it."""
    env_id = "tmskills/Wiping-v0"
    envs = _pool(env_id, threads=2)
    twin = gym.make(env_id, **KWARGS[env_id])
    envs.reset(seed=[0, 1, 2])
    twin.reset(seed=0)
    envs.envs[1].unwrapped.data.qvel[0] = 50.0
    actions = np.zeros((3, 8))
    actions[2, 7] = np.nan
    obs, reward, terminated, truncated, infos = envs.step(actions)
    assert list(terminated) == [False, True, True] and not truncated.any()
    assert infos["fault"][1] == "a joint moved faster than the Panda's velocity limit"
    assert infos["fault"][2] == NAN_ACTION and reward[2] == 0.0 and reward[1] == -100.0
    o, r, *_ = twin.step(actions[0])
    np.testing.assert_array_equal(obs[0], o)
    obs, reward, terminated, _, infos = envs.step(np.zeros((3, 8)))
    assert list(reward[1:]) == [0.0, 0.0] and not terminated.any()  # reset
    assert infos["time_s"][1] == 0.0 and infos["time_s"][0] == pytest.approx(0.02)
    envs.close()


@pytest.mark.parametrize(
    "actions, match",
    [
        (np.zeros((3, 7)), "env 0's action must be real numbers of shape \\(8,\\)"),
        (np.zeros((2, 8)), "env 0's action"),
        ([np.zeros(8), np.zeros(8), np.zeros(3)], "env 2's action"),
        (np.full((3, 8), "0"), "env 0's action .* got <U1"),
    ],
)
def test_a_bad_action_batch_is_one_value_error_naming_the_env(actions, match):
    envs = _pool("tmskills/Wiping-v0", threads=1)
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        envs.step(actions)
    envs.step(np.zeros((3, 8)))  # nothing was stepped: the pool goes on
    envs.close()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"num_envs": 0}, "num_envs must be in \\[1, 4096\\], got 0"),
        ({"num_envs": -2}, "num_envs must be in"),
        ({"num_envs": MAX_ENVS + 1}, "num_envs must be in"),
        ({"num_envs": 2.5}, "num_envs must be a whole number"),
        ({"num_envs": 2, "threads": 0}, "threads must be >= 1, got 0"),
        ({"num_envs": 2, "threads": -1}, "threads must be >= 1"),
    ],
)
def test_counts_are_refused_in_one_line(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make_vec("tmskills/Wiping-v0", vectorization_mode="vector_entry_point", **kwargs)


def test_closing_twice_and_stepping_after_close():
    envs = _pool("tmskills/Wiping-v0", n=2)
    envs.reset(seed=0)
    envs.close()
    envs.close()
    with pytest.raises(ClosedEnvironmentError, match="closed pool"):
        envs.step(np.zeros((2, 8)))


def test_a_wrapper_the_pool_would_skip_is_refused():
    from gymnasium.wrappers import ClipAction

    with pytest.raises(ValueError, match="ClipAction would be skipped"):
        PoolVectorEnv([lambda: ClipAction(gym.make("tmskills/Wiping-v0"))] * 2)


def test_ctrl_c_during_a_pooled_step_leaves_no_thread_running():
    """KeyboardInterrupt raised in the main thread while the lanes run: the step raises it, the
    pool closes, and no lane thread is left."""
    before = set(threading.enumerate())  # lanes of other tests' pools not yet collected are not this pool's
    envs = _pool("tmskills/WipeDirt-v1", n=4, threads=2)
    envs.reset(seed=0)
    lanes = [t for t in threading.enumerate() if t.name.startswith("tmskills-env") and t not in before]
    assert lanes
    original = pool.run_lane

    def interrupted(*args):
        _thread.interrupt_main()
        return original(*args)

    pool.run_lane = interrupted
    # A shell's background job starts with SIGINT ignored, and interrupt_main() then does nothing:
    # Python's own handler, as in an interactive session, for the length of the test.
    handler = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            for _ in range(3):
                envs.step(np.zeros((4, 3), np.float32))
    finally:
        pool.run_lane = original
        signal.signal(signal.SIGINT, handler)
    assert envs.closed
    assert not any(t.is_alive() for t in lanes)
    with pytest.raises(ClosedEnvironmentError):
        envs.step(np.zeros((4, 3), np.float32))


# ------------------------------------------------------------------ the steady step
# No F/T noise (drawn in Python each step), episodes long enough for runs of steady steps.
STEADY = {
    "tmskills/Wiping-v0": {"max_episode_steps": 12},
    "tmskills/TankSchedule-v1": {"max_episode_steps": 14, "n_skills": 3},
}


def _steady_run(env_id, mode, kwargs, n_steps, seeds=(3, 8, 11)):
    """The pool (two lanes) and single envs stepped alike: every observation, reward and end
    flag bit for bit, every step's infos Gymnasium's merge of the single envs' infos (keys,
    dtypes, values). Returns the pool (open), the episodes ended and the lazy infos seen."""
    n = len(seeds)
    envs = gym.make_vec(
        env_id, num_envs=n, vectorization_mode="vector_entry_point", threads=2, autoreset_mode=mode, **kwargs
    )
    singles = [gym.make(env_id, **kwargs) for _ in range(n)]
    envs.reset(seed=list(seeds))
    for env, seed in zip(singles, seeds):
        env.reset(seed=seed)
    restart, ends, lazy = [False] * n, 0, 0
    for actions in _actions(envs.single_action_space, n_steps, n, env_id):
        obs, reward, terminated, truncated, infos = envs.step(actions)
        lazy += isinstance(infos, LazyInfos)
        reference: dict = {}
        for i, env in enumerate(singles):
            if restart[i]:
                o, info = env.reset()
                r, te, tr = 0.0, False, False
            else:
                o, r, te, tr, info = env.step(actions[i])
                if mode == AutoresetMode.SAME_STEP and (te or tr):
                    reference = gym.vector.VectorEnv._add_info(envs, reference, {"final_obs": o, "final_info": info}, i)
                    o, info = env.reset()
            reference = gym.vector.VectorEnv._add_info(envs, reference, info, i)
            np.testing.assert_array_equal(obs[i], o)
            assert (reward[i], terminated[i], truncated[i]) == (r, te, tr)
            restart[i] = (te or tr) and mode == AutoresetMode.NEXT_STEP
            ends += te or tr
        assert set(infos) == set(reference)
        for key, want in reference.items():
            if key in ("final_obs", "final_info"):
                continue
            got = infos[key]
            assert got.dtype == want.dtype and got.shape == want.shape, key
            assert all(g == w or (g != g and w != w) for g, w in zip(got.tolist(), want.tolist())), key
    return envs, ends, lazy


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("env_id", list(STEADY))
def test_the_steady_step_and_its_lazy_infos_equal_single_envs(env_id, mode):
    """Noise-free envs, most steps taken by PoolCore.step_steady with their infos lazy: the
    same as single envs (_steady_run), across the autoreset of either mode."""
    envs, ends, lazy = _steady_run(env_id, mode, STEADY[env_id], 34)
    assert ends >= 3, "no episode ended: the autoreset went untested"
    assert envs.core.timing["steady_steps"] > 20 and lazy > 20
    envs.close()


def test_a_false_alarm_of_the_depth_check_keeps_the_task_step_compiled(monkeypatch):
    """TankSchedule-v1 with the compiled depth check's height bound a metre too high (as a
    surface whose bound is loose would have it): the check cannot rule out a pad inside the
    surface, the depth measured in Python rules it out, and the task's half then runs compiled
    in the steady step, with the single envs' bits."""
    calls: list = []
    original, bound = pool.PoolCore._false_alarm_task_end, faults.height_bound

    def counted(self, i):
        calls.append(i)
        return original(self, i)

    monkeypatch.setattr(pool.PoolCore, "_false_alarm_task_end", counted)
    monkeypatch.setattr(faults, "height_bound", lambda surface, cell_m: bound(surface, cell_m) + 1.0)
    env_id = "tmskills/TankSchedule-v1"
    envs, _, lazy = _steady_run(env_id, AutoresetMode.NEXT_STEP, STEADY[env_id], 30)
    assert len(calls) >= 30 and lazy > 20
    envs.close()


def test_a_change_between_steady_steps_sends_the_env_through_the_full_step():
    """What the steady step's check must see, each against a single twin: one env reset by
    hand, the surface placed anew, a rotation step, a NaN action and F/T noise switched on
    send every env through the full step; a fault, which arises in the physics, the steady
    step sees to itself (and the autoreset after it is a full step)."""
    env_id = "tmskills/Wiping-v0"
    kwargs = {"max_episode_steps": 200}
    envs = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point", threads=2, **kwargs)
    singles = [gym.make(env_id, **kwargs) for _ in range(3)]
    envs.reset(seed=[0, 1, 2])
    for env, seed in zip(singles, (0, 1, 2)):
        env.reset(seed=seed)

    def both(change):
        change(envs.envs)
        change(singles)

    changes = {
        3: lambda es: es[1].reset(seed=5),
        6: lambda es: es[2].unwrapped.place_surface(shift_m=0.002),
        9: lambda es: es[1].unwrapped.data.qvel.__setitem__(0, 50.0),
        19: lambda es: setattr(es[2].unwrapped, "ft_noise_n", 0.3),
        21: lambda es: setattr(es[2].unwrapped, "ft_noise_n", 0.0),
    }
    restart = [False] * 3
    for step in range(27):
        if step in changes:
            both(changes[step])
            if step == 3:  # the vector env's autoreset flags do not know of env 1's reset
                envs._autoreset_envs[1] = False
        actions = np.zeros((3, 8))
        actions[:, 7] = 0.01
        if step == 14:
            actions[0, 7] = np.nan
        if step == 24:
            actions[2, 3] = 0.001  # a rotation step: its offset keeps env 2's steps in Python
        steady_before = envs.core.timing["steady_steps"]
        obs, reward, terminated, truncated, infos = envs.step(actions)
        took_steady = envs.core.timing["steady_steps"] > steady_before
        if step == 9:
            assert terminated[1] and infos["fault"][1] == "a joint moved faster than the Panda's velocity limit"
        # A fault arises in the physics: the steady step itself sees to it (step 9); a step
        # after an autoreset, or after an env was last stepped otherwise, sets up its row.
        assert took_steady == (step not in (0, 3, 6, 10, 11, 14, 15, 16, 19, 20, 21, 24, 25, 26)), step
        for i, env in enumerate(singles):
            if restart[i]:
                o, info = env.reset()
                r, te, tr = 0.0, False, False
            elif step == 14 and i == 0:
                o, r, te, tr, info = obs[0], 0.0, True, False, {"fault": NAN_ACTION, "unstable": True}
                env.unwrapped._guard.ended()
            else:
                o, r, te, tr, info = env.step(actions[i])
            np.testing.assert_array_equal(obs[i], o)
            assert (reward[i], terminated[i], truncated[i]) == (r, te, tr), (step, i)
            _assert_info_equal(infos, i, info)
            restart[i] = te or tr
    envs.close()


@pytest.mark.parametrize("env_id", list(STEADY))
def test_the_sb3_adapters_steady_steps_are_dummy_vec_envs(env_id):
    """The SB3 adapter over steady steps (noise-free envs): each env's observation, reward,
    done and info dict (key by key, type by type) those of SB3's DummyVecEnv, across resets."""
    vec_env = pytest.importorskip("stable_baselines3.common.vec_env")
    fns = [lambda: gym.make(env_id, **STEADY[env_id])] * 3
    pooled, dummy = pool_vec_env(fns, threads=2), vec_env.DummyVecEnv(fns)
    for venv in (pooled, dummy):
        venv.seed(4)
    pooled.reset(), dummy.reset()
    ends = 0
    for actions in _actions(pooled.action_space, 30, 3, env_id):
        a, b = pooled.step(actions), dummy.step(actions)
        ends += _assert_same_sb3_step(a, b)
    assert ends >= 3 and pooled.core.timing["steady_steps"] > 15
    pooled.close()
    dummy.close()


@pytest.mark.parametrize("dtype", [np.float16, np.longdouble, np.dtype(">f8"), np.int64, np.float32])
def test_the_steady_step_takes_any_real_action_dtype_as_numpy_casts_it(dtype):
    """Actions of any real dtype (half floats, another byte order, integers): the steady step's
    results are those of the same actions as float64, bit for bit."""
    env_id = "tmskills/TankSchedule-v1"
    pools = [
        gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point", threads=2, **STEADY[env_id])
        for _ in range(2)
    ]
    for envs in pools:
        envs.reset(seed=[1, 2])
    for step, actions in enumerate(_actions(pools[0].single_action_space, 8, 2, env_id)):
        a = (actions * 4).astype(dtype)
        got, want = pools[0].step(a), pools[1].step(a.astype(np.float64))
        for x, y in zip(got[:4], want[:4]):
            assert x.tobytes() == y.tobytes(), step
    assert pools[0].core.timing["steady_steps"] >= 6
    for envs in pools:
        envs.close()
