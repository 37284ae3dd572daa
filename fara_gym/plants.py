"""Readings of the paper's robot: which minus signs the PDF extraction lost.

The paper's text (section 4.1) lost every minus sign (U+2212) but kept every "+". So a
number printed without a sign may have been negative (a CoM coordinate, an entry of
p(0), the leading coefficient of a reference or a disturbance term), and an operator
missing between two terms was almost surely "−". A ``PlantReading`` is one choice of
sign for each of those characters, applied to the printed magnitudes; nothing else
(lengths, masses, inertias, friction, frequencies) is read differently. The readings
were ranked against the paper's own Table 2 by ``scripts/plant_identification.py``
(report: ``docs/plant_identification.md``); the best-supported one is ``DEFAULT_PLANT``
and the one this project used before the study is ``"as_printed"``.

What a reading fixes, and who uses it:
- ``arm()``: the link parameters (CoMs with signs), for ``RobotModel`` and the PyBullet
  plant (``urdf/fara_at2.urdf`` holds the default reading's numbers; any other reading
  is loaded by rewriting the file's <inertial> blocks, ``fara_gym.sim``).
- ``initial_position()``: p(0) (3,) [rad].
- ``reference()``: p_d,i(t) = σ_cos,i a_i cos(ω_i t) + σ_const,i a_i [rad].
- ``disturbance(t)``: τ_d(t) (..., 3) [N·m], each printed term times its sign.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from fara_gym.disturbances import disturbance_at
from fara_gym.model import ArmParameters
from fara_gym.references import SinusoidReference

# Printed magnitudes (section 4.1). CoMs in metres, written as decimal literals so that the
# CoMs of every reading equal the URDF's decimal numbers bit for bit ("98.3 mm" -> 0.0983).
PRINTED_COM_M = ((0.0983, 0.0029, 0.0854), (0.0055, 0.000001, 0.1569), (0.0546, 0.00001, 0.0805))
PRINTED_P0 = (0.2, 0.1, 0.15)  # rad
REFERENCE_AMPLITUDE = (0.5, 0.3, 0.2)  # rad: "0.5 cos(t/2) 0.5", "0.3 cos(t) 0.3", "0.2 cos(t) 0.2"
REFERENCE_FREQUENCY = (0.5, 1.0, 1.0)  # rad/s
# Disturbance terms as printed, with the missing operators read as "−" (the extraction
# keeps "+"): τ_d1 = 4.5 sin t + 1.5 sin 2t; τ_d2 = 6.5 sin(t − π) − 1.7 cos(2t − π/2);
# τ_d3 = 5.5 sin(3t/2) + 3.2 cos(2t − π/2). A reading multiplies term (i, k) by ±1: a lost
# leading minus flips term 1 of a joint, a "+" read into a lost operator flips term 2
# (for τ_d2 and τ_d3, cos(2t + π/2) = −cos(2t − π/2); sin(t ± π) is the same either way).
DISTURBANCE_AMPLITUDE = ((4.5, 1.5), (6.5, -1.7), (5.5, 3.2))  # N·m


Signs3 = tuple[int, int, int]


def _signs(name: str, value, shape: tuple[int, ...]) -> tuple:
    arr = np.asarray(value)
    if arr.shape != shape or not np.all(np.isin(arr, (-1, 1))):
        raise ValueError(f"{name} must be an array of shape {shape} with entries ±1, got {value!r}")
    return tuple(map(tuple, arr.astype(int).tolist())) if arr.ndim == 2 else tuple(arr.astype(int).tolist())


@dataclass(frozen=True)
class PlantReading:
    """One reading of the signs the extraction may have lost (every field ±1).

    Attributes:
        name: registry name.
        com_sign: (3, 3) sign of link i's CoM coordinate (x, y, z) in its frame.
        p0_sign: (3,) sign of p(0)_i.
        reference_cos_sign: (3,) sign of the cosine term of p_d,i (a lost leading minus).
        reference_const_sign: (3,) sign of the constant of p_d,i (−1: the missing operator
            read as "−", as printed; +1 would need a dropped "+", which the extraction keeps).
        disturbance_sign: (3, 2) sign of term k of τ_d,i relative to the printed reading.
        note: one line on where the reading comes from.
    """

    name: str
    com_sign: tuple = ((1, 1, 1),) * 3
    p0_sign: Signs3 = (1, 1, 1)
    reference_cos_sign: Signs3 = (1, 1, 1)
    reference_const_sign: Signs3 = (-1, -1, -1)
    disturbance_sign: tuple = ((1, 1),) * 3
    note: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        object.__setattr__(self, "com_sign", _signs("com_sign", self.com_sign, (3, 3)))
        object.__setattr__(self, "p0_sign", _signs("p0_sign", self.p0_sign, (3,)))
        object.__setattr__(self, "reference_cos_sign",
                           _signs("reference_cos_sign", self.reference_cos_sign, (3,)))
        object.__setattr__(self, "reference_const_sign",
                           _signs("reference_const_sign", self.reference_const_sign, (3,)))
        object.__setattr__(self, "disturbance_sign",
                           _signs("disturbance_sign", self.disturbance_sign, (3, 2)))
        # The six signed amplitudes a11 … a32 [N·m], as floats.
        amp = np.asarray(self.disturbance_sign) * np.asarray(DISTURBANCE_AMPLITUDE)
        object.__setattr__(self, "_amp", tuple(map(float, amp.ravel())))

    # ------------------------------------------------------------------ what it fixes
    def com(self) -> NDArray:
        """(3, 3) CoM of each link in its own frame [m]."""
        return np.asarray(self.com_sign, dtype=np.float64) * np.asarray(PRINTED_COM_M)

    def arm(self) -> ArmParameters:
        """The link parameters: the packaged URDF's geometry and inertia with this CoM."""
        return replace(file_arm(), com=self.com())

    def initial_position(self) -> NDArray:
        """p(0) (3,) [rad]."""
        return np.asarray(self.p0_sign, dtype=np.float64) * np.asarray(PRINTED_P0)

    def reference(self) -> SinusoidReference:
        """p_d,i(t) = σ_cos a_i cos(ω_i t) + σ_const a_i [rad]."""
        a = np.asarray(self.reference_cos_sign, dtype=np.float64) * np.asarray(REFERENCE_AMPLITUDE)
        c = np.asarray(self.reference_const_sign, dtype=np.float64) * np.asarray(REFERENCE_AMPLITUDE)
        # SinusoidReference adds offset − a cos(0): offset = p_d(0) = a + c. For the printed
        # reading offset = 0: p_d(0) = 0.
        return SinusoidReference(amplitude=a[:, None], frequency=np.asarray(REFERENCE_FREQUENCY)[:, None],
                                 phase=np.zeros((3, 1)), offset=a + c)

    def disturbance(self, t: NDArray | float) -> NDArray:
        """τ_d(t) (..., 3) [N·m] at times ``t`` (...,) [s]: ``kernels.disturbance_torque``
        with this reading's amplitudes, the law the env's step applies."""
        return disturbance_at(t, self._amp)

    def disturbance_amplitudes(self) -> NDArray:
        """(3, 2) signed amplitudes [N·m] of the two terms of each τ_d,i (what the batched
        env core's kernels evaluate ``disturbance`` from)."""
        return np.asarray(self._amp, dtype=np.float64).reshape(3, 2)

    def flips(self) -> tuple[str, ...]:
        """The characters this reading reads differently from ``"as_printed"``, named."""
        out = []
        for i in range(3):
            out += [f"com{i + 1}.{'xyz'[k]}" for k in range(3) if self.com_sign[i][k] < 0]
        out += [f"p0.{i + 1}" for i in range(3) if self.p0_sign[i] < 0]
        out += [f"ref{i + 1}.cos" for i in range(3) if self.reference_cos_sign[i] < 0]
        out += [f"ref{i + 1}.const" for i in range(3) if self.reference_const_sign[i] > 0]
        out += [f"dist{i + 1}.{k + 1}" for i in range(3) for k in range(2)
                if self.disturbance_sign[i][k] < 0]
        return tuple(out)

    def with_flips(self, flips: tuple[str, ...] | list[str], name: str | None = None) -> PlantReading:
        """This reading with the named characters (see ``flips``) toggled."""
        com = [list(r) for r in self.com_sign]
        p0, rc, rk = list(self.p0_sign), list(self.reference_cos_sign), list(self.reference_const_sign)
        dist = [list(r) for r in self.disturbance_sign]
        for f in flips:
            if f not in ALL_FLIPS:
                raise ValueError(f"flip must be one of {ALL_FLIPS}, got {f!r}")
            head, _, tail = f.partition(".")
            try:
                if head.startswith("com"):
                    com[int(head[3]) - 1]["xyz".index(tail)] *= -1
                elif head == "p0":
                    p0[int(tail) - 1] *= -1
                elif head.startswith("ref") and tail == "cos":
                    rc[int(head[3]) - 1] *= -1
                elif head.startswith("ref") and tail == "const":
                    rk[int(head[3]) - 1] *= -1
                elif head.startswith("dist"):
                    dist[int(head[4]) - 1][int(tail) - 1] *= -1
                else:
                    raise ValueError
            except (ValueError, IndexError):
                raise ValueError(f"flip must be one of {ALL_FLIPS}, got {f!r}") from None
        return PlantReading(name or "+".join(flips) or self.name, com, p0, rc, rk, dist, self.note)


