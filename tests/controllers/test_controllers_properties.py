"""Property tests of every controller's ``predict`` over the documented state ranges,
singular points included. Unit tests: the nominal model only, no PyBullet.

Ranges: q ∈ [−π, π], q̇ ∈ [−10, 10] rad/s, q_d, q̇_d ∈ [−1, 1], p̈_d ∈ [−5, 5] rad/s²,
previous torque ∈ [−500, 500] N·m, t ∈ [0, 30] s. Each joint is either generic or sits
on a singular point of the laws:
- ``"e1_zero"``: q = q_d exactly, q̇ ≠ q̇_d (|e1|^(ω1−1) in A1, |e1|^(μ1−1) in A4);
- ``"upsilon_zero"``: q̇_d = 0 and q̇ = −ψ1 [e1]^μ1, so A4's Υ = ψ1 [e1]^μ1 + ė1 is exactly
  0 while e1 ≠ 0 (|Υ|^(1 − 1/ρ1) in S⁻¹ is unbounded there);
- ``"rest"``: e1 = ė1 = 0 (every sign(s) at 0).

Each test runs on both backends of the hot path (``fara_gym.kernels``): the numpy
reference and, when numba is installed, the compiled model and A4 kernels.
"""

from __future__ import annotations

import contextlib
import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers import ATDC, FTSMC, NTSMC, AFxTSMC, AFxTSMCConfig, ComputedTorque
from controllers.laws import spow
from fara_gym.kernels import HAVE_NUMBA
from fara_gym.model import ArmParameters, RobotModel
from fara_gym.spaces import OBS, OBS_DIM

CONTROLLERS = [FTSMC, NTSMC, ATDC, AFxTSMC, ComputedTorque]
IDS = [cls.__name__ for cls in CONTROLLERS]
BACKENDS = ["numpy", pytest.param("numba", marks=pytest.mark.skipif(
    not HAVE_NUMBA, reason="numba is not installed"))]
LIMIT = np.full(3, 1000.0)
A4 = AFxTSMCConfig()
KINDS = ("generic", "e1_zero", "upsilon_zero", "rest")


def _floats(low: float, high: float):
    return st.floats(low, high, allow_nan=False, allow_infinity=False)


def _vec(low: float, high: float):
    return st.lists(_floats(low, high), min_size=3, max_size=3).map(np.array)


@st.composite
def observations(draw) -> np.ndarray:
    obs = np.empty(OBS_DIM)
    obs[OBS.q] = draw(_vec(-np.pi, np.pi))
    obs[OBS.qd] = draw(_vec(-10.0, 10.0))
    obs[OBS.q_ref] = draw(_vec(-1.0, 1.0))
    obs[OBS.qd_ref] = draw(_vec(-1.0, 1.0))
    obs[OBS.qdd_ref] = draw(_vec(-5.0, 5.0))
    obs[OBS.torque] = draw(_vec(-500.0, 500.0))
    obs[OBS.time] = draw(_floats(0.0, 30.0))
    q, qd, q_ref, qd_ref = (OBS.q.start, OBS.qd.start, OBS.q_ref.start, OBS.qd_ref.start)
    for j, kind in enumerate(draw(st.lists(st.sampled_from(KINDS), min_size=3, max_size=3))):
        if kind in ("e1_zero", "rest"):
            obs[q + j] = obs[q_ref + j]
        if kind == "rest":
            obs[qd + j] = obs[qd_ref + j]
        if kind == "upsilon_zero":
            obs[qd_ref + j] = 0.0
            # The controller computes e1 = q − q_d and ė1 = q̇ − 0 = q̇ with the same
            # operations, so Υ = ψ1 [e1]^μ1 + q̇ is exactly 0 in floating point.
            e1 = obs[q + j] - obs[q_ref + j]
            obs[qd + j] = -(A4.psi1 * spow(np.array([e1]), A4.mu1))[0]
    return obs


@contextlib.contextmanager
def _backend(name: str):
    """FARA_GYM_BACKEND = name while models and controllers are built (they read it then)."""
    old = os.environ.get("FARA_GYM_BACKEND")
    os.environ["FARA_GYM_BACKEND"] = name
    try:
        yield
    finally:
        if old is None:
            del os.environ["FARA_GYM_BACKEND"]
        else:
            os.environ["FARA_GYM_BACKEND"] = old


_NOMINAL: dict[str, RobotModel] = {}


def _controller(cls, backend: str):
    with _backend(backend):
        if backend not in _NOMINAL:
            _NOMINAL[backend] = RobotModel(ArmParameters.from_urdf()).scaled(0.85)
        return cls(_NOMINAL[backend], 0.001, LIMIT)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
@settings(max_examples=100, deadline=None)
@given(first=observations(), second=observations())
def test_actions_are_finite(cls, backend, first, second):
    """The first call of an episode and the next one (observers, the time-delay estimate
    and the adaptive gains now carry the first call's state) both give finite actions."""
    controller = _controller(cls, backend)
    for k, obs in enumerate((first, second)):
        action, _ = controller.predict(obs, episode_start=np.array([k == 0]))
        assert action.shape == (3,)
        assert np.all(np.isfinite(action)), (k, obs, action)
        for key, value in controller.internals.items():
            assert np.all(np.isfinite(value)), key


