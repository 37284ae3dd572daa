"""Tests of fara_gym.env.FaraAT2Env: the Gymnasium API, the physics of one step, the
observation and info contract, determinism, argument validation, rendering and cleanup.

Every env here is PyBullet DIRECT (headless); no test opens a GUI.
"""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pybullet as pb
import pytest
from gymnasium.utils.env_checker import check_env

import fara_gym
from fara_gym import OBS, OBS_DIM
from fara_gym.disturbances import friction_torque
from fara_gym.env import FaraAT2Env

DT = FaraAT2Env.dt
INFO_VECTORS = ("tracking_error", "applied_torque", "disturbance_torque", "friction_torque",
                "lumped_disturbance")
REWARD_TERMS = ("reward_tracking", "reward_velocity", "reward_torque_rate")


@pytest.fixture
def make_env():
    """Factory for envs that are closed after the test, whatever happens."""
    envs = []

    def make(**kwargs):
        env = FaraAT2Env(**kwargs)
        envs.append(env)
        return env

    yield make
    for env in envs:
        env.close()


def actions(n: int, seed: int = 0, scale: float = 0.05) -> np.ndarray:
    """A fixed pseudo-random action sequence (n, 3); 0.05 · 1000 N·m = 50 N·m peak."""
    return np.random.default_rng(seed).uniform(-scale, scale, size=(n, 3))


# ---------------------------------------------------------------------- API checkers
def test_gymnasium_check_env_without_warnings():
    env = gym.make("FaraAT2-v0")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # any checker warning fails the test
            # skip_render_check: the checker renders in every declared mode, and "human"
            # opens a PyBullet GUI, which needs an X display (the env refuses politely
            # without one; see test_human_render_without_display_raises).
            check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


def test_stable_baselines3_check_env_only_float64_action_warning(make_env):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = make_env()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_checker.check_env(env, warn=True)
    messages = [str(w.message) for w in caught]
    # The one expected warning: the action space is float64 on purpose, so a model-based
    # controller's torques reach PyBullet without being rounded to float32 (a 1e-7
    # relative error on ~100 N·m would dominate the 1e-8 rad tracking errors studied).
    assert len(messages) == 1, messages
    assert "action space" in messages[0].lower() and "float64" in messages[0], messages


