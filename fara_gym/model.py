"""Rigid-body model of the FARA-AT2 arm: W(q), Q(q, qd), g(q), batched, without PyBullet.

The numbers come from the same URDF the PyBullet plant loads (see ``urdf/fara_at2.urdf``
for every kinematic assumption), so the plant and the controllers' model cannot drift
apart. The controller's *nominal* model is the same object with ``scale = 1 - mismatch``:
the paper's Ŵ = 0.85 W, Q̂ = 0.85 Q, ĝ = 0.85 g.

Method (reference path): Jacobians of every link's CoM and angular velocity, their exact
partial derivatives with respect to q (closed form for revolute joints), and from them
the mass matrix, its derivative and the Christoffel-form Coriolis matrix. Fast path (what
the public methods use): the same W and g written exactly on a basis of 13 trigonometric
functions, fitted from the reference path at construction. The topology is fixed (waist
about base z, shoulder and elbow about parallel horizontal y axes); the link geometry and
inertia are parameters.

All functions accept arrays with any leading batch shape ``(...)``: ``q`` and ``qd`` are
``(..., 3)`` [rad, rad/s], matrices come back as ``(..., 3, 3)``.
"""

from __future__ import annotations

import copy
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fara_gym import kernels
from fara_gym.assets import URDF_PATH
from fara_gym.validation import check_number

N_JOINTS = 3
GRAVITY = 9.81  # m/s², the same constant the PyBullet plant uses

# Joint axes in their parent (= child) link frames, the topology the closed-form
# rotations below assume; the URDF parser checks the file against it.
_AXES = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
_LOWER = np.tril(np.ones((N_JOINTS, N_JOINTS), dtype=bool))  # [i, j]: j <= i


def _cross(a: NDArray, b: NDArray) -> NDArray:
    # np.cross is ~5x slower than this on small arrays and this is the hot path.
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


def _skew(v: NDArray) -> NDArray:
    z = np.zeros_like(v[..., 0])
    return np.stack(
        (
            np.stack((z, -v[..., 2], v[..., 1]), axis=-1),
            np.stack((v[..., 2], z, -v[..., 0]), axis=-1),
            np.stack((-v[..., 1], v[..., 0], z), axis=-1),
        ),
        axis=-2,
    )