@pytest.mark.parametrize("backend", BACKENDS)
@settings(max_examples=100, deadline=None)
@given(e1=_floats(-np.pi - 1.0, np.pi + 1.0).filter(lambda x: x != 0.0), obs=observations())
def test_afxtsmc_at_upsilon_zero(backend, e1, obs):
    """Υ = 0 with e1 ≠ 0 on every joint at once: the floored S⁻¹ keeps the torque finite,
    and the singular point is really hit: the numpy path computes ψ1 [e1]^μ1 with the same
    operations as this test, so Υ = 0 exactly; the numba kernel's pow differs by an ulp
    (measured |Υ| up to 2.2e-16 with ψ1 |e1|^μ1 ≤ 1.3), so there |Υ| ≤ 1e-15 (4.5x),
    nine decades below the 1e-3 floor. (test_every_joint_singular_at_once hits Υ = 0
    exactly on both, with |e1| = 1.)"""
    obs[OBS.q_ref] = np.clip(obs[OBS.q] - e1, -1.0, 1.0)
    e = obs[OBS.q] - obs[OBS.q_ref]
    obs[OBS.qd_ref] = 0.0
    obs[OBS.qd] = -A4.psi1 * spow(e, A4.mu1)
    controller = _controller(AFxTSMC, backend)
    for k in range(2):
        action, _ = controller.predict(obs, episode_start=np.array([k == 0]))
        assert np.all(np.isfinite(action))
        upsilon = controller.internals["upsilon"][0]
        if backend == "numpy":
            np.testing.assert_array_equal(upsilon, np.zeros(3))
        else:
            assert np.all(np.abs(upsilon) <= 1e-15)


# Batch == one at a time. numba: bitwise (the kernels loop over the batch row by row;
# measured equal over 1000 random batches). numpy: not bitwise, because the nominal model
# evaluates W, h as one BLAS matrix product over the batch, whose summation order differs
# for 1 row and for n rows (see test_controllers_interface.py). Measured over 1000 random
# batches of 2–5 (first and second call, singular points included): max |Δaction| 7.1e-15
# (A4; 2e-16 to 4.4e-15 for the others), at actions up to ~27 (ulp 3.6e-15). Bound:
# 5e-14 (7x).
BATCH_ATOL = {"numpy": 5e-14, "numba": 0.0}


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_batch_equals_single(cls, backend, data):
    n = data.draw(st.integers(1, 5), label="n")
    first = np.stack([data.draw(observations()) for _ in range(n)])
    second = np.stack([data.draw(observations()) for _ in range(n)])
    batch = _controller(cls, backend)
    batch_first, _ = batch.predict(first)  # a new batch size starts every slot's episode
    batch_second, _ = batch.predict(second, episode_start=np.zeros(n, dtype=bool))
    assert batch_first.shape == batch_second.shape == (n, 3)
    for i in range(n):
        single = _controller(cls, backend)
        a1, _ = single.predict(first[i], episode_start=np.array([True]))
        a2, _ = single.predict(second[i], episode_start=np.array([False]))
        np.testing.assert_allclose(batch_first[i], a1, rtol=0, atol=BATCH_ATOL[backend])
        np.testing.assert_allclose(batch_second[i], a2, rtol=0, atol=BATCH_ATOL[backend])


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
@pytest.mark.parametrize("kind", KINDS[1:])
def test_every_joint_singular_at_once(cls, kind, backend):
    """The corners that random draws reach only by chance: all three joints on the same
    singular point, at the first and later calls. For Υ = 0, |e1| = 1 and dyadic
    references make every operation exact (1^μ1 = 1 in any pow), so Υ = 0 exactly on
    both backends."""
    rng = np.random.default_rng(3)
    obs = np.empty(OBS_DIM)
    obs[OBS.q_ref] = [0.25, -0.5, 0.125]
    obs[OBS.qd_ref] = rng.uniform(-1.0, 1.0, 3)
    obs[OBS.qdd_ref] = rng.uniform(-5.0, 5.0, 3)
    obs[OBS.torque] = rng.uniform(-500.0, 500.0, 3)
    obs[OBS.time] = 1.0
    obs[OBS.q] = obs[OBS.q_ref] + ([1.0, -1.0, 1.0] if kind == "upsilon_zero" else 0.0)
    obs[OBS.qd] = obs[OBS.qd_ref] + 2.0  # e1 = 0, ė1 ≠ 0
    if kind == "rest":
        obs[OBS.qd] = obs[OBS.qd_ref]
    if kind == "upsilon_zero":
        obs[OBS.qd_ref] = 0.0
        obs[OBS.qd] = -A4.psi1 * spow(obs[OBS.q] - obs[OBS.q_ref], A4.mu1)
    controller = _controller(cls, backend)
    for k in range(3):
        action, _ = controller.predict(obs, episode_start=np.array([k == 0]))
        assert np.all(np.isfinite(action)), (k, action)
    e1 = obs[OBS.q] - obs[OBS.q_ref]
    assert np.all(e1 != 0.0) if kind == "upsilon_zero" else np.all(e1 == 0.0)
    if cls is AFxTSMC and kind == "upsilon_zero":
        np.testing.assert_array_equal(controller.internals["upsilon"][0], np.zeros(3))