def test_make_by_module_path_in_fresh_interpreter(tmp_path):
    code = (
        "import sys, gymnasium as gym\n"
        "assert 'fara_gym' not in sys.modules\n"
        "env = gym.make('fara_gym:FaraAT2-v0')\n"
        "obs, info = env.reset(seed=0)\n"
        "env.step(env.action_space.sample())\n"
        "assert obs.shape == (19,), obs.shape\n"
        "assert env.spec.kwargs['episode_length_s'] == 30.0, env.spec\n"
        "env.close()\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("ok")


# ---------------------------------------------------------------------- episode end
def test_max_episode_steps_truncates():
    env = gym.make("FaraAT2-v0", max_episode_steps=5)
    try:
        env.reset(seed=0)
        flags = [env.step(np.zeros(3))[3] for _ in range(5)]
        assert flags == [False, False, False, False, True]
    finally:
        env.close()


def test_episode_length_s_truncates():
    env = gym.make("FaraAT2-v0", episode_length_s=0.003)
    try:
        env.reset(seed=0)
        results = [env.step(np.zeros(3)) for _ in range(3)]
        assert [r[3] for r in results] == [False, False, True]
        assert not any(r[2] for r in results)  # truncated, not terminated
        assert results[-1][4]["time"] == pytest.approx(0.003, abs=1e-15)  # 3 · 1e-3, 1 ulp
    finally:
        env.close()


# ---------------------------------------------------------------------- physics of a step
@pytest.mark.parametrize("payload", [0.0, 10.0])
def test_step_acceleration_matches_model(make_env, payload):
    env = make_env(initial_position=(0.5, -1.0, 0.8), payload_mass=payload)
    obs, _ = env.reset(seed=0)
    for a in actions(40, seed=1):
        q, qd = obs[OBS.q].copy(), obs[OBS.qd].copy()
        obs, _, terminated, _, info = env.step(a)
        assert not terminated
        q_new, qd_new = obs[OBS.q], obs[OBS.qd]
        resist = info["friction_torque"] + info["disturbance_torque"]
        expected = env.model.forward_dynamics(q, qd, info["applied_torque"] - resist)
        # (q̇' − q̇)/dt loses ~1 ulp of |q̇| ≤ 3 per 1e-3 s → ~5e-13 rad/s²; PyBullet's
        # Featherstone vs this model agree to ~1e-14 relative (measured total ≤ 2e-14
        # relative). 1e-10 absolute + 1e-10 relative is ≥ 100x that, and ~1e8x below the
        # effect of e.g. forgetting friction (2 N·m·s/rad · q̇ / W).
        np.testing.assert_allclose((qd_new - qd) / DT, expected, rtol=1e-10, atol=1e-10)
        # Semi-implicit Euler: q' = q + dt·q̇'. One multiply-add in float64 on both sides;
        # 2 ulps of |q| (≤ 2π) allows a fused vs. unfused operation.
        np.testing.assert_allclose(q_new, q + DT * qd_new, rtol=0,
                                   atol=2 * np.spacing(np.abs(q_new).max()))
        # friction is evaluated at the pre-step velocity
        assert np.array_equal(info["friction_torque"], friction_torque(qd))
    assert np.abs(qd_new).max() > 0.1  # the arm really moved


@pytest.mark.parametrize("payload", [0.0, 10.0], ids=["scaled-branch", "generic-branch"])
def test_lumped_disturbance_independent(make_env, payload):
    env = make_env(initial_position=(0.3, 0.4, -0.5), payload_mass=payload)
    obs, _ = env.reset(seed=0)
    worst = 0.0
    for a in actions(30, seed=2):
        q, qd = obs[OBS.q].copy(), obs[OBS.qd].copy()
        obs, _, _, _, info = env.step(a)
        tau = info["applied_torque"]
        qdd_true = env.model.forward_dynamics(
            q, qd, tau - info["friction_torque"] - info["disturbance_torque"])
        d = qdd_true - env.nominal_model.forward_dynamics(q, qd, tau)
        # Two 3x3 solves (cond(W) < 20) each accurate to ~cond·eps·|q̈|, where |q̈| here is
        # up to ~1e2 rad/s²: ≲ 5e-13 absolute; the env's one-solve shortcut reorders the
        # same algebra. Measured ≤ 1e-14 relative; 1e-11 relative to max(|D|, 1) bounds
        # it with >100x margin.
        np.testing.assert_allclose(info["lumped_disturbance"], d, rtol=0,
                                   atol=1e-11 * max(np.abs(d).max(), 1.0))
        # ...and D also equals the acceleration PyBullet actually applied minus the
        # nominal prediction (finite-difference error ~5e-13, see the test above).
        measured = (obs[OBS.qd] - qd) / DT
        np.testing.assert_allclose(
            info["lumped_disturbance"], measured - env.nominal_model.forward_dynamics(q, qd, tau),
            rtol=1e-10, atol=1e-10)
        worst = max(worst, np.abs(d).max())
    assert worst > 1.0  # mismatch, friction and τ_d make D large: the check is not vacuous


# ---------------------------------------------------------------------- observation/info
def test_observation_layout(make_env):
    env = make_env()
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float64 and obs.shape == (OBS_DIM,) == (19,)
    assert env.observation_space.contains(obs)
    # the default plant's reading of the paper's p(0) = [0.2 0.1 0.15] (signs lost)
    assert np.array_equal(obs[OBS.q], [0.2, -0.1, -0.15])
    assert np.array_equal(obs[OBS.qd], np.zeros(3))
    assert np.array_equal(obs[OBS.torque], np.zeros(3))
    assert obs[OBS.time][0] == 0.0 and info["time"] == 0.0
    # the slices tile the observation exactly
    covered = np.concatenate([np.arange(OBS_DIM)[s] for s in OBS])
    assert np.array_equal(np.sort(covered), np.arange(OBS_DIM))

    for k, a in enumerate(actions(10, seed=3), start=1):
        obs, _, _, _, info = env.step(a)
        assert obs.dtype == np.float64 and obs.shape == (19,)
        assert env.observation_space.contains(obs)
        q_plant, qd_plant = env._sim.state()  # the PyBullet plant itself
        assert np.array_equal(obs[OBS.q], q_plant)
        assert np.array_equal(obs[OBS.qd], qd_plant)
        ref = env.reference.derivatives(k * DT, DT, "discrete")
        assert np.array_equal(obs[OBS.q_ref], ref[0])
        assert np.array_equal(obs[OBS.qd_ref], ref[1])
        assert np.array_equal(obs[OBS.qdd_ref], ref[2])
        assert np.array_equal(obs[OBS.torque], info["applied_torque"])
        assert obs[OBS.time][0] == info["time"] == env.time == k * DT
        assert np.array_equal(info["tracking_error"], obs[OBS.q] - obs[OBS.q_ref])


def test_info_keys_and_reward_decomposition(make_env):
    env = make_env()
    env.reset(seed=0)
    for a in actions(5, seed=4):
        _, reward, _, _, info = env.step(a)
        for key in INFO_VECTORS:
            assert np.shape(info[key]) == (3,), key
            assert np.all(np.isfinite(info[key])), key
        assert np.shape(info["action_clipped"]) == (3,)
        assert info["termination_reason"] == ""
        assert isinstance(reward, float)
        terms = [info[k] for k in REWARD_TERMS]
        assert all(t <= 0.0 for t in terms)
        # All terms ≤ 0, so summing in any order has no cancellation: ≤ 2 roundings,
        # 2 eps relative (4.4e-16); rel 1e-15 bounds it.
        assert reward == pytest.approx(sum(terms), rel=1e-15, abs=0)
        e = info["tracking_error"]
        assert info["reward_tracking"] == -env.w_pos * float(e @ e)


# ---------------------------------------------------------------------- determinism
def _trajectory(seed: int, n: int = 200) -> np.ndarray:
    env = FaraAT2Env(reference="random", initial_position_noise=0.05)
    try:
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for a in actions(n, seed=99, scale=0.3):
            out.append(env.step(a)[0])
        return np.stack(out)
    finally:
        env.close()


def test_same_seed_same_trajectory_different_seed_differs():
    a, b, c = _trajectory(7), _trajectory(7), _trajectory(8)
    assert np.array_equal(a, b)  # bitwise: same seed, same actions, deterministic plant
    assert not np.array_equal(a[0, OBS.q], c[0, OBS.q])  # different initial-position noise
    assert not np.array_equal(a[:, OBS.q_ref], c[:, OBS.q_ref])  # different reference


def test_reset_reseeds_reference(make_env):
    env = make_env(reference="random")
    env.reset(seed=1)
    first = env.reference.position(np.linspace(0.0, 5.0, 11))
    env.reset()  # continues the generator: a new reference
    assert not np.array_equal(env.reference.position(np.linspace(0.0, 5.0, 11)), first)
    env.reset(seed=1)
    assert np.array_equal(env.reference.position(np.linspace(0.0, 5.0, 11)), first)


# ---------------------------------------------------------------------- actions
@pytest.mark.parametrize("bad, match", [
    ([np.nan, 0.0, 0.0], "finite"),
    ([0.0, np.inf, 0.0], "finite"),
    ([0.0, 0.0], "shape"),
    ([[0.0], [0.0], [0.0]], "shape"),
    ("abc", "numeric"),
], ids=["nan", "inf", "shape2", "shape3x1", "string"])
def test_invalid_action_rejected_without_side_effects(make_env, bad, match):
    seq = actions(20, seed=5, scale=0.3)
    clean, dirty = make_env(), make_env()
    clean.reset(seed=0)
    dirty.reset(seed=0)
    for a in seq[:5]:
        clean.step(a)
        dirty.step(a)
    with pytest.raises(ValueError, match=match) as err:
        dirty.step(bad)
    assert "action" in str(err.value)
    for a in seq[5:]:
        obs_clean = clean.step(a)[0]
        obs_dirty = dirty.step(a)[0]
    assert np.array_equal(obs_clean, obs_dirty)  # as if the bad action never happened
    assert dirty.time == clean.time == 20 * DT


def test_out_of_range_action_clipped(make_env):
    limit = np.array([100.0, 200.0, 300.0])
    env = make_env(torque_limit=limit)
    env.reset(seed=0)
    a = np.array([2.0, -3.0, 0.5])
    obs, _, _, _, info = env.step(a)
    assert np.array_equal(info["action_clipped"], [True, True, False])
    assert np.array_equal(info["applied_torque"], limit * np.clip(a, -1.0, 1.0))
    assert np.array_equal(obs[OBS.torque], [100.0, -200.0, 150.0])
    info = env.step(np.array([1.0, -1.0, 0.0]))[4]  # the bounds themselves are not clipped
    assert not info["action_clipped"].any()


# ---------------------------------------------------------------------- options
@pytest.mark.parametrize("kwargs, name", [
    ({"reference": "foo"}, "reference"),
    ({"reference_derivatives": "x"}, "reference_derivatives"),
    ({"mismatch": 1.0}, "mismatch"),
    ({"mismatch": -0.1}, "mismatch"),
    ({"torque_limit": 0}, "torque_limit"),
    ({"torque_limit": [1, 2]}, "torque_limit"),
    ({"disturbance_scale": -1}, "disturbance_scale"),
    ({"episode_length_s": 0}, "episode_length_s"),
    ({"render_mode": "bogus"}, "render_mode"),
    ({"initial_position": [np.nan, 0, 0]}, "initial_position"),
    ({"payload_mass": -1}, "payload_mass"),
    ({"initial_position_noise": -0.1}, "initial_position_noise"),
    ({"max_velocity": 0}, "max_velocity"),
    ({"w_pos": "abc"}, "w_pos"),
], ids=lambda x: x if isinstance(x, str) else None)
def test_invalid_option_raises_naming_it(kwargs, name):
    with pytest.raises(ValueError, match=name):
        FaraAT2Env(**kwargs)


def test_invalid_option_via_gym_make():
    with pytest.raises(ValueError, match="mismatch"):
        gym.make("FaraAT2-v0", mismatch=1.5)


# ---------------------------------------------------------------------- divergence
def test_divergence_terminates_with_reason(make_env):
    env = make_env(max_velocity=1.0)
    env.reset(seed=0)
    for _ in range(1000):
        obs, _, terminated, truncated, info = env.step(np.ones(3))
        if terminated:
            break
        assert info["termination_reason"] == ""
    assert terminated and not truncated
    assert info["termination_reason"] and "velocity" in info["termination_reason"]
    assert np.all(np.isfinite(obs))


# ---------------------------------------------------------------------- rendering
def test_rgb_array_render_shows_the_arm(make_env):
    env = make_env(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape[:2] == (360, 480)
    pixels = frame.reshape(-1, 3).astype(int)
    colours, counts = np.unique(pixels, axis=0, return_counts=True)
    background = colours[counts.argmax()]
    differs = np.any(pixels != background, axis=1).mean()
    assert 0.01 < differs < 0.9, f"{differs:.3f} of the frame differs from the background"
    # link2 is orange (R > G > B clearly): the arm itself, not just the base, is drawn.
    orange = (pixels[:, 0] > pixels[:, 1] + 40) & (pixels[:, 1] > pixels[:, 2] + 40)
    assert orange.sum() > 100


def test_no_render_mode_renders_nothing(make_env):
    env = make_env()
    env.reset(seed=0)
    assert env.render() is None


def test_human_render_without_display_raises(monkeypatch):
    # Never opens a GUI: without DISPLAY the plant refuses before connecting (PyBullet
    # would otherwise call exit() and kill the test process).
    monkeypatch.delenv("DISPLAY", raising=False)
    with pytest.raises(RuntimeError, match="display"):
        FaraAT2Env(render_mode="human")


# ---------------------------------------------------------------------- friction/disturbance
def test_friction_and_disturbance_switches(make_env):
    off = make_env(friction=False, disturbance=False)
    on = make_env()
    double = make_env(disturbance_scale=2.0)
    for env in (off, on, double):
        env.reset(seed=0)
    for k, a in enumerate(actions(20, seed=6)):
        i_off, i_on, i_double = (env.step(a)[4] for env in (off, on, double))
        assert np.array_equal(i_off["friction_torque"], np.zeros(3))
        assert np.array_equal(i_off["disturbance_torque"], np.zeros(3))
        # τ_d is evaluated at the pre-step time k·dt (the env's own expression for it)
        assert np.array_equal(i_on["disturbance_torque"], on.plant.disturbance(k * DT))
        # ×2 is exact in binary floating point
        assert np.array_equal(i_double["disturbance_torque"], 2.0 * i_on["disturbance_torque"])
    assert np.abs(i_on["friction_torque"]).max() > 0 and np.abs(i_on["disturbance_torque"]).max() > 0


# ---------------------------------------------------------------------- reference derivatives
def test_discrete_and_analytic_reference_derivatives(make_env):
    disc = make_env(reference="random", reference_derivatives="discrete")
    ana = make_env(reference="random", reference_derivatives="analytic")
    disc.reset(seed=3)
    ana.reset(seed=3)
    ref = disc.reference
    assert np.array_equal(ana.reference.position(0.7), ref.position(0.7))  # same seed
    a, w = ref.amplitude, ref.frequency
    bound2, bound3, bound4 = (np.sum(a * w**k, axis=-1) for k in (2, 3, 4))  # |p^(k)| ≤ Σ a wᵏ
    for step in range(1, 101):
        o_d = disc.step(np.zeros(3))[0]
        o_a = ana.step(np.zeros(3))[0]
        t = step * DT
        p, v, acc = ref.analytic(t)
        # positions: the same formula in both modes (up to 1 ulp from batched evaluation)
        np.testing.assert_allclose(o_d[OBS.q_ref], o_a[OBS.q_ref], rtol=0, atol=1e-15)
        # analytic mode reports the exact derivatives
        np.testing.assert_allclose(o_a[OBS.qd_ref], v, rtol=0, atol=1e-15)
        np.testing.assert_allclose(o_a[OBS.qdd_ref], acc, rtol=0, atol=1e-15)
        # discrete ṗ_d is the backward difference of the position; evaluated separately
        # the positions may differ by ~1 ulp (≤ 1.1e-16 at |p| < 1), i.e. 1e-13 after /dt.
        backward = (ref.position(t) - ref.position(t - DT)) / DT
        np.testing.assert_allclose(o_d[OBS.qd_ref], backward, rtol=0, atol=1e-12)
        # Taylor: backward difference = ṗ − dt/2 p̈ + dt²/6 p⃛ − …; roundoff 1e-12 as above.
        np.testing.assert_allclose(o_d[OBS.qd_ref], v - 0.5 * DT * acc, rtol=0,
                                   atol=DT**2 / 6 * bound3.max() + 1e-12)
        # central second difference = p̈ + dt²/12 p⁗ + …; roundoff 4 ulp(|p|)/dt² ≈ 4.4e-10.
        np.testing.assert_allclose(o_d[OBS.qdd_ref], acc, rtol=0,
                                   atol=DT**2 / 12 * bound4.max() + 1e-9)
        # and the two modes are within O(dt) of each other
        assert np.all(np.abs(o_d[OBS.qd_ref] - o_a[OBS.qd_ref]) <= DT * bound2 + 1e-12)
    # the O(dt) difference is real (the modes are not secretly the same)
    assert np.abs(o_d[OBS.qd_ref] - o_a[OBS.qd_ref]).max() > 1e-6


# ---------------------------------------------------------------------- cleanup
def _released(client: int) -> bool:
    """A closed env's client is disconnected, or idle for reuse and held by no env."""
    from fara_gym.sim import idle_clients

    return pb.getConnectionInfo(client)["isConnected"] == 0 or client in idle_clients()


def test_close_twice_and_disconnects():
    env = FaraAT2Env()
    env.reset(seed=0)
    client = env._sim.client
    assert pb.getConnectionInfo(client)["isConnected"] == 1
    env.close()
    env.close()
    assert env._sim.client == -1 and _released(client)
    from fara_gym.sim import drain_idle

    drain_idle()
    assert pb.getConnectionInfo(client)["isConnected"] == 0


def test_close_through_gym_make():
    env = gym.make("FaraAT2-v0")
    env.reset(seed=0)
    client = env.unwrapped._sim.client
    env.close()
    env.close()
    assert _released(client)


def test_package_exports_env_class():
    assert fara_gym.FaraAT2Env is FaraAT2Env
    with pytest.raises(AttributeError):
        fara_gym.does_not_exist  # noqa: B018


# ---------------------------------------------------------------- issue 17: the library's edges
def test_reset_option_initial_position_sets_this_episode_only():
    env = FaraAT2Env()
    obs, _ = env.reset(seed=0, options={"initial_position": [0.1, -0.2, 0.3]})
    np.testing.assert_array_equal(obs[OBS.q], [0.1, -0.2, 0.3])
    obs, _ = env.reset(seed=0)  # the next reset without options is back to the default
    np.testing.assert_array_equal(obs[OBS.q], env.initial_position)
    env.close()


def test_step_returns_copies_not_internal_buffers():
    env = FaraAT2Env()
    env.reset(seed=0)
    obs, _, _, _, info = env.step(np.array([0.01, 0.0, 0.0]))
    before = env.tracking_error.copy()
    twin = FaraAT2Env()
    twin.reset(seed=0)
    twin.step(np.array([0.01, 0.0, 0.0]))
    obs[:] = 123.0
    for key in ("applied_torque", "tracking_error", "velocity_error"):
        info[key][:] = 7.0
    np.testing.assert_array_equal(env.tracking_error, before)
    # the next step (its reward reads the previous torque) is unchanged, bit for bit
    a = np.array([0.02, 0.0, -0.01])
    r1, r2 = env.step(a), twin.step(a)
    np.testing.assert_array_equal(r1[0], r2[0])
    assert r1[1] == r2[1]
    env.close(), twin.close()


@pytest.mark.parametrize("call", ["step", "reset", "render"])
def test_calls_after_close_raise_a_clear_error(call):
    env = FaraAT2Env(render_mode="rgb_array")
    env.reset(seed=0)
    env.close()
    args = {"step": (np.zeros(3),)}.get(call, ())
    with pytest.raises(RuntimeError, match=rf"{call}\(\) after close\(\)"):
        getattr(env, call)(*args)


@pytest.mark.parametrize("display", [":97", "localhost:97", "garbage"])
def test_human_render_with_an_unreachable_display_raises_in_a_live_interpreter(display):
    # In a child process: before the fix PyBullet's GUI called exit() and the interpreter
    # died without an exception; now the error is raised, caught, and the code after runs.
    code = ("from fara_gym.env import FaraAT2Env\n"
            "try:\n    FaraAT2Env(render_mode='human')\n"
            "except RuntimeError as e:\n    print('RAISED', e)\n"
            "print('ALIVE')\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**__import__("os").environ, "DISPLAY": display}, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "RAISED" in proc.stdout and "cannot open the display" in proc.stdout
    assert "ALIVE" in proc.stdout
