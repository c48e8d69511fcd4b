"""Training: the gymnasium env over the simulator, ARMOR's two stages and the baselines.

``import training`` registers ``armor/GoalReach-v0``.
"""

from gymnasium.envs.registration import register, registry

if "armor/GoalReach-v0" not in registry:
    register(id="armor/GoalReach-v0", entry_point="training.env:GoalReachEnv")
