"""Record reference trajectories of ``FaraAT2Env`` (run once on ``main`` at 4f03440, before
the batched core replaced the env's step, with each backend):

    FARA_GYM_BACKEND=numba python tests/data/make_env_reference.py tests/data/env_reference_numba.npz
    FARA_GYM_BACKEND=numpy python tests/data/make_env_reference.py tests/data/env_reference_numpy.npz

``tests/fara_gym/test_vector_env.py`` replays the same cases on the current env and compares every
observation, reward, flag and info field. The cases cover every branch of the step: fixed
actions with clipping, A4 in the loop, a payload (nominal ≠ scaled true model), random
references with initial noise and a seedless reset, disturbance/friction off, analytic
derivatives, truncation by ``episode_length_s``, a velocity divergence and a non-finite state.
"""

from __future__ import annotations

import sys

import numpy as np

CASES = {
    "fixed": dict(options={}, policy="fixed", steps=300, seed=0),
    "a4": dict(options={}, policy="A4", steps=500, seed=0),
    "a4_payload_random": dict(options={"payload_mass": 10.0, "reference": "random",
                                       "initial_position_noise": 0.05},
                              policy="A4", steps=400, seed=3, reset_at=200),
    "variants": dict(options={"disturbance": False, "friction": True, "mismatch": 0.4,
                              "disturbance_scale": 2.0, "reference_derivatives": "analytic",
                              "episode_length_s": 0.1, "w_rate": 0.0, "torque_limit": [800, 900, 700]},
                     policy="A4", steps=250, seed=5),
    "no_friction": dict(options={"friction": False, "disturbance_scale": 0.5}, policy="fixed",
                        steps=150, seed=1),
    "diverge_velocity": dict(options={"max_velocity": 5.0}, policy="full", steps=200, seed=0),
    "diverge_position": dict(options={"max_position": 0.4, "max_velocity": 1e3}, policy="full",
                             steps=200, seed=0),
    "non_finite": dict(options={"torque_limit": 1.79e308, "max_velocity": 1e308,
                                "max_position": 1e308}, policy="alternate", steps=20, seed=0),
}
INFO_ARRAYS = ("tracking_error", "velocity_error", "applied_torque", "disturbance_torque",
               "friction_torque", "lumped_disturbance", "action_clipped")
INFO_SCALARS = ("time", "reward_tracking", "reward_velocity", "reward_torque_rate")


def actions(kind: str, steps: int) -> np.ndarray:
    """The fixed action sequences: seeded noise around gravity-ish torques, some beyond ±1."""
    rng = np.random.default_rng(123)
    if kind == "full":
        return np.ones((steps, 3))
    if kind == "alternate":  # with torque_limit ~1.8e308: PyBullet's state overflows to NaN
        return np.tile([1.0, -1.0, 1.0], (steps, 1))
    a = rng.normal(0.0, 0.4, size=(steps, 3))
    a[::7] *= 4.0  # every 7th step clipped on some joint
    return a


def run_case(env_factory, case: dict) -> dict[str, np.ndarray]:
    """Run ``case`` on ``env_factory(**options)``; autoreset (seedless) after an episode end."""
    from controllers import AFxTSMC, AFxTSMCConfig

    env = env_factory(**case["options"])
    # The recording's A4: Table 1 with the ρ_res default of the time (1e-3; issue 11 chose
    # 1e-6 later), so that the recorded numbers stay the reference of the env alone.
    policy = (AFxTSMC.from_env(env, config=AFxTSMCConfig(rho_res=1e-3))
              if case["policy"] == "A4" else None)
    obs, _ = env.reset(seed=case["seed"])
    fixed = actions(case["policy"], case["steps"])
    rec: dict[str, list] = {k: [] for k in ("obs", "reward", "terminated", "truncated", "reason",
                                            *INFO_ARRAYS, *INFO_SCALARS)}
    rec["reset_obs"] = [obs]
    start = np.ones(1, dtype=bool)
    for k in range(case["steps"]):
        if policy is not None:
            a, _ = policy.predict(obs[None], episode_start=start)
            a = a[0]
        else:
            a = fixed[k]
        start = np.zeros(1, dtype=bool)
        obs, r, term, trunc, info = env.step(a)
        rec["obs"].append(obs)
        rec["reward"].append(r)
        rec["terminated"].append(term)
        rec["truncated"].append(trunc)
        rec["reason"].append(info["termination_reason"])
        for key in INFO_ARRAYS + INFO_SCALARS:
            rec[key].append(info[key])
        if term or trunc or k + 1 == case.get("reset_at"):
            obs, _ = env.reset()
            rec["reset_obs"].append(obs)
            start = np.ones(1, dtype=bool)
    env.close()
    return {k: np.asarray(v) for k, v in rec.items()}


def main(path: str) -> None:
    from fara_gym.env import FaraAT2Env

    out = {}
    for name, case in CASES.items():
        for key, value in run_case(FaraAT2Env, case).items():
            out[f"{name}/{key}"] = value
    np.savez_compressed(path, **out)


if __name__ == "__main__":
    main(sys.argv[1])
