"""The compiled copies of ResidualVectorEnv's per-substep arithmetic
(agents.residual_kernels) against its numpy code, on every branch, bit for bit (the bytes
compared, so even the sign of a zero must agree); tests/agents/test_vector_residual.py
compares both paths with the per-env wrappers over whole episodes."""

from __future__ import annotations

import numpy as np
import pytest

from agents.config import ResidualConfig
from agents.residual_kernels import gate_kernel, shaping_kernel, torque_kernel
from agents.vector_residual import ResidualVectorEnv
from fara_gym.kernels import HAVE_NUMBA
from fara_gym.spaces import OBS
from fara_gym.vector_env import FaraAT2VectorEnv

pytestmark = pytest.mark.skipif(not HAVE_NUMBA, reason="the compiled copies need numba")

N = 8  # arms of one world (one nominal model: the whole-array map and its gather path)
GATES = {
    "no gate": dict(gate_error=None),
    "gate": dict(gate_error=1e-3),
    "dead band": dict(gate_error=1e-3, gate_floor=2e-4),
    "dead band per joint": dict(gate_error=1e-3, gate_floor=(2e-4, 5e-4, 0.0)),
}
OTHERS = {
    "plain": {},
    "active_after_s": dict(active_after_s=0.05),
    "restoring_only": dict(restoring_only=True),
    "filter": dict(residual_filter_s=0.01),
    "all": dict(active_after_s=0.05, restoring_only=True, residual_filter_s=0.01),
}


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _venv(space="decoupled", **options):
    config = ResidualConfig(scale=(10.0, 20.0, 5.0), residual_space=space, hide_residual=True,
                            action_penalty=0.01, log_error_weight=0.1, **options)
    venv = ResidualVectorEnv(FaraAT2VectorEnv(num_envs=N, autoreset_mode="Disabled"),
                             config=config)
    venv.reset(seed=0)
    return venv


def _observations(venv, rng, t_zero):
    """(N, 19) observations whose errors straddle every edge of the gate: inside and past
    the dead band, exactly on it, exactly where the gate opens fully, a NaN; times below,
    on and above the start of the residual."""
    obs = rng.normal(0.0, 1.0, (N, 19))
    err = rng.choice([-1.0, 1.0], (N, 3)) * rng.uniform(0.0, 3e-3, (N, 3))
    edges = [venv.gate_floor, venv.gate_floor + (venv.gate_error or 1e-3), np.zeros(3)]
    for i, edge in enumerate(edges):
        if rng.random() < 0.5:
            err[i] = edge
    if rng.random() < 0.3:
        err[3, rng.integers(3)] = np.nan
    if rng.random() < 0.3:
        err[4] = 0.0  # a closed gate on all three joints
    obs[:, OBS.q_ref] = rng.normal(0.0, 1.0, (N, 3))
    obs[:, OBS.q] = obs[:, OBS.q_ref] + err
    obs[:, OBS.time.start] = rng.choice([t_zero - 1e-3, t_zero, t_zero + 1e-3, 1.0], N)
    return obs


@pytest.mark.parametrize("others", list(OTHERS))
@pytest.mark.parametrize("gate", list(GATES))
def test_gate_kernel_is_the_numpy_gate(gate, others):
    venv = _venv(**GATES[gate], **OTHERS[others])
    rng = np.random.default_rng(1)
    for _ in range(30):
        obs = _observations(venv, rng, venv._t_zero)
        a = rng.uniform(-1.0, 1.0, (N, 3))
        want, want_zero = venv._gate(obs, a)
        res, zero = np.empty((N, 3)), np.empty(N, dtype=bool)
        gated = venv.gate_error is not None
        count = gate_kernel(obs, a, venv.scale, bool(venv.active_after_s), venv._t_zero,
                            venv.restoring_only, gated, venv.gate_error if gated else 1.0,
                            venv.gate_floor, venv._floor_on, res, zero)
        assert _same(res, want)
        want_zero = np.zeros(N, dtype=bool) if want_zero is None else want_zero
        assert _same(zero, want_zero) and count == want_zero.sum()
    venv.close()


def _numpy_action(venv, obs, a, live, all_live):
    # The numpy branch of ResidualVectorEnv.step for one substep.
    res = venv._residual(obs, a)
    if venv._filter_gain != 1.0:
        res = venv._last_residual + venv._filter_gain * (res - venv._last_residual)
    if all_live:
        venv._last_residual[:] = res
    else:
        venv._last_residual[live] = res[live]
    return (venv._base_tau + res) / venv.torque_limit