@dataclass(frozen=True)
class ArmParameters:
    """Geometry and inertia of the three links.

    Attributes:
        joint_origins: (3, 3) origin of joint i in its parent's frame [m].
        com: (3, 3) centre of mass of link i in its own frame [m].
        mass: (3,) link masses [kg].
        inertia: (3, 3) principal inertias (ixx, iyy, izz) of link i about its CoM, axes
            parallel to the link frame [kg·m²].
        tool_offset: (3,) tool point in link 3's frame [m] (the paper's l3 along z).
    """

    joint_origins: NDArray[np.float64]
    com: NDArray[np.float64]
    mass: NDArray[np.float64]
    inertia: NDArray[np.float64]
    tool_offset: NDArray[np.float64] = field(default_factory=lambda: np.array([0.0, 0.0, 0.41]))

    def __post_init__(self) -> None:
        for name, shape in (("joint_origins", (3, 3)), ("com", (3, 3)), ("mass", (3,)),
                            ("inertia", (3, 3)), ("tool_offset", (3,))):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != shape or not np.all(np.isfinite(value)):
                raise ValueError(f"{name} must be a finite array of shape {shape}, got {value!r}")
            object.__setattr__(self, name, value)
        if np.any(self.mass <= 0):
            raise ValueError(f"mass must be > 0 for every link, got {self.mass}")
        if np.any(self.inertia <= 0):
            raise ValueError(f"inertia must be > 0 on every axis, got {self.inertia}")

    @classmethod
    def from_urdf(cls, path: str | Path = URDF_PATH) -> ArmParameters:
        """Read the three actuated links of the FARA-AT2 URDF (parsed once per file
        version and process; each call returns fresh arrays)."""
        stat = Path(path).stat()
        key = (str(Path(path).resolve()), stat.st_mtime_ns, stat.st_size)
        if key not in _URDF_CACHE:
            _URDF_CACHE[key] = cls._parse_urdf(path)
        return cls(*(np.array(a) for a in _URDF_CACHE[key]))

    @classmethod
    def _parse_urdf(cls, path: str | Path) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        root = ET.parse(path).getroot()
        links = {link.get("name"): link for link in root.findall("link")}
        joints = [j for j in root.findall("joint") if j.get("type") in ("revolute", "continuous")]
        if len(joints) != N_JOINTS:
            raise ValueError(f"{path}: expected {N_JOINTS} actuated joints, found {len(joints)}")

        def vec(elem: ET.Element | None, attr: str = "xyz") -> NDArray:
            text = elem.get(attr) if elem is not None else None
            return np.zeros(3) if text is None else np.array([float(x) for x in text.split()])

        origins, coms, masses, inertias = [], [], [], []
        for joint, axis in zip(joints, _AXES):
            if not np.allclose(vec(joint.find("axis")), axis):
                raise ValueError(f"{path}: joint {joint.get('name')} axis must be {axis}")
            origins.append(vec(joint.find("origin")))
            inertial = links[joint.find("child").get("link")].find("inertial")
            coms.append(vec(inertial.find("origin")))
            masses.append(float(inertial.find("mass").get("value")))
            tensor = inertial.find("inertia")
            inertias.append([float(tensor.get(k)) for k in ("ixx", "iyy", "izz")])
        return np.array(origins), np.array(coms), np.array(masses), np.array(inertias)

    def with_payload(self, mass: float, height: float = 0.41) -> ArmParameters:
        """Parameters with a point mass [kg] rigidly fixed to link 3, ``height`` [m] along
        its z axis, directly above link 3's CoM: at (com_x, com_y, height) in link 3's frame.

        Placing it on the line through the CoM parallel to z keeps every shift of the
        parallel-axis theorem along z, so the combined link has no product of inertia and
        stays exactly representable by principal inertias (which is all the model and the
        URDF hold); a mass on the tool axis itself, 5.5 cm from the CoM, would add
        ixz ≈ 0.15 kg·m² that would be silently dropped.
        """
        if not mass >= 0:
            raise ValueError(f"payload mass must be >= 0 kg, got {mass}")
        if not np.isfinite(height):
            raise ValueError(f"payload height must be finite, got {height}")
        offset = np.array([self.com[2, 0], self.com[2, 1], float(height)])
        m3 = self.mass[2] + mass
        c3 = (self.mass[2] * self.com[2] + mass * offset) / m3
        d_old, d_new = self.com[2] - c3, offset - c3  # both along z only
        shift = lambda d, m: m * (np.sum(d**2) - d**2)  # noqa: E731  (parallel axes)
        i3 = self.inertia[2] + shift(d_old, self.mass[2]) + shift(d_new, mass)
        return replace(self, com=np.vstack([self.com[:2], c3]),
                       mass=np.array([*self.mass[:2], m3]),
                       inertia=np.vstack([self.inertia[:2], i3]))


_URDF_CACHE: dict[tuple, tuple[NDArray, NDArray, NDArray, NDArray]] = {}
# Fitted basis coefficients (c_W, c_g) by link parameters: the fit is exact and depends on
# nothing else, so every model of the same arm shares one (read-only) copy.
_FIT_CACHE: dict[bytes, tuple[NDArray, NDArray]] = {}


def _christoffel(dw: NDArray, qd: NDArray) -> NDArray:
    """Q_ab = Σ_c ½ (∂W_ab/∂q_c + ∂W_ac/∂q_b − ∂W_bc/∂q_a) q̇_c from ∂W/∂q (..., c, a, b)."""
    t1 = np.einsum("...cab,...c->...ab", dw, qd)
    t2 = np.einsum("...bac,...c->...ab", dw, qd)
    t3 = np.einsum("...abc,...c->...ab", dw, qd)
    return 0.5 * (t1 + t2 - t3)


