"""The Stable-Baselines3 policy interface every controller shares (``controllers/base.py``).

Integration tests run the real PyBullet env in DIRECT mode, with short episodes: nothing
here needs the paper's 30 s.
"""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np
import pytest
try:
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor
except ImportError:  # the rl extra is optional; the tests that need SB3 skip without it
    evaluate_policy = DummyVecEnv = SubprocVecEnv = VecMonitor = None
needs_sb3 = pytest.mark.skipif(DummyVecEnv is None, reason="needs stable_baselines3 (the rl extra)")

import fara_gym  # noqa: F401  (registers FaraAT2-v0)
from controllers import ATDC, FTSMC, NTSMC, AFxTSMC, ComputedTorque
from fara_gym.kernels import HAVE_NUMBA
from fara_gym.model import ArmParameters, RobotModel
from fara_gym.spaces import OBS, OBS_DIM

CONTROLLERS = [FTSMC, NTSMC, ATDC, AFxTSMC, ComputedTorque]
IDS = [cls.__name__ for cls in CONTROLLERS]

# 300 steps (0.3 s) per episode, 3 envs, 6 episodes: every env runs two full episodes, so
# every slot goes through one auto-reset. Measured: 0.3 s (DummyVecEnv) and 0.8 s
# (SubprocVecEnv) of evaluate_policy per controller.
EPISODE_STEPS = 300
N_ENVS = 3
N_EPISODES = 6

# One "fara_gym:" id so that a subprocess imports the package that registers the env; a
# functools.partial of gym.make pickles, as forkserver requires.
make_env = functools.partial(gym.make, "fara_gym:FaraAT2-v0", max_episode_steps=EPISODE_STEPS)


@pytest.fixture(scope="module")
def dummy_vec_env():
    venv = VecMonitor(DummyVecEnv([make_env] * N_ENVS))
    yield venv
    venv.close()


@pytest.fixture(scope="module")
def subproc_vec_env():
    # forkserver (SB3's default on Linux): the workers start from a clean server process
    # instead of forking a pytest process that holds PyBullet clients and torch threads.
    venv = VecMonitor(SubprocVecEnv([make_env] * N_ENVS, start_method="forkserver"))
    yield venv
    venv.close()


@pytest.fixture(scope="module")
def nominal_model() -> RobotModel:
    """The env's nominal model (0.85 × the URDF arm), built without PyBullet."""
    return RobotModel(ArmParameters.from_urdf()).scaled(0.85)


def _check_evaluation(cls, venv) -> None:
    controller = cls.from_env(venv)
    rewards, lengths = evaluate_policy(controller, venv, n_eval_episodes=N_EPISODES,
                                       return_episode_rewards=True)
    # Every episode ran to the time limit: none terminated (diverged) early.
    assert lengths == [EPISODE_STEPS] * N_EPISODES
    assert np.all(np.isfinite(rewards))
    # The paper setup is deterministic, and each slot's second episode starts after an
    # auto-reset with episode_start=True: a correctly reset controller repeats the first
    # episode exactly (measured: all six returns identical, for every controller).
    np.testing.assert_array_equal(rewards, np.full(N_EPISODES, rewards[0]))


@needs_sb3
@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
def test_evaluate_policy_on_dummy_vec_env(cls, dummy_vec_env):
    _check_evaluation(cls, dummy_vec_env)


@pytest.mark.slow  # measured 17 s for the first (the SubprocVecEnv fixture), 1.4-4 s each then on the shared 2-core machine
@needs_sb3
@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
def test_evaluate_policy_on_subproc_vec_env(cls, subproc_vec_env):
    _check_evaluation(cls, subproc_vec_env)


# ---------------------------------------------------------------------- batch == single
# Three envs with different random references, initial positions and episode lengths, so
# that every slot is reset by episode_start at a different step in the middle of the run.
BATCH_LENGTHS = (200, 250, 300)
BATCH_STEPS = 650  # slot 0 resets at 200, 400, 600; slot 1 at 250, 500; slot 2 at 300, 600
BATCH_SEED = 7


def _make_random_env(length: int):
    return gym.make("FaraAT2-v0", reference="random", initial_position_noise=0.05,
                    max_episode_steps=length)


