"""Run every controller (and the vector env and the residual env) for 60 steps and print
the final observations as JSON: run by test_settings.py under each documented setting."""
import json, sys, warnings
import numpy as np
import controllers
from fara_gym.env import FaraAT2Env
from fara_gym.vector_env import FaraAT2VectorEnv
out = {}
for name in [*controllers.METHODS, "SMC"]:
    env = FaraAT2Env(episode_length_s=0.1, reference="random")
    pol = (controllers.ConventionalSMC.from_env(env, observers=("observer1", "observer2", "observer3"))
           if name == "SMC" else controllers.METHODS[name].from_env(env))
    obs, _ = env.reset(seed=3)
    for _ in range(60):
        a, _ = pol.predict(obs)
        obs, *_ = env.step(a)
    out[name] = obs.tolist()
    env.close()
venv = FaraAT2VectorEnv(2, arm_options=[{}, {"payload_mass": 2.0}])
pol = controllers.METHODS["A4"].from_env(venv)
obs, _ = venv.reset(seed=5)
for _ in range(60):
    a, _ = pol.predict(obs)
    obs, *_ = venv.step(a)
out["vector A4"] = obs.tolist()
venv.close()
try:
    import gymnasium as gym, agents.envs  # noqa: F401
    env = gym.make("FaraAT2Residual-v0", scenario="paper", episode_length_s=0.2, active_after_s=0.0)
    obs, _ = env.reset(seed=1)
    for _ in range(5):
        obs, *_ = env.step(np.full(3, 0.1))
    out["residual"] = np.asarray(obs, float).tolist()
    env.close()
except ImportError:
    pass
print(json.dumps(out))
