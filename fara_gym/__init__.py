"""fara-gym: the SAMSUNG FARA-AT2 arm of Vo et al. (2025) as a Gymnasium environment.

``import fara_gym`` registers ``FaraAT2-v0``; ``gym.make("fara_gym:FaraAT2-v0")`` works
without the import.

This package is the bottom layer (the env core: ``env``, ``vector_env``, ``batch``,
``model``, ``kernels``, ``sim``, ``spaces``, ``plants``, ``protocols``, ``validation`` — the
one module of input checks every layer uses) and, in ``experiments``, the episode loop,
metrics and result files the layers above share; ``fara_gym.layers.LAYERS`` is the table
of who may import whom (tests/fara_gym/test_layers.py enforces it).
"""

from gymnasium.envs.registration import register, registry

from fara_gym.model import ArmParameters, RobotModel
from fara_gym.spaces import OBS, OBS_DIM, action_to_torque, torque_to_action

__all__ = ["ArmParameters", "RobotModel", "OBS", "OBS_DIM", "action_to_torque",
           "torque_to_action", "FaraAT2Env", "FaraAT2VectorEnv"]
__version__ = "0.1.0"

EPISODE_STEPS = 30_000  # 30 s at the paper's 1 ms step
EPISODE_S = 30.0

if "FaraAT2-v0" not in registry:
    # The 30 s episode is the env's own `episode_length_s`, not a TimeLimit: a TimeLimit
    # would silently win over `gym.make(..., episode_length_s=31)`. `max_episode_steps=n`
    # still adds one (and so can only shorten an episode).
    register(id="FaraAT2-v0", entry_point="fara_gym.env:FaraAT2Env",
             vector_entry_point="fara_gym.vector_env:FaraAT2VectorEnv",
             kwargs={"episode_length_s": EPISODE_S})


def __getattr__(name: str):
    # The env pulls in PyBullet; keep `import fara_gym` (and the controllers, which use
    # only the model) free of it until the env is asked for.
    if name == "FaraAT2Env":
        from fara_gym.env import FaraAT2Env
        return FaraAT2Env
    if name == "FaraAT2VectorEnv":
        from fara_gym.vector_env import FaraAT2VectorEnv
        return FaraAT2VectorEnv
    raise AttributeError(name)
