"""agents.composition: its compiled loops against the same functions run by numpy on
whole arrays, on every branch, bit for bit (the bytes compared, so even the sign of a
zero must agree); tests/agents/test_vector_residual.py compares both paths with the
per-env wrappers over whole episodes."""

from __future__ import annotations

import numpy as np
import pytest

from agents.config import ResidualConfig
from controllers.laws import as_struct
from agents.composition import log_error, shaping_kernel
from agents.vector_residual import ResidualVectorEnv
from fara_gym.kernels import HAVE_NUMBA
from fara_gym.spaces import OBS
from fara_gym.vector_env import FaraAT2VectorEnv

pytestmark = pytest.mark.skipif(not HAVE_NUMBA, reason="the compiled loops need numba")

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


def _both(venv, method, *args):
    """``venv._composition.method(*args)`` on the numpy path and on the compiled one, each
    from the same filter memory: (numpy's result and memory, compiled result and memory)."""
    comp, memory = venv._composition, venv._composition.last.copy()
    out = []
    for compiled in (False, True):
        comp.compiled, comp.last = compiled, memory.copy()
        out.append((getattr(comp, method)(*args), comp.last.copy()))
    return out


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
    floor = venv._composition.floor
    edges = [floor, floor + (venv.config.gate_error or 1e-3), np.zeros(3)]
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
def test_the_compiled_gate_is_the_numpy_gate(gate, others):
    venv = _venv(**GATES[gate], **OTHERS[others])
    rng = np.random.default_rng(1)
    for _ in range(30):
        obs = _observations(venv, rng, venv._composition.p.t_zero)
        a = rng.uniform(-1.0, 1.0, (N, 3))
        (want, _), (got, _) = _both(venv, "gated", obs, a)
        assert _same(got[0], want[0]) and _same(got[1], want[1]) and got[2] == want[2] == want[1].sum()
    venv.close()


@pytest.mark.parametrize("space", ["decoupled", "acceleration", "torque"])
@pytest.mark.parametrize("others", list(OTHERS))
@pytest.mark.parametrize("gate", ["no gate", "dead band per joint"])
def test_the_compiled_substep_torque_is_the_numpy_one(gate, others, space):
    # Gate, map (numpy: every row, some rows, none) and the filter together, with the
    # filter's memory updated for every arm or for the live ones only.
    venv = _venv(space, **GATES[gate], **OTHERS[others])
    t_zero = venv._composition.p.t_zero
    rng = np.random.default_rng(2)
    counts = set()
    for k in range(40):
        obs = _observations(venv, rng, t_zero)
        if k % 4 == 0:  # every row zero: before the residual starts, the gate closed
            obs[:, OBS.time.start] = t_zero - 1.0
            obs[:, OBS.q] = obs[:, OBS.q_ref]
        elif k % 4 == 1:  # no row zero: after the start, every error past the dead band
            obs[:, OBS.time.start] = t_zero + 1.0
            obs[:, OBS.q] = obs[:, OBS.q_ref] + 2e-3
        a = rng.uniform(-1.0, 1.0, (N, 3))
        live = rng.random(N) < 0.7 if k % 2 else np.ones(N, dtype=bool)
        base_tau = rng.normal(0.0, 20.0, (N, 3))
        venv._composition.last[:] = rng.normal(0.0, 1.0, (N, 3))
        (want, want_memory), (got, memory) = _both(venv, "action", obs, a, base_tau, live,
                                                   bool(live.all()), venv._map)
        assert _same(got, want) and _same(memory, want_memory)
        counts.add(int(venv._composition.gated(obs, a)[2]))
    if venv.config.active_after_s or venv._composition.p.use_floor:
        assert 0 in counts and N in counts and len(counts) > 2  # all, some and no rows zero
    venv.close()


@pytest.mark.parametrize("hide", [True, False])
@pytest.mark.parametrize("weights", [(0.01, 0.1, 0.0), (0.0, 0.0, 100.0), (0.01, 0.1, 5.0),
                                     (0.0, 0.0, 0.0)])
def test_the_compiled_shaping_is_the_numpy_shaping(weights, hide):
    action_penalty, log_weight, end_penalty = weights
    venv = _venv(termination_penalty=end_penalty)
    comp = venv._composition
    comp.p = comp.p._replace(log_weight=log_weight, shaping=bool(action_penalty or log_weight or end_penalty))
    comp.struct = as_struct(comp.p)
    rng = np.random.default_rng(3)
    for _ in range(30):
        reward = rng.normal(-1.0, 1.0, N)
        error = rng.normal(0.0, 1e-3, (N, 3)) * rng.choice([0.0, 1.0, 1e3], (N, 3))
        applied = rng.normal(0.0, 50.0, (N, 3))
        term, trunc = rng.random(N) < 0.2, rng.random(N) < 0.2
        a = rng.uniform(-1.0, 1.0, (N, 3))
        penalty = -action_penalty * (a[:, None, :] @ a[:, :, None])[:, 0, 0]
        obs = rng.normal(0.0, 1.0, (N, 19))
        comp.last[:] = rng.normal(0.0, 1.0, (N, 3))
        total0 = rng.normal(0.0, 1.0, N)
        want_total = total0 + comp.reward(reward, error, term, penalty)
        total, errors, torques = total0.copy(), np.empty((N, 3)), np.empty((N, 3))
        hidden, ended = np.empty((N, 19)) if hide else np.empty((0, 19)), np.empty(N, dtype=bool)
        logs = log_error(error) if comp.p.shaping else error
        any_ended = shaping_kernel(reward, logs, term, trunc, penalty, comp.struct, total, error,
                                   applied, errors, torques, obs, comp.last, hide, hidden, ended)
        assert _same(total, want_total) and _same(errors, error) and _same(torques, applied)
        assert _same(ended, term | trunc) and any_ended == (term | trunc).any()
        if hide:
            assert _same(hidden, comp.hidden(obs))
    venv.close()


def test_the_compiled_loops_are_used_and_the_numpy_path_is_kept():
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
