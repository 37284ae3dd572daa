"""``FaraAT2VectorEnv(episode_options=...)``: a new episode drawn per arm at each reset
(plant, nominal model, disturbance, reference, start), against a fresh ``FaraAT2Env`` built
for each episode with the drawn options and reset with the drawn seed."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest
from gymnasium.utils import seeding

from fara_gym.env import FaraAT2Env
from fara_gym.vector_env import FaraAT2VectorEnv

BASE = {"episode_length_s": 0.02}  # 20 steps: many episodes in a short test


def draw(i, rng):
    """A generic episode hook (not the training distribution of agents.suites): every
    option it draws changes the plant or the episode, the payload reloads the body."""
    options = {"payload_mass": float(rng.choice([0.0, 4.0, 9.0])),
               "mismatch": float(rng.choice([0.1, 0.35])),
               "disturbance_scale": float(rng.uniform(0.5, 1.5)),
               "reference": str(rng.choice(["paper", "random"])),
               "initial_position_noise": 0.1}
    return options, int(rng.integers(1000))


@pytest.mark.parametrize("seed", [0, 11])
def test_each_arm_runs_the_episodes_of_fresh_envs_bit_for_bit(seed):
    n, steps = 3, 150
    actions = np.random.default_rng(seed).uniform(-0.05, 0.05, size=(steps, n, 3))
    venv = FaraAT2VectorEnv(num_envs=n, autoreset_mode="SameStep", episode_options=draw, **BASE)
    assert venv.redraws_arms
    obs, _ = venv.reset(seed=seed)
    rec, rewards, finals, plants = [obs], [], [], []
    for k in range(steps):
        obs, r, term, trunc, info = venv.step(actions[k])
        rec.append(obs)
        rewards.append(r)
        finals.append(info["final_obs"] if "final_obs" in info else [None] * n)
        plants.append([(a.payload_mass, a.mismatch) for a in venv.arms])
    venv.close()
    rec, rewards = np.array(rec), np.array(rewards)
    for i in range(n):
        rng, _ = seeding.np_random(seed + i)  # what the vector env's reset(seed) gives arm i

        def new_episode():
            options, s = draw(i, rng)
            env = FaraAT2Env(**BASE, **options)
            return env, env.reset(seed=s)[0], (options["payload_mass"], options["mismatch"])

        env, o, plant = new_episode()
        seen = {plant}
        np.testing.assert_array_equal(rec[0, i], o)
        for k in range(steps):
            o, r, term, trunc, _ = env.step(actions[k, i])
            assert r == rewards[k, i], (i, k)
            if term or trunc:
                np.testing.assert_array_equal(finals[k][i], o)
                env.close()
                env, o, plant = new_episode()
                seen.add(plant)
            assert plants[k][i] == plant
            np.testing.assert_array_equal(rec[k + 1, i], o, err_msg=f"arm {i} step {k}")
        env.close()
        # Several episodes, on different plants and nominal models (7 per arm).
        assert len({p for p, _ in seen}) >= 2 and len({m for _, m in seen}) == 2, seen


def test_a_reloaded_body_goes_back_to_the_idle_worlds_under_its_new_plant():
    # A closed env's world is handed to the next env built with the same arms: after a
    # payload episode its arm must be filed as the payload's plant, not the one it was
    # built with (else a later env would simulate the wrong arm).
    venv = FaraAT2VectorEnv(num_envs=1, episode_options=lambda i, rng: ({"payload_mass": 9.0}, None))
    venv.reset(seed=0)
    venv.close()
    for payload in (9.0, 0.0):
        env = FaraAT2Env(payload_mass=payload)
        sim = env._sim
        mass = pb.getDynamicsInfo(sim.bodies[0], 2, physicsClientId=sim.client)[0]
        assert mass == env.model.params.mass[2]  # link 3, with the payload or without
        env.close()


def test_a_hook_without_a_seed_draws_the_episode_from_the_arms_generator():
    venv = FaraAT2VectorEnv(num_envs=2, episode_options=lambda i, rng: ({"reference": "random"}, None))
    obs, _ = venv.reset(seed=4)
    venv.close()
    for i in range(2):
        env = FaraAT2Env(reference="random")
        np.testing.assert_array_equal(obs[i], env.reset(seed=4 + i)[0])
        env.close()


@pytest.mark.parametrize("hook, match", [
    (lambda i, rng: {"payload_mass": 1.0}, r"must return \(options mapping, seed"),
    (lambda i, rng: ({"payload_mass": -1.0}, None), "payload_mass"),
    # The field, its value and the one value it may take (the rule for every refusal).
    (lambda i, rng: ({"torque_limit": 500.0}, None),
     r"observation bounds.*torque_limit=\[500\. 500\. 500\.\] \(must stay \[1000\. 1000\. 1000\.\]\)"),
    (lambda i, rng: ({"max_velocity": 10.0}, None), r"observation bounds.*max_velocity=10.0 \(must stay 50.0\)"),
    (lambda i, rng: ({}, -3), "seed"),
    (lambda i, rng: ({}, "7"), "seed"),
    # An option the env does not have: the hook named, not FaraAT2Env's TypeError.
    (lambda i, rng: ({"payload": 1.0}, None), r"episode_options\(0, rng\) options: unknown key\(s\) \['payload'\]"),
    # The vector env renders nothing: an episode asking for a window was taken silently.
    (lambda i, rng: ({"render_mode": "human"}, None), r"unknown key\(s\) \['render_mode'\]"),
])
def test_a_bad_episode_hook_is_refused(hook, match):
    venv = FaraAT2VectorEnv(num_envs=2, episode_options=hook)
    with pytest.raises(ValueError, match=match):
        venv.reset(seed=0)
    venv.close()


def test_episode_options_must_be_callable():
    with pytest.raises(ValueError, match="episode_options must be None or a callable"):
        FaraAT2VectorEnv(num_envs=2, episode_options={"payload_mass": 1.0})


def test_a_plant_reloaded_at_many_resets_is_loaded_from_one_file(monkeypatch):
    # PyBullet keeps an entry per URDF file name it has loaded for as long as the client
    # lives (measured: 7.3 KB per load from a new temporary name, 0 from the same name),
    # so reloading each payload from a fresh temporary file at every reset grew a
    # training run's memory without bound (29 MB per 4 000 reloads).
    import fara_gym.bullet_pool as sim

    loads = []
    real = sim.load_arm
    monkeypatch.setattr(sim, "load_arm", lambda c, path, i=0: loads.append(path) or real(c, path, i))
    payloads = iter([4.0, 9.0] * 4)
    venv = FaraAT2VectorEnv(num_envs=1, autoreset_mode="Disabled",
                            episode_options=lambda i, rng: ({"payload_mass": next(payloads)}, None))
    venv.reset(seed=0)
    for _ in range(7):
        venv.reset(options={"reset_mask": np.ones(1, dtype=bool)})
    venv.close()
    reloads = loads[-8:]  # one body reload per reset (the payload alternates)
    assert len(reloads) == 8 and len(set(reloads)) == 2, reloads


def test_a_refused_episode_leaves_every_arm_as_it_was():
    # The hook's episode for arm 1 is refused after arm 0's was drawn: no arm may have
    # been reset (arm 0 had its new episode, body and generator draw before the refusal),
    # so the env runs on exactly as a twin that never tried that reset.
    fail = [False]

    def hook(i, rng):
        payload = float(rng.choice([0.0, 4.0, 9.0]))
        return {"payload_mass": -1.0 if (fail[0] and i == 1) else payload}, None

    venv, twin = (FaraAT2VectorEnv(num_envs=2, autoreset_mode="Disabled", episode_options=hook,
                                   reference="random", episode_length_s=1.0) for _ in range(2))
    every = np.ones(2, dtype=bool)
    venv.reset(seed=3)
    twin.reset(seed=3)
    fail[0] = True
    with pytest.raises(ValueError, match="payload_mass"):
        venv.reset(options={"reset_mask": every})
    fail[0] = False
    a = np.full((2, 3), 0.01)
    np.testing.assert_array_equal(venv.step(a)[0], twin.step(a)[0])  # still in the first episodes
    assert [arm.payload_mass for arm in venv.arms] == [arm.payload_mass for arm in twin.arms]
    np.testing.assert_array_equal(venv.reset(options={"reset_mask": every})[0],
                                  twin.reset(options={"reset_mask": every})[0])  # same draws
    venv.close()
    twin.close()
