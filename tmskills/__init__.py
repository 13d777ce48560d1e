"""tmskills: tactile-morph skills -- energy-tank force-impedance control meets learned energy budgets."""

import gymnasium

__version__ = "0.1.0"

if "tmskills/Wiping-v0" not in gymnasium.registry:
    gymnasium.register(id="tmskills/Wiping-v0", entry_point="tmskills.envs.wiping:WipingEnv")
