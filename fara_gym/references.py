"""Joint-space reference trajectories p_d(t) and their derivatives.

A reference maps times ``t`` (...,) [s] to positions (..., 3) [rad]; velocities and
accelerations come either analytically or as the finite differences that a robot
integrated by PyBullet's semi-implicit Euler actually follows (see ``derivatives``).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray

DerivativeMode = Literal["discrete", "analytic"]
DERIVATIVE_MODES = ("discrete", "analytic")


class SinusoidReference:
    """p_d,j(t) = offset_j + sum_k a_jk (cos(w_jk t + phi_jk) − cos(phi_jk)), so p_d(0) = offset.

    Args:
        amplitude, frequency, phase: (3, K) arrays [rad], [rad/s], [rad].
        offset: (3,) [rad].
    """

    def __init__(self, amplitude: NDArray, frequency: NDArray, phase: NDArray,
                 offset: NDArray | None = None) -> None:
        self.amplitude = np.atleast_2d(np.asarray(amplitude, dtype=np.float64))
        self.frequency = np.atleast_2d(np.asarray(frequency, dtype=np.float64))
        self.phase = np.atleast_2d(np.asarray(phase, dtype=np.float64))
        shape = self.amplitude.shape
        if shape[0] != 3 or self.frequency.shape != shape or self.phase.shape != shape:
            raise ValueError(f"amplitude, frequency, phase must share a shape (3, K), got "
                             f"{shape}, {self.frequency.shape}, {self.phase.shape}")
        self.offset = np.zeros(3) if offset is None else np.asarray(offset, dtype=np.float64)
        self._base = self.offset - np.sum(self.amplitude * np.cos(self.phase), axis=-1)

    def position(self, t: NDArray | float) -> NDArray:
        arg = self.frequency * np.asarray(t, dtype=np.float64)[..., None, None] + self.phase
        return self._base + np.sum(self.amplitude * np.cos(arg), axis=-1)

    def analytic(self, t: NDArray | float) -> tuple[NDArray, NDArray, NDArray]:
        """p_d, ṗ_d, p̈_d at ``t``: each (..., 3)."""
        arg = self.frequency * np.asarray(t, dtype=np.float64)[..., None, None] + self.phase
        c, s = np.cos(arg), np.sin(arg)
        pos = self._base + np.sum(self.amplitude * c, axis=-1)
        vel = -np.sum(self.amplitude * self.frequency * s, axis=-1)
        acc = -np.sum(self.amplitude * self.frequency**2 * c, axis=-1)
        return pos, vel, acc

    def derivatives(self, t: NDArray | float, dt: float,
                    mode: DerivativeMode = "discrete") -> tuple[NDArray, NDArray, NDArray]:
        """p_d, ṗ_d, p̈_d at ``t`` (..., 3).

        ``"discrete"``: PyBullet steps q_{k+1} = q_k + dt q̇_{k+1}, so a robot on the
        reference at every step has q̇_k = (p_d(t_k) − p_d(t_k − dt))/dt and
        q̈_k = (p_d(t_k + dt) − 2 p_d(t_k) + p_d(t_k − dt))/dt². The analytic derivative
        differs from that by about dt·p̈_d/2, which a high-gain controller sees as a
        persistent velocity error. ``"analytic"``: the exact derivatives of p_d.
        """
        if mode == "analytic":
            return self.analytic(t)
        t = np.asarray(t, dtype=np.float64)
        prev, now, nxt = self.position(np.stack((t - dt, t, t + dt)))
        return now, (now - prev) / dt, (nxt - 2.0 * now + prev) / dt**2


class ReferenceTable:
    """p_d, ṗ_d, p̈_d on the step grid t_k = k·dt, evaluated ``chunk`` steps at a time.

    The env needs the reference at every step; one vectorised evaluation per 1000 steps
    costs what ~3 per-step calls did. The grid definition is that of ``derivatives``
    (with positions sampled at j·dt, j integer).
    """

    def __init__(self, reference: SinusoidReference, dt: float, mode: DerivativeMode,
                 chunk: int = 1000) -> None:
        self.reference, self.dt, self.mode, self.chunk = reference, dt, mode, chunk
        self._start = None
        self._pos = self._vel = self._acc = None

    def _fill(self, k0: int) -> None:
        j = np.arange(k0 - 1, k0 + self.chunk + 1)
        t = j * self.dt
        if self.mode == "analytic":
            pos, vel, acc = self.reference.analytic(t[1:-1])
        else:
            p = self.reference.position(t)
            pos = p[1:-1]
            vel = (p[1:-1] - p[:-2]) / self.dt
            acc = (p[2:] - 2.0 * p[1:-1] + p[:-2]) / self.dt**2
        self._start, self._pos, self._vel, self._acc = k0, pos, vel, acc

    def block(self, k0: int) -> NDArray:
        """p_d, ṗ_d, p̈_d at steps k0 … k0 + chunk − 1 side by side: (chunk, 9)."""
        self._fill(k0)
        return np.concatenate((self._pos, self._vel, self._acc), axis=1)

    def at(self, k: int) -> tuple[NDArray, NDArray, NDArray]:
        """p_d, ṗ_d, p̈_d (3,) each at step ``k`` ≥ 0."""
        if self._start is None or not self._start <= k < self._start + self.chunk:
            self._fill(k)
        i = k - self._start
        return self._pos[i], self._vel[i], self._acc[i]


def paper_reference() -> SinusoidReference:
    """p1d = 0.5 cos(t/2) − 0.5, p2d = 0.3 cos t − 0.3, p3d = 0.2 cos t − 0.2 [rad], as
    printed. The env uses its plant's reading (``fara_gym.plants.PlantReading.reference``);
    the default reads p2d = −0.3 cos t − 0.3."""
    return SinusoidReference(amplitude=[[0.5], [0.3], [0.2]], frequency=[[0.5], [1.0], [1.0]],
                             phase=np.zeros((3, 1)))


def random_reference(rng: np.random.Generator, n_harmonics: int = 3,
                     max_amplitude: NDArray | None = None,
                     frequency_range: tuple[float, float] = (0.2, 1.5)) -> SinusoidReference:
    """A seeded smooth reference for training: ``n_harmonics`` cosines per joint.

    Amplitudes are split at random so that each joint's total stays within
    ``max_amplitude`` (default: the paper's 0.5, 0.3, 0.2 rad per joint), frequencies are
    uniform in ``frequency_range`` [rad/s] (the paper uses 0.5 and 1), phases uniform in
    [0, 2π). Starts at 0 like the paper's reference, so the initial error is the same.
    """
    if max_amplitude is None:
        max_amplitude = np.array([0.5, 0.3, 0.2])
    weights = rng.dirichlet(np.ones(n_harmonics), size=3)
    amplitude = np.asarray(max_amplitude)[:, None] * weights * rng.uniform(0.5, 1.0, size=(3, 1))
    frequency = rng.uniform(*frequency_range, size=(3, n_harmonics))
    phase = rng.uniform(0.0, 2.0 * np.pi, size=(3, n_harmonics))
    return SinusoidReference(amplitude, frequency, phase)