# The numpy backend runs the same laws uncompiled, ~5 s a controller: slow (CI's slow stage).
@pytest.mark.parametrize("backend", [pytest.param("numpy", marks=pytest.mark.slow), pytest.param(
    "numba", marks=pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed"))])
@needs_sb3
@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
def test_batched_run_equals_one_controller_per_env(cls, backend, monkeypatch):
    # The env's models and the controllers read the backend when they are built.
    monkeypatch.setenv("FARA_GYM_BACKEND", backend)
    venv = DummyVecEnv([functools.partial(_make_random_env, n) for n in BATCH_LENGTHS])
    venv.seed(BATCH_SEED)  # env i is reset with seed BATCH_SEED + i, then unseeded
    controller = cls.from_env(venv)
    obs, start = venv.reset(), np.ones(N_ENVS, dtype=bool)
    batch_obs = np.zeros((BATCH_STEPS, N_ENVS, OBS_DIM))
    batch_act = np.zeros((BATCH_STEPS, N_ENVS, 3))
    batch_start = np.zeros((BATCH_STEPS, N_ENVS), dtype=bool)
    for k in range(BATCH_STEPS):
        action, state = controller.predict(obs, episode_start=start)
        assert state is None
        batch_obs[k], batch_act[k], batch_start[k] = obs, action, start
        obs, _, dones, _ = venv.step(action)  # auto-reset: obs is the next episode's first
        start = dones
    venv.close()
    # The resets did happen mid-run, one slot at a time (slots 0 and 2 also together at 600).
    for i, n in enumerate(BATCH_LENGTHS):
        assert np.flatnonzero(batch_start[:, i]).tolist() == list(range(0, BATCH_STEPS, n))

    single_obs = np.zeros_like(batch_obs)
    single_act = np.zeros_like(batch_act)
    for i, n in enumerate(BATCH_LENGTHS):
        env = _make_random_env(n)
        own = cls.from_env(env)
        obs, _ = env.reset(seed=BATCH_SEED + i)
        start = True
        for k in range(BATCH_STEPS):
            action, _ = own.predict(obs, episode_start=np.array([start]))
            assert action.shape == (3,)
            single_obs[k, i], single_act[k, i] = obs, action
            obs, _, terminated, truncated, _ = env.step(action)
            start = terminated or truncated
            if start:
                obs, _ = env.reset()
        env.close()

    if backend == "numba":
        # The compiled model and A4 kernels loop over the batch row by row: bitwise equal
        # (measured).
        np.testing.assert_array_equal(batch_act, single_act)
        np.testing.assert_array_equal(batch_obs, single_obs)
    else:
        # Not bitwise: the numpy model evaluates W and h as one BLAS matrix product over
        # the batch (fara_gym.model, ``phi @ self._cw``, (n, 13) @ (13, 9)), and OpenBLAS
        # sums in a different order for n = 1 than for n = 3, so W, h differ by ~1 ulp
        # between the two runs. Measured over these 650 steps: max |Δaction| 3.3e-16
        # (AFxTSMC; 7e-17 to 1.7e-16 for the others), max |Δobs| 3.3e-13 (in the torque
        # entries, ~300 N·m, i.e. a few ulp). Bounds: 7.5x those. A slot mix-up or a missed
        # reset differs by orders of magnitude more.
        np.testing.assert_allclose(batch_act, single_act, rtol=0, atol=2.5e-15)
        np.testing.assert_allclose(batch_obs, single_obs, rtol=0, atol=2.5e-12)


# ---------------------------------------------------------------------- predict
def _observations(n: int, seed: int = 0) -> np.ndarray:
    """n finite observations (n, 19) within the documented ranges."""
    rng = np.random.default_rng(seed)
    obs = np.empty((n, OBS_DIM))
    obs[:, OBS.q] = rng.uniform(-np.pi, np.pi, (n, 3))
    obs[:, OBS.qd] = rng.uniform(-10.0, 10.0, (n, 3))
    obs[:, OBS.q_ref] = rng.uniform(-1.0, 1.0, (n, 3))
    obs[:, OBS.qd_ref] = rng.uniform(-1.0, 1.0, (n, 3))
    obs[:, OBS.qdd_ref] = rng.uniform(-5.0, 5.0, (n, 3))
    obs[:, OBS.torque] = rng.uniform(-500.0, 500.0, (n, 3))
    obs[:, OBS.time] = rng.uniform(0.0, 30.0, (n, 1))
    return obs


def _controller(cls, nominal_model):
    return cls(nominal_model, 0.001, np.full(3, 1000.0))


@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
def test_predict_accepts_single_and_batch(cls, nominal_model):
    obs = _observations(4)
    action, state = _controller(cls, nominal_model).predict(obs[0])
    assert state is None and action.shape == (3,) and action.dtype == np.float64
    assert np.all(np.isfinite(action))
    for n in (1, 4):
        action, state = _controller(cls, nominal_model).predict(obs[:n])
        assert state is None and action.shape == (n, 3) and action.dtype == np.float64
        assert np.all(np.isfinite(action))


@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
@pytest.mark.parametrize("shape", [(18,), (20,), (2, 3, 19), (3, 18)])
def test_predict_rejects_wrong_shapes(cls, shape, nominal_model):
    with pytest.raises(ValueError, match="shape"):
        _controller(cls, nominal_model).predict(np.zeros(shape))


@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("field", ["q", "qd", "torque", "time"])
def test_predict_rejects_non_finite_observations(cls, bad, field, nominal_model):
    for obs in (_observations(1)[0], _observations(3)):
        obs[..., getattr(OBS, field)] = bad
        with pytest.raises(ValueError, match="NaN or inf"):
            _controller(cls, nominal_model).predict(obs)


# ---------------------------------------------------------------------- internals
INTERNALS = {
    AFxTSMC: ("s", "gain", "d_hat", "u_eq", "u_r"),
    FTSMC: ("s", "u_eq", "u_r"),
    NTSMC: ("s", "u_eq", "u_r"),
    ATDC: ("s", "gain"),
}


@pytest.mark.parametrize("cls", list(INTERNALS), ids=lambda c: c.__name__)
@pytest.mark.parametrize("n", [1, 4])
def test_internals_after_each_call(cls, n, nominal_model):
    controller = _controller(cls, nominal_model)
    first_obs, second_obs = _observations(n, seed=1), _observations(n, seed=2)
    first = None
    for k, obs in enumerate((first_obs, second_obs)):
        action, _ = controller.predict(obs, episode_start=np.full(n, k == 0))
        internals = controller.internals
        for key in INTERNALS[cls]:
            assert internals[key].shape == (n, 3), key
            assert np.all(np.isfinite(internals[key])), key
        # The exposed torque is the action in N·m.
        np.testing.assert_allclose(internals["torque"], action * 1000.0, rtol=1e-15, atol=0)
        if "u_eq" in internals:
            np.testing.assert_array_equal(internals["u_eq"] + internals["u_r"], internals["torque"])
        if first is None:
            first = {key: value.copy() for key, value in internals.items()}
            held = internals
    # What a caller kept from the first call is not overwritten by the second.
    for key, value in first.items():
        np.testing.assert_array_equal(held[key], value, err_msg=key)


def test_adaptive_gains_start_at_their_initial_values(nominal_model):
    # A4's θ̂ used in the first torque is θ(0) = theta0; the internals show it before the
    # update of eq. 19, which is applied after the torque (so it is the value used).
    a4 = _controller(AFxTSMC, nominal_model)
    a4.predict(_observations(2))
    np.testing.assert_array_equal(a4.internals["gain"], np.full((2, 3), a4.config.theta0))
    np.testing.assert_array_equal(a4.internals["d_hat"], np.zeros((2, 3)))  # observer reset


# ---------------------------------------------------------------------- from_env
ENV_KWARGS = {"mismatch": 0.2, "torque_limit": [300.0, 400.0, 500.0]}


def _check_built_from(controller) -> None:
    assert controller.dt == 0.001
    np.testing.assert_array_equal(controller.torque_limit, [300.0, 400.0, 500.0])
    assert controller.nominal_model.scale == pytest.approx(0.8)


@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
def test_from_env_single_env(cls):
    env = gym.make("FaraAT2-v0", **ENV_KWARGS)
    try:
        controller = cls.from_env(env)  # through the TimeLimit/checker wrappers
        _check_built_from(controller)
        obs, _ = env.reset(seed=0)
        action, _ = controller.predict(obs, episode_start=np.array([True]))
        obs, _, terminated, _, info = env.step(action)
        assert not terminated and not info["action_clipped"].any()
    finally:
        env.close()


@needs_sb3
@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
def test_from_env_vec_envs(cls):
    make = functools.partial(gym.make, "FaraAT2-v0", **ENV_KWARGS)
    sb3 = DummyVecEnv([make, make])
    gymnasium_vec = gym.vector.SyncVectorEnv([make, make])
    try:
        for venv in (sb3, gymnasium_vec):
            _check_built_from(cls.from_env(venv))
    finally:
        sb3.close()
        gymnasium_vec.close()


def test_from_env_passes_keyword_arguments():
    from controllers import AFxTSMCConfig
    env = gym.make("FaraAT2-v0")
    try:
        config = AFxTSMCConfig(upsilon_floor=3e-4)
        assert AFxTSMC.from_env(env, config=config).config is config
    finally:
        env.close()
