"""Declared contracts (issue 15) and the controllers' refusals of bad batches (issue 17).

- ``ControllerPolicy`` is an ABC whose public methods are final and whose ``_control`` is
  abstract; every controller satisfies ``fara_gym.protocols.PolicyWithInternals``, whose
  ``predict`` has the signature of SB3's ``PolicyPredictor``.
- ``predict`` refuses, with a ``ValueError`` that says what to do, an empty batch, an
  ``episode_start`` of the wrong shape and a change of batch size without ``reset()``.
"""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from controllers import ATDC, FTSMC, NTSMC, AFxTSMC, ComputedTorque, ControllerPolicy, ConventionalSMC
from controllers.base import PUBLIC_METHODS
from fara_gym.model import RobotModel
from fara_gym.protocols import PolicyPredictor, PolicyWithInternals
from fara_gym.spaces import OBS, OBS_DIM

CONTROLLERS = [FTSMC, NTSMC, ATDC, AFxTSMC, ComputedTorque, ConventionalSMC]


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel().scaled(0.85)


def _make(cls, model):
    return cls(model, 0.001, np.full(3, 1000.0))


def _obs(n: int, time: float = 0.5) -> np.ndarray:
    obs = np.zeros((n, OBS_DIM))
    obs[:, OBS.q] = [0.2, 0.1, 0.15]
    obs[:, OBS.time] = time
    return obs


# ---------------------------------------------------------------------- contracts
@pytest.mark.parametrize("name", PUBLIC_METHODS)
def test_public_methods_cannot_be_overridden(name):
    with pytest.raises(TypeError, match=f"overrides ControllerPolicy.{name}"):
        type("Bad", (ControllerPolicy,), {name: lambda self, *a, **k: None,
                                          "_control": lambda self, m, reset: m.h})


def test_control_is_abstract(model):
    class NoLaw(ControllerPolicy):
        pass

    with pytest.raises(TypeError, match="abstract"):
        NoLaw(model, 0.001, np.full(3, 1000.0))


@pytest.mark.parametrize("cls", CONTROLLERS, ids=lambda c: c.__name__)
def test_controllers_satisfy_the_protocols(cls, model):
    ctrl = _make(cls, model)
    assert isinstance(ctrl, PolicyPredictor) and isinstance(ctrl, PolicyWithInternals)
    ctrl.predict(_obs(2))
    assert {"torque"} <= set(ctrl.internals) and ctrl.internals["torque"].shape == (2, 3)
    assert not any(name in vars(cls) for name in PUBLIC_METHODS)


def test_protocol_matches_sb3_policy_predictor():
    type_aliases = pytest.importorskip("stable_baselines3.common.type_aliases")
    ours = inspect.signature(PolicyPredictor.predict).parameters
    theirs = inspect.signature(type_aliases.PolicyPredictor.predict).parameters
    assert list(ours) == list(theirs)
    assert [p.default for p in ours.values()] == [p.default for p in theirs.values()]
    controller = inspect.signature(ControllerPolicy.predict).parameters
    assert list(controller) == list(theirs)
    sac = pytest.importorskip("stable_baselines3").SAC
    assert issubclass(sac, PolicyPredictor)


# ---------------------------------------------------------------------- bad batches
@pytest.mark.parametrize("cls", CONTROLLERS, ids=lambda c: c.__name__)
def test_empty_batch_is_refused(cls, model):
    ctrl = _make(cls, model)
    for starts in (None, np.zeros(0, dtype=bool)):
        with pytest.raises(ValueError, match=r"empty batch \(shape \(0, 19\)\)"):
            ctrl.predict(np.zeros((0, OBS_DIM)), episode_start=starts)
    ctrl.predict(_obs(2))  # then a running batch: still refused, state untouched
    with pytest.raises(ValueError, match="empty batch"):
        ctrl.predict(np.zeros((0, OBS_DIM)))
    assert ctrl.n_envs == 2


