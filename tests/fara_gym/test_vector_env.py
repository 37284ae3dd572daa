"""The batched core: the env's numbers as recorded before it, the compiled step against its
numpy reference on every branch, and arm i of a vector env against a single env."""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import fara_gym  # noqa: F401  (registers FaraAT2-v0)
from fara_gym import kernels
from fara_gym.batch import post_step_numpy, pre_step_numpy
from fara_gym.env import FaraAT2Env
from fara_gym.kernels import INFO, PARAM
from fara_gym.vector_env import FaraAT2VectorEnv

DATA = Path(__file__).resolve().parents[1] / "data"
sys.path.insert(0, str(DATA))
from make_env_reference import CASES, run_case  # noqa: E402
from recorded import assert_recorded, normwise  # noqa: E402

EPS = np.finfo(np.float64).eps
# The recording was made on another CPU: its trajectories differ from a fresh run's in the
# last bits (libm's sin/cos/pow and the BLAS kernels are chosen per CPU), and the closed
# loop carries those differences along. Measured on this suite's cases under the four
# targets of scripts/cross_cpu.py: at most 1.1e-12 of an array's largest magnitude
# (A4 with a 10 kg payload and generic libm; every other case and key ≤ 5e-14).
CROSS_CPU_REL = 1e-10
CROSS_CPU_WHY = ("recorded on another CPU: |Δ| ≤ 1e-10 · max|x| per array, ~90x the largest "
                 "spread measured across CPU targets (1.1e-12)")


# ---------------------------------------------------------------------- recorded numbers
BACKEND_CASES = [(name, None) for name in CASES] + [
    (name, "numpy") for name in ("fixed", "a4", "a4_payload_random", "diverge_velocity",
                                 "non_finite")]


# Options beyond the validated bounds (torque_limit ≤ 1e5 N·m, max_velocity ≤ 1e4 rad/s,
# max_position ≤ 1e3 rad) that the recording used to reach a NaN state: written into the
# core's parameter row instead, which is all the step reads.
FORCED = ("torque_limit", "max_velocity", "max_position")


def force_parameters(batch, i: int, **values) -> None:
    for name, value in values.items():
        batch.params[i, PARAM.slice(name) if name == "torque_limit" else getattr(PARAM, name)] = value


def _env_forcing(**options):
    forced = {k: options.pop(k) for k in FORCED
              if k in options and np.max(options[k]) > {"torque_limit": 1e5, "max_velocity": 1e4,
                                                        "max_position": 1e3}[k]}
    # The recording was made on the plant as printed (before issue 11's default reading).
    env = FaraAT2Env(**{"plant": "as_printed", **options})
    force_parameters(env._batch, 0, **forced)
    return env


@pytest.mark.parametrize("name, force", BACKEND_CASES)
def test_env_reproduces_the_numbers_recorded_before_the_core(name, force, monkeypatch):
    """Every observation, flag, reason and info field of today's env agrees with the
    recording made before the batched core (tests/data/make_env_reference.py), per backend
    (the default one, and the numpy reference forced by FARA_GYM_BACKEND=numpy): flags
    exactly, floats within the spread another CPU gives (the recording's CPU is not this one)."""
    if force is not None:
        monkeypatch.setenv("FARA_GYM_BACKEND", force)
    backend = kernels.backend()
    ref = np.load(DATA / f"env_reference_{backend}.npz")
    got = run_case(_env_forcing, CASES[name])
    # Since the recording, a terminated step's observation is clipped into
    # observation_space (agents' normalisers see bounded values; info keeps the truth).
    space = _env_forcing(**CASES[name]["options"]).observation_space
    ref = dict(ref)
    ref[f"{name}/obs"] = np.where(ref[f"{name}/terminated"][:, None],
                                  np.clip(ref[f"{name}/obs"], space.low, space.high),
                                  ref[f"{name}/obs"])
    for key, value in got.items():
        expected = ref[f"{name}/{key}"]
        assert value.shape == expected.shape, key
        if value.dtype.kind != "f":  # flags, reasons, step counts: the same on every CPU
            np.testing.assert_array_equal(value, expected, err_msg=key)
        elif key == "lumped_disturbance" and name == "non_finite" and backend == "numpy":
            continue  # D of a 1.8e308 N·m torque: overflow either way, no number to keep
        else:
            assert_recorded(value, expected, atol=normwise(expected, CROSS_CPU_REL), err_msg=key,
                            why=CROSS_CPU_WHY)


