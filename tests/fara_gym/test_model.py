"""Tests of fara_gym.model: the batched rigid-body model W(q), Q(q, q̇), g(q).

Everything here runs on numpy alone except the PyBullet cross-checks, which build their
own ``BulletArm`` (imported inside the fixture, so the rest of the module never loads
PyBullet).

Tolerances are stated relative to the magnitude of the quantity compared (the largest
entry over the batch), because elementwise ``rtol`` is meaningless for entries that are
zero up to roundoff (e.g. W_12 at some poses, g_1 always). EPS is float64 machine
epsilon (2.2e-16).
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import fara_gym
from fara_gym.model import ArmParameters, RobotModel

EPS = np.finfo(np.float64).eps  # 2.22e-16
N_STATES = 50


def assert_close(actual, desired, rel: float, scale: float | None = None, err_msg: str = "") -> None:
    """|actual − desired| <= rel · scale elementwise; scale defaults to max |desired|."""
    desired = np.asarray(desired)
    if scale is None:
        scale = float(np.abs(desired).max())
    assert scale > 0, "comparison against an all-zero array would be vacuous"
    np.testing.assert_allclose(actual, desired, rtol=0.0, atol=rel * scale, err_msg=err_msg)


def random_states(n: int = N_STATES, seed: int = 0, shape: tuple[int, ...] | None = None):
    """q in [-π, π], q̇ in [-3, 3] rad/s, q̈ in [-5, 5] rad/s², each (*shape, 3)."""
    rng = np.random.default_rng(seed)
    shape = (n,) if shape is None else shape
    return (rng.uniform(-np.pi, np.pi, (*shape, 3)), rng.uniform(-3.0, 3.0, (*shape, 3)),
            rng.uniform(-5.0, 5.0, (*shape, 3)))


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel()


@pytest.fixture(scope="module")
def bullet_arm():
    from fara_gym.sim import BulletArm

    arm = BulletArm(dt=0.001)
    yield arm
    arm.close()


# ---------------------------------------------------------------------- fast vs reference
def test_fast_path_matches_reference_dynamics(model):
    q, qd, _ = random_states(200)
    w_ref, dw_ref, h_ref = model.reference_dynamics(q, qd)
    w, h = model.dynamics(q, qd)
    # The fast path is a least-squares fit of the reference path on an exact trig basis:
    # its residual is roundoff, measured ~2e-15 of max|W| (the construction check is
    # 1e-9). 1e-12 relative is >100x that roundoff and still catches any real
    # difference between the two derivations.
    rel = 1e-12
    assert_close(w, w_ref, rel, err_msg="dynamics() W")
    assert_close(model.mass_matrix(q), w_ref, rel, err_msg="mass_matrix")
    assert_close(h, h_ref, rel, err_msg="dynamics() h")
    assert_close(model.bias(q, qd), h_ref, rel, err_msg="bias")
    assert_close(model.mass_matrix_derivative(q), dw_ref, rel, err_msg="mass_matrix_derivative")
    # Q q̇ + g from the Christoffel matrix must give the same bias as dynamics()'s
    # contracted form (a third, algebraically different route to h).
    cqd = np.einsum("...ab,...b->...a", model.coriolis_matrix(q, qd), qd)
    assert_close(cqd + model.gravity(q), h_ref, rel, err_msg="Q q̇ + g")


def test_gravity_matches_reference_at_rest(model):
    q, _, _ = random_states(100, seed=3)
    _, _, h_ref = model.reference_dynamics(q, np.zeros_like(q))  # h(q, 0) = g(q)
    # Same fit-roundoff argument as above (g's basis coefficients sum to ~1.1 max|g|).
    assert_close(model.gravity(q), h_ref, 1e-12)


def test_inverse_and_forward_dynamics_are_inverses(model):
    q, qd, qdd = random_states(100, seed=4)
    tau = model.inverse_dynamics(q, qd, qdd)
    w, h = model.dynamics(q, qd)
    # τ = W q̈ + h by definition: one 3-term dot product per entry, a few ulps of max|τ|.
    assert_close(tau, (w @ qdd[..., None])[..., 0] + h, 1e-14)
    # The round trip goes through a 3x3 solve; its error is ≲ cond(W)·eps·|q̈| with
    # cond(W) < 20 over the workspace (measured max 17.4) → ~1e-14 of max|q̈|; 1e-12 is
    # the bound with a 100x margin for the residual τ − h being smaller than τ.
    assert_close(model.forward_dynamics(q, qd, tau), qdd, 1e-12)


# ---------------------------------------------------------------------- vs PyBullet
def test_mass_matrix_matches_pybullet(model, bullet_arm):
    q, _, _ = random_states(N_STATES, seed=10)
    for qi in q:
        w_pb = bullet_arm.mass_matrix(qi)
        w = model.mass_matrix(qi)
        # Both are exact float64 rigid-body algorithms (PyBullet: Featherstone CRBA; here:
        # Jacobian sums fitted on a trig basis) with different operation orders; measured
        # agreement ~3e-15 of ‖W‖. 1e-10 of ‖W‖ is immune to that roundoff yet ~1e6x
        # smaller than the effect of any real parameter mismatch (1 g of mass ≈ 1e-5).
        np.testing.assert_allclose(w, w_pb, rtol=0, atol=1e-10 * np.linalg.norm(w_pb),
                                   err_msg=f"q={qi}")


def test_inverse_dynamics_matches_pybullet(model, bullet_arm):
    q, qd, qdd = random_states(N_STATES, seed=11)
    for qi, qdi, qddi in zip(q, qd, qdd):
        tau_pb = bullet_arm.inverse_dynamics(qi, qdi, qddi)
        tau = model.inverse_dynamics(qi, qdi, qddi)
        # RNEA vs W q̈ + Q q̇ + g, both float64; measured ~1e-14 of ‖τ‖. Same 1e-10 argument
        # as for W (and it checks the Coriolis and gravity terms, the sign of g, and the
        # value of the gravity constant: 9.81 vs 9.8 would be a 1e-3 error).
        np.testing.assert_allclose(tau, tau_pb, rtol=0, atol=1e-10 * np.linalg.norm(tau_pb),
                                   err_msg=f"q={qi}, qd={qdi}, qdd={qddi}")


def test_payload_model_matches_pybullet_payload_plant():
    # The env's payload_mass plant is BulletArm(params=with_payload(m)), which rewrites the
    # URDF's <inertial> blocks; the model built from the same parameters must agree.
    from fara_gym.sim import BulletArm

    params = ArmParameters.from_urdf().with_payload(10.0)
    model = RobotModel(params)
    arm = BulletArm(dt=0.001, params=params)
    try:
        q, qd, qdd = random_states(20, seed=12)
        for qi, qdi, qddi in zip(q, qd, qdd):
            w_pb = arm.mass_matrix(qi)
            tau_pb = arm.inverse_dynamics(qi, qdi, qddi)
            # Same float64-vs-float64 argument as the payload-free cross-checks.
            np.testing.assert_allclose(model.mass_matrix(qi), w_pb, rtol=0,
                                       atol=1e-10 * np.linalg.norm(w_pb), err_msg=f"q={qi}")
            np.testing.assert_allclose(model.inverse_dynamics(qi, qdi, qddi), tau_pb, rtol=0,
                                       atol=1e-10 * np.linalg.norm(tau_pb), err_msg=f"q={qi}")
    finally:
        arm.close()


# ---------------------------------------------------------------------- structure
def test_mass_matrix_symmetric_positive_definite(model):
    q, _, _ = random_states(500, seed=20)
    w = model.mass_matrix(q)
    # W_ab and W_ba come from separately fitted basis coefficients: equal up to the fit's
    # roundoff (~1e-15 of max|W|); 1e-13 relative bounds that with margin.
    assert_close(w, np.swapaxes(w, -1, -2), 1e-13)
    eig = np.linalg.eigvalsh(w)
    # Positive definite by a margin far above roundoff (eps·max|W| ~ 2e-15), not just
    # "eigenvalues > 0": the smallest eigenvalue must exceed 1e-6 of the largest.
    assert eig.min() > 1e-6 * eig.max(), f"min eigenvalue {eig.min():.3e}"
    np.linalg.cholesky(w)  # raises LinAlgError if any W is not positive definite


def test_wdot_minus_2q_skew_symmetric_finite_difference(model):
    q, qd, _ = random_states(N_STATES, seed=21)
    step = 1e-6
    # Ẇ = dW/dt along q(t) = q + t q̇: central difference in t.
    wdot = (model.mass_matrix(q + step * qd) - model.mass_matrix(q - step * qd)) / (2 * step)
    s = wdot - 2.0 * model.coriolis_matrix(q, qd)
    # Error of the central difference: truncation h²/6·|d³W/dt³| (W is a trig polynomial
    # with frequencies ≤ 2 per joint, so along q̇ with |q̇| ≤ 3 the frequency is ≤ 12 and
    # |d³W/dt³| ≲ 12³·|W|max ≈ 2e4 → ~3e-9) plus roundoff eps·|W|max/h ≈ 2.4e-9; S + Sᵀ
    # doubles it. Measured 3.6e-9; atol 1e-7 is ~10x the estimated worst case.
    np.testing.assert_allclose(s + np.swapaxes(s, -1, -2), 0.0, rtol=0, atol=1e-7)
    # ...and it is not vacuous: Ẇ itself is O(10) here.
    assert np.abs(wdot).max() > 1.0


def test_wdot_minus_2q_skew_symmetric_exact(model):
    q, qd, _ = random_states(N_STATES, seed=22)
    wdot = np.einsum("...kab,...k->...ab", model.mass_matrix_derivative(q), qd)
    s = wdot - 2.0 * model.coriolis_matrix(q, qd)
    # Exact identity of the Christoffel form; only roundoff of sums of O(30) terms remains
    # (~30·eps ≈ 7e-15 absolute, measured 1.8e-15). atol 1e-12 is >100x that.
    np.testing.assert_allclose(s + np.swapaxes(s, -1, -2), 0.0, rtol=0, atol=1e-12)
    assert np.abs(wdot).max() > 1.0


def test_mass_matrix_derivative_matches_finite_difference(model):
    q, _, _ = random_states(N_STATES, seed=23)
    step = 1e-6
    dw = model.mass_matrix_derivative(q)
    for k in range(3):
        e = np.zeros(3)
        e[k] = step
        fd = (model.mass_matrix(q + e) - model.mass_matrix(q - e)) / (2 * step)
        # Per-axis central difference: truncation h²/6·|∂³W| ≲ 1e-12·8·|W|max (frequency ≤ 2)
        # ≈ 1e-11, roundoff eps·|W|max/h ≈ 2.4e-9; atol 1e-7 covers both with margin.
        np.testing.assert_allclose(dw[..., k, :, :], fd, rtol=0, atol=1e-7, err_msg=f"dW/dq{k + 1}")
    # The waist angle never enters W: ∂W/∂q1 is exactly zero by construction.
    assert np.array_equal(dw[..., 0, :, :], np.zeros_like(dw[..., 0, :, :]))


# ---------------------------------------------------------------------- nominal model
@pytest.mark.parametrize("mismatch", [0.15, 0.3])
def test_nominal_model_is_scaled_true_model(mismatch):
    env = fara_gym.FaraAT2Env(mismatch=mismatch)
    try:
        true, nominal = env.model, env.nominal_model
        s = 1.0 - mismatch
        q, qd, _ = random_states(200, seed=30)
        # W and g: both are one final float64 multiply of the same unscaled array by the
        # same s (true.scale is exactly 1.0), so they must be bitwise equal.
        assert np.array_equal(nominal.mass_matrix(q), s * true.mass_matrix(q))
        assert np.array_equal(nominal.gravity(q), s * true.gravity(q))
        assert np.array_equal(nominal.mass_matrix_derivative(q), s * true.mass_matrix_derivative(q))
        # Q and h: the nominal model applies s before the Christoffel sums, the test after,
        # which reorders ~10 roundings of terms ≤ 2 max|Q| → ≤ 20 eps relative (4.4e-15;
        # measured 2.8e-16). Elementwise rtol=1e-15 fails only on entries that are zero up
        # to roundoff, hence relative to max|Q|.
        assert_close(nominal.coriolis_matrix(q, qd), s * true.coriolis_matrix(q, qd), 20 * EPS)
        assert_close(nominal.bias(q, qd), s * true.bias(q, qd), 20 * EPS)
        assert nominal.scale == s and true.scale == 1.0
    finally:
        env.close()


def test_nominal_model_with_payload_excludes_payload():
    # With a payload the plant has the extra mass and the nominal model does not.
    env = fara_gym.FaraAT2Env(payload_mass=10.0)
    try:
        base = RobotModel(ArmParameters.from_urdf())
        q, _, _ = random_states(100, seed=31)
        assert np.array_equal(env.nominal_model.mass_matrix(q), 0.85 * base.mass_matrix(q))
        assert np.array_equal(env.nominal_model.gravity(q), 0.85 * base.gravity(q))
        assert env.model.params.mass[2] == pytest.approx(base.params.mass[2] + 10.0, rel=1e-15)
    finally:
        env.close()


def test_scaled_multiplies_and_composes(model):
    q, qd, _ = random_states(50, seed=32)
    half = model.scaled(0.5)
    # Multiplying by 0.5 is exact in binary floating point: bitwise equality.
    assert np.array_equal(half.mass_matrix(q), 0.5 * model.mass_matrix(q))
    assert np.array_equal(half.gravity(q), 0.5 * model.gravity(q))
    assert half.scaled(0.5).scale == 0.25 and model.scale == 1.0  # the original is untouched
    for bad in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(ValueError, match="factor"):
            model.scaled(bad)
        with pytest.raises(ValueError, match="scale"):
            RobotModel(scale=bad)


# ---------------------------------------------------------------------- batching
def _evaluate(model: RobotModel, q, qd, qdd) -> dict[str, np.ndarray]:
    w_ref, dw_ref, h_ref = model.reference_dynamics(q, qd)
    w, h = model.dynamics(q, qd)
    return {
        "mass_matrix": model.mass_matrix(q),
        "mass_matrix_derivative": model.mass_matrix_derivative(q),
        "gravity": model.gravity(q),
        "coriolis_matrix": model.coriolis_matrix(q, qd),
        "dynamics.W": w,
        "dynamics.h": h,
        "bias": model.bias(q, qd),
        "inverse_dynamics": model.inverse_dynamics(q, qd, qdd),
        "forward_dynamics": model.forward_dynamics(q, qd, qdd),  # qdd used as a torque
        "reference.W": w_ref,
        "reference.dW": dw_ref,
        "reference.h": h_ref,
        "tool_position": model.tool_position(q),
    }


TRAILING = {"mass_matrix": (3, 3), "mass_matrix_derivative": (3, 3, 3), "gravity": (3,),
            "coriolis_matrix": (3, 3), "dynamics.W": (3, 3), "dynamics.h": (3,), "bias": (3,),
            "inverse_dynamics": (3,), "forward_dynamics": (3,), "reference.W": (3, 3),
            "reference.dW": (3, 3, 3), "reference.h": (3,), "tool_position": (3,)}


@pytest.mark.parametrize("backend", ["numpy", pytest.param("numba", marks=pytest.mark.skipif(
    not fara_gym.kernels.HAVE_NUMBA, reason="numba not installed (the fast extra)"))])
@pytest.mark.parametrize("lead", [(), (1,), (2,), (5,), (2, 4), (64,)])
def test_batch_shapes_and_values(lead, backend, monkeypatch):
    # Same state, same numbers, whatever the batch it is in and whichever backend: every
    # sample of a batch equals that sample alone, bit for bit. (The numpy path once took
    # the 13-term basis sums as one (N, 13) BLAS product, rounded differently per N.)
    monkeypatch.setenv("FARA_GYM_BACKEND", backend)
    model = RobotModel()  # built after the variable is set: the backend is chosen at construction
    q, qd, qdd = random_states(shape=lead, seed=40)
    batch = _evaluate(model, q, qd, qdd)
    assert set(batch) == set(TRAILING)
    flat = [_evaluate(model, *(x.reshape(-1, 3)[i] for x in (q, qd, qdd)))
            for i in range(int(np.prod(lead, dtype=int)))]
    for name, value in batch.items():
        assert value.shape == lead + TRAILING[name], name
        assert value.dtype == np.float64, name
        loop = np.stack([f[name] for f in flat]).reshape(value.shape)
        np.testing.assert_array_equal(value, loop, err_msg=name)


def test_batch_broadcasts_list_input(model):
    # Plain lists are accepted and give the same numbers as arrays.
    q = [0.1, -0.2, 0.3]
    assert np.array_equal(model.mass_matrix(q), model.mass_matrix(np.array(q)))
    assert model.inverse_dynamics(q, [0, 0, 0], [0, 0, 0]).shape == (3,)


# ---------------------------------------------------------------------- pickling
@pytest.mark.parametrize("make", [RobotModel, lambda: RobotModel().scaled(0.85),
                                  lambda: RobotModel(ArmParameters.from_urdf().with_payload(5.0))],
                         ids=["true", "scaled", "payload"])
def test_model_pickle_round_trip(make):
    original = make()
    clone = pickle.loads(pickle.dumps(original))
    assert clone is not original and clone.scale == original.scale
    q, qd, qdd = random_states(20, seed=50)
    a, b = _evaluate(original, q, qd, qdd), _evaluate(clone, q, qd, qdd)
    for name in a:
        assert np.array_equal(a[name], b[name]), name  # same arrays in, same code: bitwise


# ---------------------------------------------------------------------- parameters
def _valid_kwargs() -> dict:
    p = ArmParameters.from_urdf()
    return {"joint_origins": p.joint_origins, "com": p.com, "mass": p.mass, "inertia": p.inertia}


@pytest.mark.parametrize("field, value, match", [
    ("mass", np.ones(2), "mass"),
    ("com", np.zeros((3, 2)), "com"),
    ("joint_origins", np.zeros(3), "joint_origins"),
    ("inertia", np.ones((2, 3)), "inertia"),
    ("mass", np.array([1.0, -1.0, 1.0]), "mass"),
    ("mass", np.array([1.0, 0.0, 1.0]), "mass"),
    ("mass", np.array([1.0, np.nan, 1.0]), "mass"),
    ("inertia", -np.ones((3, 3)), "inertia"),
    ("com", np.full((3, 3), np.inf), "com"),
])
def test_arm_parameters_validation(field, value, match):
    kwargs = _valid_kwargs()
    kwargs[field] = value
    with pytest.raises(ValueError, match=match):
        ArmParameters(**kwargs)


def test_arm_parameters_from_urdf_values():
    # The numbers of the paper, as written in the URDF.
    p = ArmParameters.from_urdf()
    assert np.array_equal(p.mass, [56.5, 35.6, 58.9])
    assert np.array_equal(p.joint_origins[:, 2], [0.0, 0.15, 0.255])
    assert np.array_equal(p.tool_offset, [0.0, 0.0, 0.41])


def test_with_payload_zero_leaves_model_unchanged(model):
    p = ArmParameters.from_urdf()
    p0 = p.with_payload(0.0)
    for name in ("joint_origins", "com", "mass", "inertia", "tool_offset"):
        # m·c/m with m = 58.9 happens to round back exactly, and 0 kg adds exact zeros.
        assert np.array_equal(getattr(p0, name), getattr(p, name)), name
    q, qd, _ = random_states(50, seed=60)
    m0 = RobotModel(p0)
    assert np.array_equal(m0.mass_matrix(q), model.mass_matrix(q))
    assert np.array_equal(m0.bias(q, qd), model.bias(q, qd))


def test_with_payload_increases_inertia(model):
    heavy = RobotModel(ArmParameters.from_urdf().with_payload(10.0))
    assert heavy.params.mass[2] == model.params.mass[2] + 10.0
    q, _, _ = random_states(1000, seed=61)
    dw = heavy.mass_matrix(q) - model.mass_matrix(q)
    # Shoulder and elbow rotate about the link y axis, which the dropped products of
    # inertia (ixz) do not touch: this block of ΔW is the payload's m·J_pᵀJ_p, PSD.
    # -1e-12 allows roundoff of a difference of O(10) matrices (~1e-14).
    assert np.linalg.eigvalsh(dw[..., 1:, 1:]).min() > -1e-12
    assert np.diagonal(dw[..., 1:, 1:], axis1=-2, axis2=-1).min() > 0.1  # measured ≥ 0.24
    assert np.trace(dw, axis1=-2, axis2=-1).min() > 0.0  # total inertia always grows
    # More gravity torque on the shoulder on average: the payload sits 0.41 m out.
    assert np.abs(heavy.gravity(q)[..., 1]).mean() > np.abs(model.gravity(q)[..., 1]).mean()


def test_with_payload_adds_kinetic_energy_for_every_velocity(model):
    # with_payload places the mass above link 3's CoM so no product of inertia is dropped;
    # then the payload model is exact and ΔW must be PSD.
    heavy = RobotModel(ArmParameters.from_urdf().with_payload(10.0))
    q, _, _ = random_states(1000, seed=61)
    dw = heavy.mass_matrix(q) - model.mass_matrix(q)
    # A rigidly attached mass adds ½ m |v|² ≥ 0 for every q̇: ΔW must be PSD.
    assert np.linalg.eigvalsh(dw).min() > -1e-12


def test_with_payload_rejects_negative_mass():
    p = ArmParameters.from_urdf()
    for bad in (-1.0, np.nan):
        with pytest.raises(ValueError, match="payload"):
            p.with_payload(bad)