@pytest.mark.parametrize("cls", CONTROLLERS, ids=lambda c: c.__name__)
@pytest.mark.parametrize("n, flags", [(3, np.zeros(2, bool)), (3, np.zeros(4, bool)),
                                      (3, np.zeros((3, 1), bool)), (3, True), (1, np.zeros(2, bool)),
                                      (2, [True])])
def test_episode_start_of_the_wrong_shape_is_refused(cls, n, flags, model):
    ctrl = _make(cls, model)
    expected = r"\(\) or \(1,\)" if n == 1 else rf"\({n},\)"
    with pytest.raises(ValueError, match=rf"episode_start must have shape {expected}.*got shape"):
        ctrl.predict(_obs(n), episode_start=flags)
    assert ctrl.n_envs == 0  # refused before any state was allocated


@pytest.mark.parametrize("cls", CONTROLLERS, ids=lambda c: c.__name__)
def test_episode_start_values_must_be_flags(cls, model):
    with pytest.raises(ValueError, match="booleans"):
        _make(cls, model).predict(_obs(2), episode_start=np.array([0.5, 1.0]))


@pytest.mark.parametrize("cls", CONTROLLERS, ids=lambda c: c.__name__)
@pytest.mark.parametrize("first, second", [(1, 3), (3, 2), ("single", 2), (2, "single")])
def test_changing_the_batch_size_needs_reset(cls, first, second, model):
    def batch(n):
        return _obs(1)[0] if n == "single" else _obs(n)

    ctrl = _make(cls, model)
    ctrl.predict(batch(first))
    with pytest.raises(ValueError, match=r"call reset\(\) before changing the batch size"):
        ctrl.predict(batch(second))
    ctrl.reset()
    action, _ = ctrl.predict(batch(second))
    fresh, _ = _make(cls, model).predict(batch(second))
    np.testing.assert_array_equal(action, fresh)  # reset() gave fresh episodes


@pytest.mark.parametrize("cls", CONTROLLERS, ids=lambda c: c.__name__)
def test_accepted_episode_start_forms(cls, model):
    # One flag per environment; a single observation (or a batch of one) also takes a
    # scalar flag. All forms mean the same.
    outs = []
    for obs, flags in ((_obs(1)[0], True), (_obs(1)[0], np.array([True])), (_obs(1), np.array([1])),
                       (_obs(1), True)):
        action, _ = _make(cls, model).predict(obs, episode_start=flags)
        outs.append(np.reshape(action, 3))
    for out in outs[1:]:
        np.testing.assert_array_equal(out, outs[0])


def test_rollout_is_typed_against_the_protocols(model):
    from fara_gym.env import FaraAT2Env
    from fara_gym.experiments.rollout import rollout

    class Zero:  # a PolicyPredictor without internals
        def predict(self, observation, state=None, episode_start=None, deterministic=False):
            return np.zeros((len(observation), 3)), None

    env = FaraAT2Env()
    try:
        assert isinstance(Zero(), PolicyPredictor) and not isinstance(Zero(), PolicyWithInternals)
        assert rollout(env, Zero(), 0.003)["steps"] == 3
        with pytest.raises(ValueError, match="exposes no internals"):
            rollout(env, Zero(), 0.003, internals=("s",))
        trace = rollout(env, AFxTSMC.from_env(env), 0.003, internals=("s",))
        assert trace["s"].shape == (3, 3)
    finally:
        env.close()


@pytest.mark.parametrize("cls", CONTROLLERS, ids=lambda c: c.__name__)
def test_compute_torque_needs_the_state_predict_allocates(cls, model):
    ctrl = _make(cls, model)
    with pytest.raises(ValueError, match="call predict"):
        ctrl.compute_torque(_obs(2), np.ones(2, dtype=bool))
    ctrl.predict(_obs(2))
    assert ctrl.compute_torque(_obs(2), np.zeros(2, dtype=bool)).shape == (2, 3)
    with pytest.raises(ValueError, match="allocated for 2"):
        ctrl.compute_torque(_obs(3), np.zeros(3, dtype=bool))
