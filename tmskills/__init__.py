"""tmskills: tactile-morph skills -- energy-tank force-impedance control meets learned energy budgets."""

import gymnasium

__version__ = "0.1.0"

# The simulator (bring your own reward) and the learning tasks built on it (tmskills.tasks).
# Entry points are strings: nothing heavy is imported until an environment is made. Each id
# also has a vector entry point: ``gym.make_vec(id, num_envs=n, vectorization_mode=
# "vector_entry_point")`` steps n copies in a pool, their physics on one thread per core
# (tmskills.envs.pool; ``backend="threads"``: tmskills.envs.vector.ThreadVectorEnv).
# The task ids are -v1 (see their Version History): Gymnasium answers a -v0 with
# ``DeprecatedEnv`` naming -v1.
_ENVS = {
    # 30 s at 100 Hz, WipingEnv's default max_episode_s.
    "tmskills/Wiping-v0": ("tmskills.envs.wiping:WipingEnv", "wiping_v0", 3000),
    # 15 s at 10 Hz (tmskills.tasks.wipe_dirt.EPISODE_S / POLICY_PERIOD_S): the TimeLimit ends it.
    "tmskills/WipeDirt-v1": ("tmskills.tasks.wipe_dirt:WipeDirtEnv", "wipe_dirt_v1", 150),
    # The longest drawn skill (0.6 s approach + 4.5 s wipe) + 1 s hold at 100 Hz, rounded up.
    "tmskills/TankSchedule-v1": ("tmskills.tasks.tank_schedule:TankScheduleEnv", "tank_schedule_v1", 700),
}
for _id, (_entry, _vector, _steps) in _ENVS.items():
    if _id not in gymnasium.registry:
        gymnasium.register(
            id=_id, entry_point=_entry, max_episode_steps=_steps, vector_entry_point=f"tmskills.envs.pool:{_vector}"
        )
