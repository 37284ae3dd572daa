"""RL agents (Stable-Baselines3, PyTorch): residual RL on top of a base controller and pure RL.

Imports everything below it (environment, controllers); nothing below imports it.

``import agents`` registers the agents' Gymnasium ids, ``FaraAT2Residual-v0`` and
``FaraAT2Pure-v0`` (``agents.config.MODES``); ``gym.make("agents:FaraAT2Residual-v0")`` and
the RL Zoo's ``--gym-packages agents`` work without a prior import. The entry points are
strings, so registering imports neither ``agents.envs`` nor torch or SB3: Gymnasium imports
``agents.envs`` when such an env is made.
"""

from gymnasium.envs.registration import register, registry

from agents.config import MODES

# One entry point of agents.envs per mode of MODES.
_ENTRY_POINTS = {"residual": "agents.envs:make_residual", "pure": "agents.envs:make_pure"}

for _mode, _id in MODES.items():
    if _id not in registry:
        register(id=_id, entry_point=_ENTRY_POINTS[_mode])