ALL_FLIPS = (tuple(f"com{i}.{a}" for i in (1, 2, 3) for a in "xyz")
             + tuple(f"p0.{i}" for i in (1, 2, 3))
             + tuple(f"ref{i}.{k}" for i in (1, 2, 3) for k in ("cos", "const"))
             + tuple(f"dist{i}.{k}" for i in (1, 2, 3) for k in (1, 2)))


@lru_cache(maxsize=1)
def file_arm() -> ArmParameters:
    """The packaged URDF's link parameters (the default reading's), read once."""
    return ArmParameters.from_urdf()


AS_PRINTED = PlantReading(
    "as_printed", note="every printed number taken as positive, missing operators read as '−'")

IDENTIFIED = AS_PRINTED.with_flips(("com3.z", "p0.2", "p0.3", "ref2.cos"), name="identified")
IDENTIFIED = replace(IDENTIFIED, note=(
    "link 3's CoM z = −80.5 mm, p(0) = (0.2, −0.1, −0.15) rad, p2d = −0.3 cos t − 0.3: "
    "the best-supported reading of docs/plant_identification.md"))
DESCENT_OPTIMUM = replace(
    IDENTIFIED.with_flips(("com2.x", "dist3.2"), name="descent_optimum"),
    note="the identification's steady-state descent taken to its end (two gains below the "
         "study's resolution of 0.01, one of them needing a lost '+'); see the report")

PLANTS: dict[str, PlantReading] = {p.name: p for p in (IDENTIFIED, AS_PRINTED, DESCENT_OPTIMUM)}
DEFAULT_PLANT = "identified"


def get_plant(plant: str | PlantReading) -> PlantReading:
    """The registered reading named ``plant`` (or ``plant`` itself if it is a reading)."""
    if isinstance(plant, PlantReading):
        return plant
    if not isinstance(plant, str) or plant not in PLANTS:
        raise ValueError(f"plant must be one of {tuple(PLANTS)} or a PlantReading, got {plant!r}")
    return PLANTS[plant]
