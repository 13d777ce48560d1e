"""tmskills: tactile-morph skills -- energy-tank force-impedance control meets learned energy budgets."""

import gymnasium

__version__ = "0.1.0"

# The simulator (bring your own reward) and the learning tasks built on it (tmskills.tasks).
# Entry points are strings: nothing heavy is imported until an environment is made.
_ENVS = {
    # 30 s at 100 Hz, WipingEnv's default max_episode_s.
    "tmskills/Wiping-v0": ("tmskills.envs.wiping:WipingEnv", 3000),
    # 15 s at 10 Hz (tmskills.tasks.wipe_dirt.EPISODE_S / POLICY_PERIOD_S).
    "tmskills/WipeDirt-v0": ("tmskills.tasks.wipe_dirt:WipeDirtEnv", 150),
    # The longest drawn skill (0.6 s approach + 4.5 s wipe) + 1 s hold at 100 Hz, rounded up.
    "tmskills/TankSchedule-v0": ("tmskills.tasks.tank_schedule:TankScheduleEnv", 700),
}
for _id, (_entry, _steps) in _ENVS.items():
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point=_entry, max_episode_steps=_steps)