def trig_basis(q: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """The 13 functions spanning W(q) and g(q), and their derivatives in q2 and q3
    (``kernels.trig_basis_terms``): φ = [1, cos θ_k, sin θ_k] for
    θ = (q2, q2+q3, 2q2, 2(q2+q3), 2q2+q3, q3): (..., 13) each."""
    return tuple(np.stack(np.broadcast_arrays(*terms), axis=-1)
                 for terms in kernels.trig_basis_terms(q[..., 1], q[..., 2]))


def _rows_times(phi: NDArray, coef: NDArray) -> NDArray:
    """φ (..., 13) times the basis coefficients (13, k) → (..., k), one row at a time.

    One (N, 13) @ (13, k) product lets BLAS block, and so round, the 13-term sums
    differently for different N (≤ 1 ulp apart), so a batch would not equal its members
    computed alone. A stack of (1, 13) rows makes every row the very call a single state
    makes: the numbers do not depend on the batch size, and a single state's are those
    of the plain product (recorded references unchanged).
    """
    return (phi[..., None, :] @ coef)[..., 0, :]


class RobotModel:
    """Batched dynamics ``W(q) q̈ + Q(q, q̇) q̇ + g(q) = τ`` of the arm, times ``scale``.

    Args:
        params: link parameters; defaults to the paper's arm read from the URDF.
        scale: multiplies W, Q and g. 1 is the true plant; ``1 - mismatch`` is the
            controller's nominal model (the paper's 0.85).

    The object holds only numpy arrays, so it pickles (vectorised environments send it
    between processes) and is independent of any PyBullet client.
    """

    def __init__(self, params: ArmParameters | None = None, scale: float = 1.0) -> None:
        scale = check_number("scale", scale, 0.0, low_open=True)
        self.params = params if params is not None else ArmParameters.from_urdf()
        self.scale = float(scale)
        p = self.params
        self._mass = p.mass
        self._inertia = p.inertia
        self._origins = p.joint_origins
        self._fit_basis()
        self._numba = kernels.backend() == "numba"

    def scaled(self, factor: float) -> RobotModel:
        """The same arm with W, Q, g multiplied by ``factor`` (on top of this scale)."""
        factor = check_number("factor", factor, 0.0, low_open=True)
        other = copy.copy(self)  # shares params and the fitted basis coefficients
        other.scale = self.scale * float(factor)
        return other

    def __repr__(self) -> str:
        return f"RobotModel(mass={self.params.mass.tolist()}, scale={self.scale})"

    # ------------------------------------------------------------------ public contract
    @property
    def backend(self) -> str:
        """``"numba"`` or ``"numpy"``: the backend chosen when this model was built."""
        return "numba" if self._numba else "numpy"

    @property
    def basis_coefficients(self) -> tuple[NDArray, NDArray]:
        """(c_W (13, 9), c_g (13, 3)), unscaled: W(q) = scale · φ(q) c_W reshaped (3, 3),
        g(q) = scale · φ(q) c_g, with φ the 13-function basis of ``trig_basis``. What a
        compiled kernel needs to evaluate this model; read-only views."""
        cw, cg = self._cw.view(), self._cg.view()
        cw.flags.writeable = cg.flags.writeable = False
        return cw, cg

    def mass_solve(self, q: ArrayLike, rhs: ArrayLike) -> NDArray:
        """x = W(q)⁻¹ rhs: (..., 3) [rad/s² for rhs in N·m], for q, rhs (..., 3)."""
        q, rhs = np.asarray(q, dtype=np.float64), np.asarray(rhs, dtype=np.float64)
        if self._numba:  # W by the kernel, the cofactor solve of the env's core
            shape = np.broadcast_shapes(q.shape, rhs.shape)
            w = self.mass_matrix(np.broadcast_to(q, shape).reshape(-1, 3))
            out = np.empty((w.shape[0], 3))
            kernels.solve3_kernel(w, np.ascontiguousarray(np.broadcast_to(rhs, shape).reshape(-1, 3)), out)
            return out.reshape(shape)
        return np.linalg.solve(self.mass_matrix(q), rhs[..., None])[..., 0]

    # ------------------------------------------------------------------ kinematics
    def _kinematics(self, q: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """Link rotations R (..., 3, 3, 3), joint origins o, joint axes z, CoMs p (..., 3, 3)."""
        c1, s1 = np.cos(q[..., 0]), np.sin(q[..., 0])
        phi = np.stack((np.zeros_like(q[..., 0]), q[..., 1], q[..., 1] + q[..., 2]), axis=-1)
        cp, sp = np.cos(phi), np.sin(phi)
        c1, s1 = c1[..., None], s1[..., None]
        zero, one = np.zeros_like(cp), np.ones_like(cp)
        # R_i = Rz(q1) Ry(phi_i): the shoulder and elbow axes are parallel.
        rot = np.stack(
            (
                np.stack((c1 * cp, -s1 * one, c1 * sp), axis=-1),
                np.stack((s1 * cp, c1 * one, s1 * sp), axis=-1),
                np.stack((-sp, zero, cp), axis=-1),
            ),
            axis=-2,
        )  # (..., link, row, col)
        steps = np.einsum("...iab,ib->...ia", rot[..., :-1, :, :], self._origins[1:])
        o = self._origins[0] + np.concatenate(
            (np.zeros_like(steps[..., :1, :]), np.cumsum(steps, axis=-2)), axis=-2)
        z = np.einsum("...jab,jb->...ja", rot, _AXES)
        p = o + np.einsum("...iab,ib->...ia", rot, self.params.com)
        return rot, o, z, p

    def tool_position(self, q: ArrayLike) -> NDArray:
        """Cartesian tool point (..., 3) [m] in the base frame."""
        q = np.asarray(q, dtype=np.float64)
        rot, o, _, _ = self._kinematics(q)
        return o[..., 2, :] + np.einsum("...ab,b->...a", rot[..., 2, :, :], self.params.tool_offset)

    def _reference_terms(self, q: NDArray, derivative: bool) -> tuple[NDArray, NDArray, NDArray | None]:
        """Unscaled W (..., 3, 3), g (..., 3) and, if asked, dW/dq (..., k, 3, 3)."""
        rot, o, z, p = self._kinematics(q)
        mask = _LOWER.astype(np.float64)  # [i, j]
        r = p[..., :, None, :] - o[..., None, :, :]  # (..., i, j, 3): CoM i from joint j
        zj = np.broadcast_to(z[..., None, :, :], r.shape)
        jv = _cross(zj, r) * mask[..., None]  # (..., i, j, 3)
        jw = zj * mask[..., None]
        iw = np.einsum("...iab,ib,...icb->...iac", rot, self._inertia, rot)  # R I Rᵀ
        m = self._mass
        w = np.einsum("i,...ija,...ika->...jk", m, jv, jv) + np.einsum(
            "...ija,...iab,...ikb->...jk", jw, iw, jw)
        g = GRAVITY * np.einsum("i,...ij->...j", m, jv[..., 2])
        if not derivative:
            return w, g, None
        # Partial derivatives with respect to q_k (leading k axis), revolute joints:
        # d(z_j)/dq_k = z_k x z_j (k < j); d(p_i - o_j)/dq_k = z_k x (p_i - o_max(j,k)).
        kk = np.arange(N_JOINTS)
        k_le_j = (kk[:, None, None] <= kk[None, None, :]) & _LOWER[None]  # [k, i, j]
        j_lt_k = (kk[None, None, :] < kk[:, None, None]) & (kk[:, None, None] <= kk[None, :, None])
        k_lt_j = (kk[:, None, None] < kk[None, None, :]) & _LOWER[None]
        zk = z[..., :, None, None, :]  # (..., k, 1, 1, 3)
        rk = (p[..., None, :, :] - o[..., :, None, :])[..., :, :, None, :]  # (..., k, i, 1, 3)
        djv = (_cross(zk, jv[..., None, :, :, :]) * k_le_j[..., None]
               + _cross(zj[..., None, :, :, :], _cross(zk, rk)) * j_lt_k[..., None])
        djw = _cross(zk, zj[..., None, :, :, :]) * k_lt_j[..., None]
        sk = _skew(z)[..., :, None, :, :]  # (..., k, 1, 3, 3)
        diw = (sk @ iw[..., None, :, :, :] - iw[..., None, :, :, :] @ sk) * (
            kk[:, None] <= kk[None, :])[..., None, None]  # (..., k, i, 3, 3)
        a = np.einsum("i,...kija,...ila->...kjl", m, djv, jv)
        b = np.einsum("...kija,...iab,...ilb->...kjl", djw, iw, jw)
        c = np.einsum("...ija,...kiab,...ilb->...kjl", jw, diw, jw)
        dw = a + np.swapaxes(a, -1, -2) + b + np.swapaxes(b, -1, -2) + c
        return w, g, dw

    # ------------------------------------------------------------------ fast path
    # Every entry of W(q) is a fixed linear combination of the 13 functions of
    # trig_basis (products of the link rotations' cos/sin of q2 and q2 + q3; the waist
    # angle never enters W or g), and g(q) of 5 of them. The coefficients are fitted once
    # from the reference Jacobian computation below; the fit is exact (checked at
    # construction to 1e-9 relative, measured ~1e-14), and then W, ∂W/∂q, g cost a few
    # trig calls and one small matrix product whatever the batch size.
    def _fit_basis(self) -> None:
        p = self.params
        key = b"".join(np.ascontiguousarray(a).tobytes() for a in
                       (p.joint_origins, p.com, p.mass, p.inertia))
        if key in _FIT_CACHE:
            self._cw, self._cg = _FIT_CACHE[key]
            return
        self._fit_basis_uncached()
        self._cw.flags.writeable = self._cg.flags.writeable = False
        _FIT_CACHE[key] = (self._cw, self._cg)

    def _fit_basis_uncached(self) -> None:
        q = np.random.default_rng(0).uniform(-np.pi, np.pi, size=(64, N_JOINTS))
        w, g, _ = self._reference_terms(q, derivative=False)
        phi = trig_basis(q)[0]
        self._cw = np.linalg.lstsq(phi, w.reshape(len(q), 9), rcond=None)[0]
        self._cg = np.linalg.lstsq(phi, g, rcond=None)[0]
        check = np.random.default_rng(1).uniform(-np.pi, np.pi, size=(16, N_JOINTS))
        w_ref, g_ref, _ = self._reference_terms(check, derivative=False)
        phi = trig_basis(check)[0]
        err = max(np.abs(phi @ self._cw - w_ref.reshape(16, 9)).max() / np.abs(w_ref).max(),
                  np.abs(phi @ self._cg - g_ref).max() / max(np.abs(g_ref).max(), 1.0))
        if not err < 1e-9:
            raise ValueError(f"link parameters outside the closed-form model (fit error {err:.2e})")

    def _fast_terms(self, q: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """Unscaled W (..., 3, 3), g (..., 3), ∂W/∂q2 and ∂W/∂q3 (..., 3, 3)."""
        phi, dphi2, dphi3 = trig_basis(q)
        shape = q.shape[:-1] + (3, 3)
        return (_rows_times(phi, self._cw).reshape(shape), _rows_times(phi, self._cg),
                _rows_times(dphi2, self._cw).reshape(shape), _rows_times(dphi3, self._cw).reshape(shape))

    # ------------------------------------------------------------------ dynamics
    def mass_matrix(self, q: ArrayLike) -> NDArray:
        """Inertia matrix W(q): (..., 3, 3) [kg·m²], symmetric positive definite."""
        q = np.asarray(q, dtype=np.float64)
        if self._numba:
            flat = np.ascontiguousarray(q.reshape(-1, 3))
            w = np.empty((flat.shape[0], 3, 3))
            kernels.mass_kernel(flat, self._cw, self.scale, w)
            return w.reshape(q.shape[:-1] + (3, 3))
        return (self.scale * _rows_times(trig_basis(q)[0], self._cw)).reshape(q.shape[:-1] + (3, 3))

    def mass_matrix_derivative(self, q: ArrayLike) -> NDArray:
        """∂W/∂q_k stacked on axis -3: (..., k=3, 3, 3) [kg·m²/rad]."""
        _, _, dw2, dw3 = self._fast_terms(np.asarray(q, dtype=np.float64))
        return self.scale * np.stack((np.zeros_like(dw2), dw2, dw3), axis=-3)

    def gravity(self, q: ArrayLike) -> NDArray:
        """Gravity torque g(q): (..., 3) [N·m]."""
        return self.scale * self._fast_terms(np.asarray(q, dtype=np.float64))[1]

    def coriolis_matrix(self, q: ArrayLike, qd: ArrayLike) -> NDArray:
        """Coriolis/centrifugal matrix Q(q, q̇) in Christoffel form: (..., 3, 3) [kg·m²/s].

        Q_ab = Σ_c ½ (∂W_ab/∂q_c + ∂W_ac/∂q_b − ∂W_bc/∂q_a) q̇_c, so Ẇ − 2Q is skew-symmetric.
        """
        return _christoffel(self.mass_matrix_derivative(q), np.asarray(qd, dtype=np.float64))

    def dynamics(self, q: ArrayLike, qd: ArrayLike) -> tuple[NDArray, NDArray]:
        """W (..., 3, 3) and the bias h = Q q̇ + g (..., 3) [N·m], from one basis evaluation."""
        q, qd = np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64)
        if self._numba:
            shape = np.broadcast_shapes(q.shape, qd.shape)
            fq = np.ascontiguousarray(np.broadcast_to(q, shape).reshape(-1, 3))
            fqd = np.ascontiguousarray(np.broadcast_to(qd, shape).reshape(-1, 3))
            w = np.empty((fq.shape[0], 3, 3))
            h = np.empty((fq.shape[0], 3))
            kernels.dynamics_kernel(fq, fqd, self._cw, self._cg, self.scale, w, h)
            return w.reshape(shape[:-1] + (3, 3)), h.reshape(shape)
        return self._dynamics_numpy(q, qd)

    def _dynamics_numpy(self, q: NDArray, qd: NDArray) -> tuple[NDArray, NDArray]:
        """``dynamics`` on numpy: the compiled kernel's law (``kernels.dynamics``) on arrays."""
        q, qd = np.broadcast_arrays(q, qd)
        w, h = kernels.dynamics(np.moveaxis(q, -1, 0), np.moveaxis(qd, -1, 0), self._cw, self._cg,
                                self.scale)
        w = np.stack(np.broadcast_arrays(*w), axis=-1).reshape(q.shape[:-1] + (3, 3))
        return w, np.stack(h, axis=-1)

    def bias(self, q: ArrayLike, qd: ArrayLike) -> NDArray:
        """h(q, q̇) = Q(q, q̇) q̇ + g(q): (..., 3) [N·m]."""
        return self.dynamics(q, qd)[1]

    def inverse_dynamics(self, q: ArrayLike, qd: ArrayLike, qdd: ArrayLike) -> NDArray:
        """τ = W q̈ + Q q̇ + g: (..., 3) [N·m]."""
        w, h = self.dynamics(q, qd)
        return (w @ np.asarray(qdd, dtype=np.float64)[..., None])[..., 0] + h

    def forward_dynamics(self, q: ArrayLike, qd: ArrayLike, tau: ArrayLike) -> NDArray:
        """q̈ = W⁻¹ (τ − Q q̇ − g): (..., 3) [rad/s²]."""
        w, h = self.dynamics(q, qd)
        return np.linalg.solve(w, (np.asarray(tau, dtype=np.float64) - h)[..., None])[..., 0]

    # ------------------------------------------------------------------ reference path
    def reference_dynamics(self, q: ArrayLike, qd: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
        """W, ∂W/∂q (..., 3, 3, 3) and h from the Jacobian computation, for cross-checks."""
        q, qd = np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64)
        w, g, dw = self._reference_terms(q, derivative=True)
        cqd = np.einsum("...ab,...b->...a", _christoffel(dw, qd), qd)
        return self.scale * w, self.scale * dw, self.scale * (cqd + g)