# ---------------------------------------------------------------------- kernel vs numpy
def _branch_inputs(n: int = 64, seed: int = 0):
    """Arms covering every branch: clipped or not, disturbance and friction on/off, one
    solve (Ŵ = s·W) or two (payload), no divergence, too fast, too far, non-finite,
    truncation by episode_length_s, and q̇ = ±0 for the sign convention."""
    rng = np.random.default_rng(seed)
    arms = []
    for i in range(n):
        options = {"disturbance": bool(i % 2), "friction": bool((i // 2) % 2),
                   "payload_mass": 10.0 * ((i // 4) % 2), "mismatch": 0.1 + 0.05 * (i % 5),
                   "disturbance_scale": [0.0, 1.0, 2.5][i % 3],
                   "max_velocity": [50.0, 0.5][(i // 8) % 2],
                   "max_position": [2 * np.pi, 0.3][(i // 16) % 2],
                   "episode_length_s": [None, 0.0105][(i // 3) % 2],
                   "torque_limit": rng.uniform(100, 1000, size=3)}
        from fara_gym.config import EnvConfig
        arms.append(EnvConfig(**options))
    from fara_gym.batch import arm_coefficients, arm_parameters
    p = np.stack([arm_parameters(a) for a in arms])
    coef = np.stack([arm_coefficients(a) for a in arms])
    action = rng.normal(0, 0.8, size=(n, 3))
    state = np.concatenate((rng.uniform(-1, 1, (n, 3)), rng.uniform(-2, 2, (n, 3))), axis=1)
    state[::5, 3] = 0.0
    state[1::5, 4] = -0.0
    k = rng.integers(0, 20, size=n)
    new = state + rng.normal(0, 0.2, size=(n, 6))
    new[7 % n, 2] = np.nan
    new[13 % n, 4] = np.inf
    return p, coef, action, state, k, new


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba not installed")
def test_step_kernels_match_the_numpy_reference_on_every_branch():
    from fara_gym.disturbances import COULOMB, VISCOUS
    from fara_gym.kernels import post_step_kernel, pre_step_kernel

    p, coef, action, state, k, new = _branch_inputs()
    n, dt = len(p), 0.001
    out = {}
    for name, pre, post in (("numba", pre_step_kernel, post_step_kernel),
                            ("numpy", pre_step_numpy, post_step_numpy)):
        tau_apply, info = np.zeros((n, 3)), np.zeros((n, INFO.size))
        clipped = np.zeros((n, 3), dtype=np.bool_)
        assert pre(action, k.copy(), p, coef, state, dt, COULOMB, VISCOUS,
                   tau_apply, info, clipped) == -1
        st, kk, prev = state.copy(), k.copy(), np.full((n, 3), 3.0)
        ref = np.random.default_rng(9).normal(size=(n, 1000, 9))
        obs = np.random.default_rng(10).normal(size=(n, 19))
        code, trunc = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.bool_)
        post(new, st, kk, ref, np.zeros(n, dtype=np.int64), p, prev, obs, info, code, trunc, dt)
        out[name] = dict(tau_apply=tau_apply, info=info, clipped=clipped, state=st, k=kk,
                         prev=prev, obs=obs, code=code, trunc=trunc)
    a, b = out["numba"], out["numpy"]
    # Every branch was taken by some arm.
    assert set(a["code"]) == {kernels.OK, kernels.NON_FINITE, kernels.TOO_FAST, kernels.TOO_FAR}
    assert a["clipped"].any() and not a["clipped"].all()
    assert a["trunc"].any() and not a["trunc"].all()
    for key in ("clipped", "state", "k", "prev", "obs", "code", "trunc"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    # Torques, friction, errors, rewards: the same operations in the same order.
    same_cols = [c for name, w in INFO.fields if name != "lumped_disturbance"
                 for c in range(getattr(INFO, name), getattr(INFO, name) + w)]
    np.testing.assert_array_equal(a["info"][:, same_cols], b["info"][:, same_cols])
    np.testing.assert_array_equal(a["tau_apply"], b["tau_apply"])
    # D: the basis sums W = Σ φ_m c_m run in another order (einsum vs the kernel's loop)
    # and the trig functions are numpy's vs libm's: a few ulps of |W| ≲ 10 and |h| ≲ 2e3,
    # amplified by cond(W) ≲ 15 in the solve.
    d = INFO.slice("lumped_disturbance")
    np.testing.assert_allclose(a["info"][:, d], b["info"][:, d], rtol=1e-11, atol=1e-10)


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba not installed")
def test_pre_step_kernel_of_a_batch_is_each_arm_alone_when_arms_share_their_step():
    # The pre-step computes the disturbance's trig terms once per run of arms at the same
    # step: runs of equal k (every arm of a batch reset together), interleaved with arms
    # whose disturbance is off (they neither use nor change the terms), give each arm what
    # the kernel gives it alone (the terms computed for it), byte for byte; and the
    # disturbance columns and torques are the numpy reference's.
    from fara_gym.disturbances import COULOMB, VISCOUS
    from fara_gym.kernels import pre_step_kernel

    p, coef, action, state, _, _ = _branch_inputs(24)
    k = np.repeat([7, 7, 3, 3, 3, 7, 1500, 1500], 3)  # runs of one step, and a step back
    n = len(p)

    def run(pre, rows):
        tau_apply, info = np.zeros((len(rows), 3)), np.zeros((len(rows), INFO.size))
        clipped = np.zeros((len(rows), 3), dtype=np.bool_)
        assert pre(action[rows], k[rows], p[rows], coef[rows], state[rows], 0.001, COULOMB,
                   VISCOUS, tau_apply, info, clipped) == -1
        return tau_apply, info, clipped

    batch = run(pre_step_kernel, np.arange(n))
    alone = [np.concatenate(parts) for parts in
             zip(*(run(pre_step_kernel, np.array([i])) for i in range(n)))]
    for a, b in zip(batch, alone):
        assert a.tobytes() == b.tobytes()
    reference = run(pre_step_numpy, np.arange(n))
    td = INFO.slice("disturbance_torque")
    assert (batch[1][:, td] != 0.0).any(axis=1).sum() >= 8  # disturbance on for these arms
    assert batch[1][:, td].tobytes() == reference[1][:, td].tobytes()
    assert batch[0].tobytes() == reference[0].tobytes()


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba not installed")
@pytest.mark.parametrize("max_episode_steps", [None, 5])
def test_outcome_kernel_matches_the_numpy_reference_on_every_branch(max_episode_steps):
    # substep()'s compiled outcome against _outcome and a copy of the core's observation
    # (the numpy path):
    # arms that terminated (one NaN state among them: its clipped observation), hit the
    # episode length, the step limit, both, or none; byte for byte.
    venv = FaraAT2VectorEnv(num_envs=6, autoreset_mode="Disabled",
                            max_episode_steps=max_episode_steps)
    venv.reset(seed=0)
    batch = venv._batch
    batch.code[:] = [0, kernels.NON_FINITE, kernels.TOO_FAST, 0, 0, kernels.TOO_FAR]
    batch.truncated[:] = [False, False, True, True, False, False]
    batch.k[:] = [1, 7, 2, 5, 9, 4]
    rng = np.random.default_rng(4)
    batch.obs[:] = rng.normal(0.0, 50.0, batch.obs.shape)  # some values past the bounds
    batch.obs[1, 3] = np.nan
    batch.info[:] = rng.normal(size=batch.info.shape)
    n = venv.num_envs
    got = [np.empty(n, dtype=np.bool_), np.empty(n, dtype=np.bool_), np.empty(n), np.empty((n, 19))]
    limit = -1 if max_episode_steps is None else max_episode_steps
    assert kernels.outcome_kernel(batch.code, batch.truncated, batch.k, limit, batch.info,
                                  batch.obs, *got)
    venv._clip_terminated(got[3], got[0])
    terminated, truncated, reward = venv._outcome()
    ref_obs = batch.obs.copy()
    venv._clip_terminated(ref_obs, terminated)
    ref = [terminated, truncated, reward, ref_obs]
    for a, b in zip(got, ref):
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
    limited = max_episode_steps is not None  # k >= 5 on arms 1, 3, 4
    assert list(truncated) == [False, limited, True, True, limited, False]
    # And through substep() itself, where no arm terminated.
    batch.code[:] = 0
    obs, reward, term, trunc, _ = venv.substep(np.zeros((n, 3)))
    t2, tr2, r2 = venv._outcome()
    assert not t2.any()  # so the core's observation is the step's, unclipped
    assert (obs.tobytes(), reward.tobytes(), term.tobytes(), trunc.tobytes()) == (
        batch.obs.tobytes(), r2.tobytes(), t2.tobytes(), tr2.tobytes())
    venv.close()


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba not installed")
def test_a_non_finite_action_changes_nothing():
    from fara_gym.disturbances import COULOMB, VISCOUS
    from fara_gym.kernels import pre_step_kernel

    p, coef, action, state, k, _ = _branch_inputs(8)
    action[5, 1] = np.nan
    for pre in (pre_step_kernel, pre_step_numpy):
        info = np.full((8, INFO.size), 7.0)
        assert pre(action, k, p, coef, state, 0.001, COULOMB, VISCOUS,
                   np.zeros((8, 3)), info, np.zeros((8, 3), dtype=np.bool_)) == 5
        assert (info == 7.0).all()


def test_vector_env_refuses_a_bad_action_before_any_work():
    venv = FaraAT2VectorEnv(num_envs=3)
    obs, _ = venv.reset(seed=0)
    actions = np.zeros((3, 3))
    actions[2, 0] = np.inf
    with pytest.raises(ValueError, match=r"actions\[2\] must be finite"):
        venv.step(actions)
    with pytest.raises(ValueError, match=r"shape \(3, 3\)"):
        venv.step(np.zeros((2, 3)))
    obs2, *_ = venv.step(np.zeros((3, 3)))
    assert np.all(obs2[:, 18] == 0.001)  # the refused steps advanced nothing
    venv.close()


# ---------------------------------------------------------------------- arm i == single env
ARM_OPTIONS = [
    {},
    {"payload_mass": 10.0},
    {"reference": "random", "initial_position_noise": 0.1},
    {"mismatch": 0.4, "disturbance_scale": 2.0, "episode_length_s": 0.12},
    {"max_velocity": 0.3},  # diverges, is reset, diverges again
    {},  # forced to a NaN state (NAN_FORCE)
]
NAN_FORCE = {"torque_limit": 1.79e308, "max_velocity": 1e308, "max_position": 1e308}
NAN_ACTION = np.array([1.0, -1.0, 1.0])  # with torque_limit ~1.8e308: PyBullet overflows


def _policy(label, env):
    import controllers

    return (controllers.ComputedTorque if label == "CT" else controllers.METHODS[label]).from_env(env)


def _single_trajectory(label, options, seed, steps, max_steps, nan_arm=False):
    """A single env run as a NEXT_STEP autoreset vector env runs each arm."""
    env = gym.make("FaraAT2-v0", max_episode_steps=max_steps, **options)
    if nan_arm:
        force_parameters(env.unwrapped._batch, 0, **NAN_FORCE)
    policy = _policy(label, env)
    obs, _ = env.reset(seed=seed)
    start, pending = np.ones(1, dtype=bool), False
    rec = {"obs": [obs], "reward": [], "terminated": [], "truncated": [], "D": []}
    for _ in range(steps):
        if pending:
            obs, _ = env.reset()
            r, term, trunc, d, pending = 0.0, False, False, np.zeros(3), False
            start = np.ones(1, dtype=bool)
        else:
            a, _ = policy.predict(np.nan_to_num(obs)[None], episode_start=start)
            start = np.zeros(1, dtype=bool)
            if nan_arm:
                a[0] = NAN_ACTION
            obs, r, term, trunc, info = env.step(a[0])
            d = info["lumped_disturbance"]
            pending = term or trunc
        for key, v in (("obs", obs), ("reward", r), ("terminated", term), ("truncated", trunc),
                       ("D", d)):
            rec[key].append(v)
    env.close()
    return {k: np.asarray(v) for k, v in rec.items()}


@pytest.mark.parametrize("label", ["A1", "A2", "A3", "A4", "CT"])
def test_arm_i_of_a_batch_is_the_single_env_bit_for_bit(label):
    """Through random references, payloads, truncations, divergences and NaN states."""
    n, steps, max_steps, seed = len(ARM_OPTIONS), 260, 200, 11
    venv = gym.make_vec("FaraAT2-v0", num_envs=n, vectorization_mode="vector_entry_point",
                        max_episode_steps=max_steps, arm_options=ARM_OPTIONS)
    force_parameters(venv.unwrapped._batch, 5, **NAN_FORCE)
    policies = [_policy(label, venv.unwrapped.arms[i]) for i in range(n)]  # one per arm's model
    obs, _ = venv.reset(seed=seed)
    start = np.ones(n, dtype=bool)
    rec = {"obs": [obs], "reward": [], "terminated": [], "truncated": [], "D": []}
    for _ in range(steps):
        a = np.stack([pol.predict(np.nan_to_num(obs[i])[None], episode_start=start[i:i + 1])[0][0]
                      for i, pol in enumerate(policies)])
        a[5] = NAN_ACTION
        obs, r, term, trunc, info = venv.step(a)
        start = venv.unwrapped._autoreset.copy() | (info["time"] == 0.0)
        for key, v in (("obs", obs), ("reward", r), ("terminated", term), ("truncated", trunc),
                       ("D", info["lumped_disturbance"])):
            rec[key].append(v)
    venv.close()
    batch = {k: np.asarray(v) for k, v in rec.items()}
    assert batch["terminated"][:, 4].sum() >= 2 and batch["terminated"][:, 5].any()
    assert batch["truncated"][:, 3].any() and batch["truncated"][:, 0].any()
    for i, options in enumerate(ARM_OPTIONS):
        single = _single_trajectory(label, options, seed + i, steps, max_steps, nan_arm=i == 5)
        for key in single:
            np.testing.assert_array_equal(batch[key][:, i], single[key], err_msg=f"arm {i} {key}")


def test_autoreset_modes_and_info_layout():
    options = [{"max_velocity": 2.0}, {}]
    same = FaraAT2VectorEnv(num_envs=2, autoreset_mode=AutoresetMode.SAME_STEP, arm_options=options)
    off = FaraAT2VectorEnv(num_envs=2, autoreset_mode="Disabled", arm_options=options)
    assert same.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    assert off.metadata["autoreset_mode"] is AutoresetMode.DISABLED
    single = FaraAT2Env(max_velocity=2.0)
    o_same, _ = same.reset(seed=4)
    o_off, _ = off.reset(seed=4)
    o1, _ = single.reset(seed=4)
    push = np.array([[0.5, 0.5, 0.5], [0.0, 0.0, 0.0]])
    for _ in range(100):
        o_same, r, term, trunc, info = same.step(push)
        o_off, r_off, term_off, _, info_off = off.step(push)
        o1, r1, t1, _, i1 = single.step(push[0])
        if t1:
            break
    assert t1 and term[0] and term_off[0] and not term[1]
    assert info["termination_reason"][0] == i1["termination_reason"] != ""
    np.testing.assert_array_equal(info["final_obs"][0], o1)  # SAME_STEP: the last obs ...
    assert info["final_obs"][1] is None and info["_final_obs"].tolist() == [True, False]
    assert info["final_info"]["reward_tracking"][0] == i1["reward_tracking"]
    assert o_same[0, 18] == 0.0  # ... and the arm already reset
    np.testing.assert_array_equal(o_off[0], o1)  # DISABLED: left as it ended
    for key in ("tracking_error", "lumped_disturbance", "applied_torque", "action_clipped"):
        assert info_off[key].shape == (2, 3) and info_off["_" + key].all()
    assert info_off["reward_tracking"].shape == (2,)
    o_off, info_r = off.reset(options={"reset_mask": np.array([True, False])})
    assert o_off[0, 18] == 0.0 and o_off[1, 18] > 0.0
    assert info_r["_time"].tolist() == [True, False]
    single_reset, _ = single.reset()  # seedless: the arm's generator continues
    np.testing.assert_array_equal(o_off[0], single_reset)
    with pytest.raises(ValueError, match="reset_mask"):
        off.reset(options={"reset_mask": np.array([False, False])})
    for env in (same, off, single):
        env.close()


def test_next_step_autoreset_ignores_the_action_of_a_resetting_arm():
    venv = FaraAT2VectorEnv(num_envs=2, arm_options=[{"max_velocity": 2.0}, {}])
    venv.reset(seed=0)
    push = np.array([[0.5, 0.5, 0.5], [0.0, 0.0, 0.0]])
    for _ in range(100):
        obs, r, term, _, _ = venv.step(push)
        if term[0]:
            break
    bad = push.copy()
    bad[0] = np.nan  # the arm is being reset: its action is not used, so not checked
    obs, r, term, trunc, info = venv.step(bad)
    assert obs[0, 18] == 0.0 and r[0] == 0.0 and not term[0] and not trunc[0]
    assert not info["_tracking_error"][0] and info["_tracking_error"][1]
    venv.close()


def test_a_masked_reset_between_steps_cancels_the_pending_autoreset_of_its_arms():
    # NEXT_STEP: arms 0 and 1 end in the same step; reset(reset_mask) of arm 0 alone before
    # the next step. That step then steps arm 0 from its fresh start (time dt, its action
    # used, masks True) and resets arm 1 (time 0, reward 0, masks False); the step after
    # steps both.
    venv = FaraAT2VectorEnv(num_envs=3, arm_options=[{"max_velocity": 2.0}] * 2 + [{}])
    venv.reset(seed=0)
    push = np.array([[0.5, 0.5, 0.5], [0.5, 0.5, 0.5], [0.0, 0.0, 0.0]])
    for _ in range(100):
        _, _, term, _, _ = venv.step(push)
        if term[0]:
            break
    assert term.tolist() == [True, True, False]
    obs, info = venv.reset(options={"reset_mask": np.array([True, False, False])})
    assert obs[0, 18] == 0.0 and info["_time"].tolist() == [True, False, False]
    obs, r, term, trunc, info = venv.step(push)
    assert obs[0, 18] == 0.001 and obs[1, 18] == 0.0 and r[1] == 0.0 and r[0] != 0.0
    assert info["time"].tolist() == [0.001, 0.0, obs[2, 18]]
    assert info["_tracking_error"].tolist() == [True, False, True]
    assert not (term | trunc).any()
    obs, *_, info = venv.step(push)
    assert obs[0, 18] == 0.002 and obs[1, 18] == 0.001 and info["_tracking_error"].all()
    venv.close()


def _outputs(result) -> list:
    """Every value of a step's or a reset's result, flattened in order: (key, dtype, shape,
    bytes) of each array (object arrays element by element, with None), dict keys in
    their order."""
    out: list = []

    def walk(x, key=""):
        if isinstance(x, dict):
            for k, v in x.items():
                walk(v, f"{key}/{k}")
        elif isinstance(x, (tuple, list)):
            for i, v in enumerate(x):
                walk(v, f"{key}[{i}]")
        elif isinstance(x, np.ndarray) and x.dtype == object:
            for i, v in enumerate(x):
                walk(v, f"{key}[{i}]")
        elif isinstance(x, np.ndarray):
            out.append((key, x.dtype.str, x.shape, x.tobytes()))
        else:
            out.append((key, type(x).__name__, repr(x)))

    walk(result)
    return out


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba not installed")
@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_step_on_the_compiled_outcome_is_its_numpy_path_byte_for_byte(mode):
    # step() on the compiled backend (outcome_kernel's outcome and copy, the termination
    # reasons looked up only when an arm terminated, the masks built once) against its
    # numpy path (_outcome and a copy), both on the same compiled core: every output and
    # info entry (final_obs/final_info included), 400 steps through divergences, a NaN
    # state, the episode length, the step limit, NEXT_STEP's and SAME_STEP's resets and
    # masked resets between steps (one that cancels a pending autoreset).
    options = ARM_OPTIONS + [{"max_position": 0.2}]
    n = len(options)
    envs = [FaraAT2VectorEnv(num_envs=n, autoreset_mode=mode, max_episode_steps=150,
                             arm_options=options) for _ in range(2)]
    envs[1]._batch.numba = False  # its env takes the numpy path; its core's kernels stay
    rng = np.random.default_rng(3)
    runs: list[list] = [[], []]
    for env, run in zip(envs, runs):
        run.append(_outputs(env.reset(seed=5)))
    seen = {"terminated": 0, "truncated": 0, "non-finite": 0, "masked": 0}
    for t in range(400):
        a = rng.uniform(-1.5, 1.5, (n, 3))
        nan_step = t % 97 == 50
        for env, run in zip(envs, runs):
            if nan_step:
                force_parameters(env._batch, 5, **NAN_FORCE)
                a[5] = NAN_ACTION
            result = env.step(a)
            if t % 97 == 51:  # arm 5 back to its own parameters (arm 0's: the same options)
                env._batch.params[5] = env._batch.params[0]
            run.append(_outputs(result))
        _, _, term, trunc, info = result
        seen["terminated"] += term.sum()
        seen["truncated"] += trunc.sum()
        seen["non-finite"] += sum(r == "non-finite state" for r in info["termination_reason"])
        if (term | trunc).any() and t % 3 != 1:
            mask = np.zeros(n, dtype=np.bool_)
            mask[np.flatnonzero(term | trunc)[0]] = True
            seen["masked"] += 1
            for env, run in zip(envs, runs):
                run.append(_outputs(env.reset(options={"reset_mask": mask})))
    for env in envs:
        env.close()
    assert runs[0] == runs[1]
    assert seen["terminated"] > 50 and seen["truncated"] > 0 and seen["non-finite"] > 0
    assert seen["masked"] > 10


@pytest.mark.parametrize("kwargs, match", [
    ({"num_envs": 0}, "num_envs"), ({"num_envs": 2.5}, "num_envs"),
    ({"num_envs": 2, "arm_options": [{}]}, "arm_options"),
    ({"num_envs": 2, "arm_options": {"payload_mass": 1.0}}, "arm_options"),
    ({"num_envs": 1, "arm_options": [{"payload_mass": -1.0}]}, "payload_mass"),
    ({"num_envs": 1, "mismatch": 2.0}, "mismatch"),
    ({"num_envs": 1, "autoreset_mode": "sometimes"}, "autoreset_mode"),
    ({"num_envs": 1, "max_episode_steps": 0}, "max_episode_steps"),
    ({"num_envs": 1, "render_mode": "rgb_array"}, "render_mode"),
])
def test_vector_env_options_are_validated(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FaraAT2VectorEnv(**kwargs)


def test_make_vec_uses_the_native_vector_env():
    venv = gym.make_vec("FaraAT2-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(venv.unwrapped, FaraAT2VectorEnv)
    # The registered 30 s episode is the arms' own episode_length_s, as for the single env.
    assert venv.unwrapped.max_episode_steps is None
    assert venv.unwrapped.get_attr("episode_length_s") == (fara_gym.EPISODE_S,) * 3
    assert venv.action_space.shape == (3, 3) and venv.observation_space.shape == (3, 19)
    obs, info = venv.reset(seed=0)
    assert obs.shape == (3, 19) and venv.observation_space.contains(obs)
    venv.close()
    assert PARAM.size == len(np.zeros(PARAM.size))  # the layouts are plain ints


def test_a_reused_world_gives_the_numbers_of_a_fresh_one():
    """gym.make after a close reuses the closed env's PyBullet world (idle, arms reset):
    the trajectory after a NaN divergence in the previous user equals a fresh world's."""
    from fara_gym.sim import drain_idle, idle_clients

    def run():
        env = FaraAT2Env()
        env.reset(seed=2)
        out = [env.step(np.full(3, 0.3))[0] for _ in range(50)]
        client = env._sim.client
        env.close()
        return np.array(out), client

    drain_idle()
    fresh, c1 = run()
    assert c1 in idle_clients()
    # Same arm, other options: it gets c1's world, and leaves it in a NaN state.
    poisoned = FaraAT2Env()
    force_parameters(poisoned._batch, 0, **NAN_FORCE)
    assert poisoned._sim.client == c1
    poisoned.reset(seed=0)
    *_, info = poisoned.step(np.array([1.0, -1.0, 1.0]))
    assert info["termination_reason"] == "non-finite state"
    poisoned.close()
    again, c2 = run()
    assert c2 == c1
    np.testing.assert_array_equal(again, fresh)


@pytest.mark.parametrize("n_arms, layout", [(1, "bodies"), (5, "combined"), (5, "bodies"), (17, "combined"),
                                            (40, "combined")])
def test_world_step_gives_lone_arms_numbers_bit_for_bit(n_arms, layout):
    """``BulletWorld.step`` — one multibody of every arm (``combined``: one call each way
    for all arms) or one per arm (positional calls through map) — against lone arms, each
    in its own client, stepped by the plain keyword-argument calls: the same states, bit
    for bit, over random torques large enough to swing the arms through their whole
    range. 17 arms: the grid's second row; 40: two multibodies (31 arms per body at most)."""
    import pybullet as pb

    from fara_gym.sim import BulletWorld

    world = BulletWorld(0.001, [None] * n_arms, one_body_per_arm=layout == "bodies")
    assert (world.combined is not None) == (layout == "combined")
    if layout == "bodies":
        assert len(world.bodies) == n_arms
    if layout == "combined":
        assert len(world.combined) == -(-n_arms // 31)
    lone = [BulletWorld(0.001, [None]) for _ in range(n_arms)]
    rng = np.random.default_rng(n_arms)
    out, ref = np.empty((n_arms, 6)), np.empty((n_arms, 6))
    try:
        for _ in range(500):
            tau = rng.normal(0.0, 20.0, (n_arms, 3))
            world.step(tau, out)
            for i, (arm, forces) in enumerate(zip(lone, tau.tolist())):
                c, body = arm.client, arm.bodies[0]
                pb.setJointMotorControlArray(body, arm.joints, pb.TORQUE_CONTROL, forces=forces,
                                             physicsClientId=c)
                pb.stepSimulation(physicsClientId=c)
                states = pb.getJointStates(body, arm.joints, physicsClientId=c)
                ref[i] = [s[0] for s in states] + [s[1] for s in states]
            assert out.tobytes() == ref.tobytes()
        assert np.ptp(out[:, :3]) > 1.0  # the arms moved (the comparison is not of rest states)
    finally:
        world.close()
        for arm in lone:
            arm.close()


def test_a_world_of_different_arms_gives_each_lone_arms_numbers():
    # Arms built with different plants (a payload on some) share one multibody: each
    # subtree carries its own inertia, and each arm is the lone arm of its plant.
    from fara_gym.model import ArmParameters
    from fara_gym.sim import BulletWorld

    base = ArmParameters.from_urdf()
    params = [None, base.with_payload(5.0), None, base.with_payload(12.5)]
    world = BulletWorld(0.001, params)
    assert world.combined is not None and len(world.combined) == 1
    lone = [BulletWorld(0.001, [p]) for p in params]
    rng = np.random.default_rng(1)
    out, ref = np.empty((len(params), 6)), np.empty((1, 6))
    try:
        for _ in range(300):
            tau = rng.normal(0.0, 20.0, (len(params), 3))
            world.step(tau, out)
            for i, arm in enumerate(lone):
                arm.step(tau[i:i + 1], ref)
                assert out[i].tobytes() == ref[0].tobytes(), i
        assert not np.array_equal(out[0], out[1])  # the payload changed the arm it rides on
    finally:
        world.close()
        for arm in lone:
            arm.close()


def test_a_reused_idle_world_of_one_multibody_starts_as_a_fresh_one():
    # A closed world is kept idle and handed to the next world with the same arms (arms
    # back at q = q̇ = 0): one multibody of every arm must come back as one.
    from fara_gym.sim import BulletWorld, drain_idle

    drain_idle()
    first = BulletWorld(0.001, [None] * 3)
    client = first.client
    first.step(np.full((3, 3), 5.0), np.empty((3, 6)))
    first.close()
    again, fresh = BulletWorld(0.001, [None] * 3), None
    try:
        assert again.client == client and again.combined is not None
        drain_idle()
        fresh = BulletWorld(0.001, [None] * 3)
        a, b = np.empty((3, 6)), np.empty((3, 6))
        for k in range(50):
            tau = np.full((3, 3), float(k % 7))
            again.step(tau, a)
            fresh.step(tau, b)
            assert a.tobytes() == b.tobytes()
    finally:
        again.close()
        if fresh is not None:
            fresh.close()


def test_a_world_changing_an_arm_carries_every_other_arm_over_exactly():
    # replace_arm turns the one multibody into one per arm mid-run: the other arms go on
    # bit for bit as lone arms that never changed.
    from fara_gym.model import ArmParameters
    from fara_gym.sim import BulletWorld

    n = 4
    world = BulletWorld(0.001, [None] * n)
    lone = [BulletWorld(0.001, [None]) for _ in range(n)]
    rng = np.random.default_rng(0)
    out, ref = np.empty((n, 6)), np.empty((1, 6))
    try:
        for k in range(400):
            if k == 150:
                world.replace_arm(2, ArmParameters.from_urdf().with_payload(5.0))
                lone[2].replace_arm(0, ArmParameters.from_urdf().with_payload(5.0))
            tau = rng.normal(0.0, 20.0, (n, 3))
            world.step(tau, out)
            for i in range(n):
                lone[i].step(tau[i:i + 1], ref)
                assert out[i].tobytes() == ref[0].tobytes(), (k, i)
        assert world.combined is None
    finally:
        world.close()
        for arm in lone:
            arm.close()


def test_pybullets_own_dynamics_of_an_arm_of_a_world_are_a_lone_arms():
    # mass_matrix / inverse_dynamics (cross-checks) read arm i's block of the multibody.
    from fara_gym.sim import BulletWorld

    world, lone = BulletWorld(0.001, [None] * 3), BulletWorld(0.001, [None])
    q, qd, qdd = np.array([0.3, -0.7, 1.1]), np.array([0.5, -0.2, 0.9]), np.array([1.0, 2.0, -3.0])
    try:
        for arm in range(3):
            np.testing.assert_array_equal(world.mass_matrix(q, arm), lone.mass_matrix(q))
            np.testing.assert_array_equal(world.inverse_dynamics(q, qd, qdd, arm),
                                          lone.inverse_dynamics(q, qd, qdd))
    finally:
        world.close()
        lone.close()


def test_vector_reset_options_follow_the_single_env():
    venv = FaraAT2VectorEnv(num_envs=2)
    single = FaraAT2Env()
    q0 = np.array([0.1, -0.2, 0.3])
    obs, _ = venv.reset(seed=1, options={"initial_position": q0})
    obs1, _ = single.reset(seed=1, options={"initial_position": q0})
    np.testing.assert_array_equal(obs[0], obs1)
    np.testing.assert_array_equal(obs[1, :3], q0)
    with pytest.raises(ValueError, match="unknown key"):
        venv.reset(options={"initial_positon": q0})
    with pytest.raises(ValueError, match="max_position"):
        venv.reset(options={"initial_position": [[0.0, 0.0, 0.0], [9.0, 0.0, 0.0]]})
    with pytest.raises(ValueError, match=r"shape \(\), \(3,\) or \(2, 3\)"):
        venv.reset(options={"initial_position": np.zeros((3, 3))})
    venv.close()
    single.close()


def test_a_recorded_reset_rng_state_redoes_the_reset():
    """What agents.checkpoints needs for an exact resume: each arm's generator state at
    its latest reset, and a way back to it."""
    venv = FaraAT2VectorEnv(num_envs=2, reference="random", initial_position_noise=0.05)
    venv.reset(seed=3)
    first, _ = venv.reset()  # seedless: draws a new reference and start per arm
    states = venv.get_attr("reset_rng_state")
    assert all(s is not None for s in states)
    venv.reset()  # moves on
    for i, state in enumerate(states):
        venv.restore_reset_rng(i, state)
    again, _ = venv.reset()
    np.testing.assert_array_equal(again, first)
    venv.close()
