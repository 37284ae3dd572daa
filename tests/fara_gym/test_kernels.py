"""The compiled kernels (numba) give the numbers of the numpy reference paths."""

from __future__ import annotations

import numpy as np
import pytest

from fara_gym import kernels

pytestmark = pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba not installed")


@pytest.fixture
def backend(monkeypatch):
    def use(name):
        monkeypatch.setenv("FARA_GYM_BACKEND", name)
    return use


def test_backend_selection(backend):
    backend("numpy")
    assert kernels.backend() == "numpy"
    backend("numba")
    assert kernels.backend() == "numba"
    backend("gpu")
    with pytest.raises(ValueError, match="FARA_GYM_BACKEND"):
        kernels.backend()


def test_model_kernels_match_numpy(backend):
    from fara_gym.model import RobotModel

    backend("numba")
    fast = RobotModel().scaled(0.85)
    assert fast.backend == "numba"
    rng = np.random.default_rng(3)
    q = rng.uniform(-np.pi, np.pi, size=(200, 3))
    qd = rng.uniform(-10, 10, size=(200, 3))
    w, h = fast.dynamics(q, qd)
    w_ref, h_ref = fast._dynamics_numpy(q, qd)
    # The same 13-term sums in another order: a few ulps of |W| ≲ 10 and |h| ≲ 2e3.
    np.testing.assert_allclose(w, w_ref, rtol=0, atol=1e-13)
    np.testing.assert_allclose(h, h_ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(fast.mass_matrix(q), w_ref, rtol=0, atol=1e-13)
    w1, h1 = fast.dynamics(q[0], qd[0])  # the single-state shape goes through the kernel too
    assert w1.shape == (3, 3) and h1.shape == (3,)
    np.testing.assert_allclose(h1, h_ref[0], rtol=0, atol=1e-10)


def test_cofactor_solve_matches_lapack():
    from fara_gym.model import RobotModel

    rng = np.random.default_rng(4)
    w = RobotModel().mass_matrix(rng.uniform(-np.pi, np.pi, size=(100, 3)))
    rhs = rng.normal(0, 50, size=(100, 3))
    out = np.empty((100, 3))
    kernels.solve3_kernel(w, rhs, out)
    # cond(W) ≲ 15 on this arm: the two solves agree to ~cond·eps·|x|.
    np.testing.assert_allclose(out, np.linalg.solve(w, rhs[..., None])[..., 0], rtol=1e-12, atol=1e-12)


def _closed_loop(backend, name, seconds=3.0):
    from controllers import AFxTSMC
    from fara_gym.env import FaraAT2Env
    from fara_gym.experiments.rollout import rollout

    backend(name)
    env = FaraAT2Env()
    policy = AFxTSMC.from_env(env)
    assert policy.nominal_model.backend == env.model.backend == name
    trace = rollout(env, policy, seconds, internals=("s", "gain", "d_hat"))
    env.close()
    return trace


def test_afxtsmc_kernel_and_env_kernel_reproduce_the_numpy_closed_loop(backend):
    fast = _closed_loop(backend, "numba")
    ref = _closed_loop(backend, "numpy")
    # Measured over 5 s: |Δe| ≤ 6e-17 rad, |Δτ| ≤ 3e-12 N·m (solve and sum order only).
    # Bounds: 1e-14 rad on e (100× the measured) and 1e-9 of the peak torque.
    np.testing.assert_allclose(fast["e"], ref["e"], rtol=0, atol=1e-14)
    np.testing.assert_allclose(fast["u"], ref["u"], rtol=0, atol=1e-9 * np.abs(ref["u"]).max())
    for key in ("s", "gain", "d_hat", "d"):
        np.testing.assert_allclose(fast[key], ref[key], rtol=0, atol=1e-9 * max(np.abs(ref[key]).max(), 1.0))


def test_afxtsmc_kernel_batch_with_resets(backend):
    from controllers import AFxTSMC
    from fara_gym.env import FaraAT2Env

    outs = {}
    for name in ("numba", "numpy"):
        backend(name)
        env = FaraAT2Env()
        policy = AFxTSMC.from_env(env)
        obs, _ = env.reset(seed=0)
        rng = np.random.default_rng(0)
        batch = np.repeat(obs[None], 4, axis=0)
        batch[:, :6] += rng.normal(0, 0.01, size=(4, 6))
        acts = []
        for k in range(50):
            start = np.array([k == 0, k == 25, False, k % 10 == 0])
            a, _ = policy.predict(batch, episode_start=start)
            acts.append(a)
            batch[:, 15:18] = a * env.torque_limit
            batch[:, :3] += 1e-4 * rng.normal(size=(4, 3))
        outs[name] = np.array(acts)
        env.close()
    np.testing.assert_allclose(outs["numba"], outs["numpy"], rtol=0, atol=1e-12)