@pytest.mark.parametrize("space", ["decoupled", "acceleration", "torque"])
@pytest.mark.parametrize("others", list(OTHERS))
@pytest.mark.parametrize("gate", ["no gate", "dead band per joint"])
def test_the_compiled_substep_torque_is_the_numpy_one(gate, others, space):
    # Gate, map (numpy: every row, some rows, none) and torque_kernel together, with the
    # filter's memory updated for every arm or for the live ones only.
    venv = _venv(space, **GATES[gate], **OTHERS[others])
    rng = np.random.default_rng(2)
    counts = set()
    for k in range(40):
        obs = _observations(venv, rng, venv._t_zero)
        if k % 4 == 0:  # every row zero: before the residual starts, the gate closed
            obs[:, OBS.time.start] = venv._t_zero - 1.0
            obs[:, OBS.q] = obs[:, OBS.q_ref]
        elif k % 4 == 1:  # no row zero: after the start, every error past the dead band
            obs[:, OBS.time.start] = venv._t_zero + 1.0
            obs[:, OBS.q] = obs[:, OBS.q_ref] + 2e-3
        a = rng.uniform(-1.0, 1.0, (N, 3))
        live = rng.random(N) < 0.7 if k % 2 else np.ones(N, dtype=bool)
        all_live = bool(live.all())
        venv._base_tau = rng.normal(0.0, 20.0, (N, 3))
        memory = rng.normal(0.0, 1.0, (N, 3))
        venv._last_residual = memory.copy()
        want = _numpy_action(venv, obs, a, live, all_live)
        want_memory = venv._last_residual.copy()
        venv._last_residual = memory.copy()
        got = venv._fast_action(obs, a, live, all_live)
        assert _same(got, want) and _same(venv._last_residual, want_memory)
        zero = venv._gate(obs, a)[1]
        counts.add(0 if zero is None else int(zero.sum()))
    if venv.active_after_s or venv._floor_on:
        assert 0 in counts and N in counts and len(counts) > 2  # all, some and no rows zero
    venv.close()


@pytest.mark.parametrize("hide", [True, False])
@pytest.mark.parametrize("weights", [(0.01, 0.1, 0.0), (0.0, 0.0, 100.0), (0.01, 0.1, 5.0),
                                     (0.0, 0.0, 0.0)])
def test_shaping_kernel_is_the_numpy_shaping(weights, hide):
    action_penalty, log_weight, end_penalty = weights
    venv = _venv(termination_penalty=end_penalty)
    venv.action_penalty, venv.log_error_weight = action_penalty, log_weight
    shaping = bool(action_penalty or log_weight or end_penalty)
    rng = np.random.default_rng(3)
    for _ in range(30):
        reward = rng.normal(-1.0, 1.0, N)
        error = rng.normal(0.0, 1e-3, (N, 3)) * rng.choice([0.0, 1.0, 1e3], (N, 3))
        applied = rng.normal(0.0, 50.0, (N, 3))
        term, trunc = rng.random(N) < 0.2, rng.random(N) < 0.2
        a = rng.uniform(-1.0, 1.0, (N, 3))
        penalty = -action_penalty * (a[:, None, :] @ a[:, :, None])[:, 0, 0]
        obs = rng.normal(0.0, 1.0, (N, 19))
        venv._last_residual = rng.normal(0.0, 1.0, (N, 3))
        total0 = rng.normal(0.0, 1.0, N)
        want_total = total0 + (venv._shaped(reward, error, term, penalty) if shaping else reward)
        total, errors, torques = total0.copy(), np.empty((N, 3)), np.empty((N, 3))
        hidden, ended = np.empty((N, 19)) if hide else np.empty((0, 19)), np.empty(N, dtype=bool)
        logs = np.log10(1.0 + np.abs(error) / 1e-7)
        any_ended = shaping_kernel(reward, logs, term, trunc, shaping, venv.log_error_weight,
                                   penalty, venv.termination_penalty, total, error, applied,
                                   errors, torques, obs, venv._last_residual, hide, hidden, ended)
        assert _same(total, want_total) and _same(errors, error) and _same(torques, applied)
        assert _same(ended, term | trunc) and any_ended == (term | trunc).any()
        if hide:
            assert _same(hidden, venv._hidden(obs))
    venv.close()


def test_the_kernels_are_used_and_the_numpy_path_is_kept():
    # The compiled path is the default with numba; FARA_GYM_BACKEND=numpy keeps the numpy one.
    import os

    venv = _venv()
    assert venv._compiled
    venv.close()
    old = os.environ.get("FARA_GYM_BACKEND")
    os.environ["FARA_GYM_BACKEND"] = "numpy"
    try:
        venv = _venv()
        assert not venv._compiled
        venv.close()
    finally:
        if old is None:
            del os.environ["FARA_GYM_BACKEND"]
        else:
            os.environ["FARA_GYM_BACKEND"] = old
