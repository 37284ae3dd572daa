"""Plant readings (fara_gym.plants): the registry, the env option, and the URDF agreeing."""

from __future__ import annotations

import numpy as np
import pytest

from fara_gym import RobotModel
from fara_gym.disturbances import paper_disturbance
from fara_gym.env import FaraAT2Env
from fara_gym.model import ArmParameters
from fara_gym.plants import (ALL_FLIPS, AS_PRINTED, DEFAULT_PLANT, PLANTS, PRINTED_COM_M,
                             PlantReading, get_plant)
from fara_gym.references import paper_reference
from fara_gym.spaces import OBS

T = np.linspace(0.0, 30.0, 3001)


def test_as_printed_is_the_old_setup_bit_for_bit():
    # The RL results and the pretrained agent were made on this reading: it must stay
    # exactly what the project used before the plant option existed.
    assert np.array_equal(AS_PRINTED.com(), np.array(PRINTED_COM_M))
    assert np.array_equal(AS_PRINTED.initial_position(), [0.2, 0.1, 0.15])
    assert np.array_equal(AS_PRINTED.reference().position(T), paper_reference().position(T))
    assert np.array_equal(AS_PRINTED.disturbance(T), paper_disturbance(T))
    for t in (0.0, 0.123, 7.5, 29.999):
        assert np.array_equal(AS_PRINTED.disturbance(t), paper_disturbance(t))


def test_default_plant_is_in_the_urdf_and_the_model():
    # The URDF is the single source of the default arm: the model, the file and the
    # registry entry must hold the same numbers, exactly.
    default = PLANTS[DEFAULT_PLANT]
    file = ArmParameters.from_urdf()
    assert np.array_equal(file.com, default.com())
    assert np.array_equal(RobotModel().params.com, default.arm().com)
    assert np.array_equal(file.mass, default.arm().mass)


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_pybullet_plant_matches_the_model_for_every_plant(name):
    # The PyBullet body is loaded from the file (default) or a rewritten copy (others);
    # either way its mass matrix and gravity must be the model's. 1e-12 relative: the two
    # compute the same rigid-body sums in different orders (measured ~3e-16).
    env = FaraAT2Env(plant=name)
    try:
        rng = np.random.default_rng(0)
        for q in rng.uniform(-np.pi, np.pi, size=(5, 3)):
            w = env._sim.mass_matrix(q)
            assert np.allclose(w, env.model.mass_matrix(q), rtol=1e-12, atol=1e-12)
            g = env._sim.inverse_dynamics(q, np.zeros(3), np.zeros(3))
            assert np.allclose(g, env.model.gravity(q), rtol=1e-12, atol=1e-10)
    finally:
        env.close()


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_env_takes_task_and_disturbance_from_the_plant(name):
    plant = get_plant(name)
    env = FaraAT2Env(plant=name)
    try:
        obs, _ = env.reset(seed=0)
        assert np.array_equal(obs[OBS.q], plant.initial_position())
        assert np.array_equal(obs[OBS.q_ref], plant.reference().position(0.0))
        for k in range(3):
            obs, _, _, _, info = env.step(np.zeros(3))
            assert np.array_equal(info["disturbance_torque"], plant.disturbance(k * env.dt))
        assert np.allclose(obs[OBS.q_ref], plant.reference().position(3 * env.dt), rtol=0, atol=1e-15)
    finally:
        env.close()


def test_plants_differ_where_their_readings_differ():
    # Each registered reading must actually change what it claims to (a flip that the env
    # ignored would make two names the same plant).
    default = PLANTS[DEFAULT_PLANT]
    if default is AS_PRINTED:
        pytest.skip("the default is the printed reading")
    envs = [FaraAT2Env(plant=n) for n in ("as_printed", DEFAULT_PLANT)]
    try:
        q = np.array([0.3, -0.4, 0.5])
        g = [e.model.gravity(q) for e in envs]
        com_differs = not np.array_equal(AS_PRINTED.com(), default.com())
        assert (not np.allclose(g[0], g[1])) == com_differs
        obs = [e.reset(seed=0)[0] for e in envs]
        task_differs = AS_PRINTED.flips() != tuple(f for f in default.flips() if f.startswith("com"))
        assert task_differs == (not np.array_equal(obs[0][OBS.q] - obs[0][OBS.q_ref],
                                                   obs[1][OBS.q] - obs[1][OBS.q_ref])
                                or not np.array_equal(AS_PRINTED.disturbance(T), default.disturbance(T)))
    finally:
        for e in envs:
            e.close()


@pytest.mark.parametrize("flip", ALL_FLIPS)
def test_every_flip_round_trips_and_changes_one_thing(flip):
    r = AS_PRINTED.with_flips([flip])
    assert r.flips() == (flip,)
    assert r.with_flips([flip]).flips() == ()
    changed = [not np.array_equal(a, b) for a, b in (
        (r.com(), AS_PRINTED.com()), (r.initial_position(), AS_PRINTED.initial_position()),
        (r.reference().position(T), AS_PRINTED.reference().position(T)),
        (r.disturbance(T), AS_PRINTED.disturbance(T)))]
    assert sum(changed) == 1, changed


def test_reference_signs_are_the_printed_formula():
    # p_d,i = σ_cos a cos(ω t) + σ_const a, e.g. "−0.3 cos t − 0.3" for ref2.cos.
    r = AS_PRINTED.with_flips(["ref2.cos", "ref1.const"])
    p = r.reference().position(T)
    assert np.allclose(p[:, 0], 0.5 * np.cos(T / 2) + 0.5, rtol=0, atol=1e-15)
    assert np.allclose(p[:, 1], -0.3 * np.cos(T) - 0.3, rtol=0, atol=1e-15)
    assert np.allclose(p[:, 2], 0.2 * np.cos(T) - 0.2, rtol=0, atol=1e-15)


@pytest.mark.parametrize("bad", ["nope", "", None, 3, "AS_PRINTED"])
def test_bad_plant_name_is_refused_before_any_work(bad):
    with pytest.raises(ValueError, match="plant must be one of"):
        FaraAT2Env(plant=bad)


@pytest.mark.parametrize("kwargs, field", [
    ({"com_sign": ((1, 1, 1), (1, 1, 1))}, "com_sign"),
    ({"p0_sign": (1, 0, 1)}, "p0_sign"),
    ({"reference_cos_sign": (1, 1, 2)}, "reference_cos_sign"),
    ({"disturbance_sign": ((1, 1),) * 2}, "disturbance_sign"),
    ({"name": ""}, "name"),
])
def test_bad_reading_fields_are_named(kwargs, field):
    args = {"name": "x", **kwargs}
    with pytest.raises(ValueError, match=field):
        PlantReading(**args)


@pytest.mark.parametrize("bad", ["com4.x", "p0.0", "ref1.sin", "dist3.3", "garbage"])
def test_bad_flip_is_named(bad):
    with pytest.raises(ValueError, match="flip must be one of"):
        AS_PRINTED.with_flips([bad])


@pytest.mark.parametrize("command", ["reproduce", "evaluate"])
def test_cli_refuses_a_bad_plant_before_any_work(tmp_path, capsys, command):
    from fara_app.cli import main

    out = tmp_path / "out"
    extra = ["--controllers", "A4"] if command == "evaluate" else []
    assert main([command, "--plant", "nope", "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert "--plant" in err and "nope" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
