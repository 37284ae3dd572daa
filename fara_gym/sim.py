"""Thin PyBullet wrapper: one client per instance, the arm loaded as a pure torque plant.

Everything PyBullet adds beyond the rigid-body equations of the paper is switched off
here, once, so that a step is exactly semi-implicit Euler on ``W q̈ + Q q̇ + g = τ``:
the default velocity motors (they brake every joint), the default link damping of 0.04,
inertia recomputed from collision shapes, joint velocity caps.
"""

from __future__ import annotations

import atexit
import os
import re
import shutil
import tempfile
from collections import deque
from itertools import chain, repeat
from operator import itemgetter

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from fara_gym.assets import URDF_PATH
from fara_gym.model import GRAVITY, N_JOINTS, ArmParameters


def _urdf_with_inertia(params: ArmParameters) -> str:
    """The packaged URDF text with the three actuated links' <inertial> blocks replaced."""
    text = URDF_PATH.read_text()
    body = text.index("<robot")  # the header comment mentions <inertial> too
    blocks = list(re.finditer(r"<inertial>.*?</inertial>", text[body:], flags=re.S))[1:]  # skip base
    for i, match in reversed(list(enumerate(blocks))):
        # repr of a Python float is the shortest round-trip decimal; numpy >= 2 would
        # print np.float64 as "np.float64(0.1)", which the URDF parser reads as 0.
        c = [repr(float(x)) for x in params.com[i]]
        ixx, iyy, izz = (repr(float(x)) for x in params.inertia[i])
        new = (f'<inertial><origin xyz="{c[0]} {c[1]} {c[2]}"/>'
               f'<mass value="{float(params.mass[i])!r}"/>'
               f'<inertia ixx="{ixx}" ixy="0" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/>'
               f"</inertial>")
        text = text[: body + match.start()] + new + text[body + match.end():]
    return text


def _check_display() -> None:
    """Raise ``RuntimeError`` unless an X server answers at ``$DISPLAY`` (opened and
    closed again with Xlib, as PyBullet's GUI would; an unreachable one makes PyBullet
    call exit() and take the interpreter down)."""
    import ctypes
    import ctypes.util

    display = os.environ.get("DISPLAY")
    hint = ("use render_mode='rgb_array' for headless frames (Gymnasium's check_env: pass "
            "skip_render_check=True, or run under xvfb-run)")
    if not display:
        raise RuntimeError(f"render_mode='human' needs a display (DISPLAY is not set); {hint}")
    lib = ctypes.util.find_library("X11")
    if lib is None:
        raise RuntimeError(f"render_mode='human' needs libX11, which is not installed; {hint}")
    x11 = ctypes.CDLL(lib)
    x11.XOpenDisplay.restype = ctypes.c_void_p
    x11.XOpenDisplay.argtypes = [ctypes.c_char_p]
    x11.XCloseDisplay.argtypes = [ctypes.c_void_p]
    handle = x11.XOpenDisplay(display.encode())
    if not handle:
        raise RuntimeError(f"render_mode='human': cannot open the display DISPLAY={display!r}; {hint}")
    x11.XCloseDisplay(handle)


_URDF_CACHE: dict[bytes, str] = {}


def _params_key(params: ArmParameters) -> bytes:
    return b"".join(np.ascontiguousarray(a).tobytes() for a in
                    (params.joint_origins, params.com, params.mass, params.inertia))


# Inertia from the file; visual shapes parsed once per world and shared by its arms.
_LOAD_FLAGS = pb.URDF_USE_INERTIA_FROM_FILE | pb.URDF_ENABLE_CACHED_GRAPHICS_SHAPES
_TORQUE = pb.TORQUE_CONTROL
_UNUSED = (0.0,) * N_JOINTS  # setJointMotorControlArray's slots torque control ignores
_Q_QD = itemgetter(0, 1)  # (q, q̇) of one joint's getJointStates entry
ARM_SPACING = 3.0  # m between the bases of the arms of one world (reach ≈ 0.7 m)


def _urdf_file(params: ArmParameters | None) -> str:
    """A temporary URDF file of the arm with ``params``' inertia (the caller deletes it);
    the text is built once per distinct parameters and process."""
    key = b"" if params is None else _params_key(params)
    text = _URDF_CACHE.get(key)
    if text is None:
        text = _URDF_CACHE[key] = URDF_PATH.read_text() if params is None else _urdf_with_inertia(params)
    fd, path = tempfile.mkstemp(suffix=".urdf")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    return path


_KEPT_URDF: dict[bytes, str] = {}  # the files of _kept_urdf_file, per distinct arm
_KEPT_DIR: list = []  # [pid, folder] of this process's kept files


def _kept_urdf_file(params: ArmParameters | None) -> str:
    """The URDF file of the arm with ``params``' inertia (None: the packaged one), one
    path per distinct arm for the life of the process (deleted at exit), for bodies
    reloaded again and again in one client (``BulletWorld.replace_arm``): PyBullet keeps
    an entry per file *name* it has loaded until the client disconnects (measured 7.3 KB
    per load from a new temporary name, nothing from one it has seen)."""
    if params is None:
        return str(URDF_PATH)
    key = _params_key(params)
    path = _KEPT_URDF.get(key)
    if path is not None and os.path.isfile(path) and _KEPT_DIR[0] == os.getpid():
        return path
    if not _KEPT_DIR or _KEPT_DIR[0] != os.getpid() or not os.path.isdir(_KEPT_DIR[1]):
        # Per process: a forked child must not share (or delete at its exit) its parent's.
        folder = tempfile.mkdtemp(prefix="fara-gym-urdf-")
        atexit.register(shutil.rmtree, folder, True)
        _KEPT_DIR[:] = [os.getpid(), folder]
        _KEPT_URDF.clear()
    path = os.path.join(_KEPT_DIR[1], f"arm_{len(_KEPT_URDF)}.urdf")
    tmp = _urdf_file(params)  # the text, built once per distinct parameters
    os.replace(tmp, path)
    _KEPT_URDF[key] = path
    return path


def _load_arm(client: int, path: str, index: int = 0) -> int:
    """Load arm ``index`` of a world from the URDF at ``path`` into ``client`` as a pure
    torque plant; returns its body id.

    Arms stand on a grid ``ARM_SPACING`` apart (arm 0 at the origin): overlapping arms
    would cost the broadphase N² pairs at every step (measured: 64 arms at one point 3.4×
    slower per arm than spread out), and a fixed base's position does not enter PyBullet's
    joint-space dynamics (bit for bit the numbers of a lone arm at the origin, tested).
    Collision filtering is off, so arms never touch whatever their poses."""
    base = [ARM_SPACING * (index % 16), ARM_SPACING * (index // 16), 0.0]
    body = pb.loadURDF(path, base, useFixedBase=True, flags=_LOAD_FLAGS,
                       physicsClientId=client)
    for link in [-1, *range(N_JOINTS)]:
        pb.changeDynamics(body, link, linearDamping=0.0, angularDamping=0.0,
                          jointDamping=0.0, maxJointVelocity=1e6, physicsClientId=client)
        pb.setCollisionFilterGroupMask(body, link, 0, 0, physicsClientId=client)
    pb.setJointMotorControlArray(body, list(range(N_JOINTS)), pb.VELOCITY_CONTROL,
                                 forces=[0.0] * N_JOINTS, physicsClientId=client)
    return body


# Idle worlds of closed envs, keyed by the arms' parameters: PyBullet's connect costs
# ~20 ms and a URDF load ~2 ms, which is what made gym.make("FaraAT2-v0") slow; a closed
# env's world (its arms reset to q = q̇ = 0, as after a load) is handed to the next env
# built with the same arms. Bounded, and disconnected at exit.
_IDLE: dict[tuple[bytes, ...], list[tuple[int, list[int]]]] = {}
_IDLE_PER_KEY = 2
_IDLE_MAX_ARMS = 256


def idle_clients() -> set[int]:
    """PyBullet clients of closed envs kept for reuse (no env holds them)."""
    return {c for worlds in _IDLE.values() for c, _ in worlds}


def drain_idle() -> None:
    """Disconnect every idle world (at exit, or to free them)."""
    for worlds in _IDLE.values():
        for c, _ in worlds:
            if pb.getConnectionInfo(c)["isConnected"]:
                pb.disconnect(c)
    _IDLE.clear()


atexit.register(drain_idle)


def _idle_arms() -> int:
    return sum(len(bodies) for worlds in _IDLE.values() for _, bodies in worlds)


class BulletWorld:
    """N FARA-AT2 arms in one PyBullet client, stepped together by one ``stepSimulation``.

    The arms do not touch (collision filtering off, bases ``ARM_SPACING`` apart) and each
    is its own multibody, so PyBullet integrates each exactly as if it were alone (tested
    bit for bit); what is paid once per world is
    the ``stepSimulation`` call, what is paid per arm are the two per-body calls
    (``setJointMotorControlArray``, ``getJointStates``) — the floor of this design.

    Args:
        dt: physics step [s].
        params: one entry per arm: link inertia to load instead of the file's (e.g. with a
            payload), or None for the packaged URDF.
        gui: open a window (``pybullet.GUI``) instead of ``pybullet.DIRECT``.
    """

    def __init__(self, dt: float, params: list[ArmParameters | None], gui: bool = False) -> None:
        self.dt = float(dt)
        self.client = -1
        if gui:
            # PyBullet's GUI calls exit() when it finds no X server; fail politely instead.
            _check_display()
        self.joints = list(range(N_JOINTS))
        self._arm_keys = [b"" if p is None else _params_key(p) for p in params]
        self._key = None if gui else (repr(self.dt).encode(), *self._arm_keys)
        idle = _IDLE.get(self._key) if self._key is not None else None
        if idle:
            self.client, self.bodies = idle.pop()
            self.n_arms = len(self.bodies)
            return
        self.client = pb.connect(pb.GUI if gui else pb.DIRECT)
        if self.client < 0:
            raise RuntimeError("could not connect to PyBullet")
        c = self.client  # a new client starts with an empty world
        try:
            pb.setGravity(0.0, 0.0, -GRAVITY, physicsClientId=c)
            pb.setTimeStep(self.dt, physicsClientId=c)
            files: dict[bytes, str] = {}  # one file per distinct arm of this world
            try:
                for p in params:
                    key = b"" if p is None else _params_key(p)
                    if key not in files:
                        files[key] = _urdf_file(p)
                self.bodies = [_load_arm(c, files[b"" if p is None else _params_key(p)], i)
                               for i, p in enumerate(params)]
            finally:
                for path in files.values():
                    os.unlink(path)
        except BaseException:
            self.close()
            raise
        self.n_arms = len(self.bodies)

    def replace_arm(self, i: int, params: ArmParameters | None) -> None:
        """Make arm ``i`` the arm with ``params``' inertia (None: the packaged URDF), at
        q = q̇ = 0 as after a load; nothing is done if it is that arm already.

        Its body is removed and the new one loaded in its place on the grid (~2 ms, for a
        reset that changes the plant, e.g. a payload drawn per episode). Each arm is its
        own multibody with no contacts, so the others' numbers do not change (tested bit
        for bit against lone arms)."""
        key = b"" if params is None else _params_key(params)
        if self._arm_keys[i] == key:
            return
        c = self.client
        pb.removeBody(self.bodies[i], physicsClientId=c)
        # The same file for the same arm every time: a fresh temporary name per reload
        # grew the client's memory at every payload change (_kept_urdf_file).
        self.bodies[i] = _load_arm(c, _kept_urdf_file(params), i)
        self._arm_keys[i] = key
        if self._key is not None:  # the idle pool files the world under its arms' plants
            self._key = (self._key[0], *self._arm_keys)

    def reset(self, i: int, q: NDArray, qd: NDArray) -> None:
        """Set arm ``i``'s joint positions [rad] and velocities [rad/s], each (3,)."""
        for j in self.joints:
            pb.resetJointState(self.bodies[i], j, float(q[j]), float(qd[j]),
                               physicsClientId=self.client)

    def step(self, tau: NDArray, out: NDArray) -> None:
        """Apply joint torques ``tau`` (n_arms, 3) [N·m] for one step and write every
        arm's new (q, q̇) into ``out`` (n_arms, 6) [rad, rad/s]."""
        c, joints, unused = self.client, self.joints, _UNUSED
        control, get = pb.setJointMotorControlArray, pb.getJointStates
        # Positional arguments only: PyBullet's keyword parsing cost ~0.6 µs of each
        # ~1.5 µs setJointMotorControlArray call and ~0.35 µs of each getJointStates
        # (measured). Torque control reads only ``forces``; the target and gain slots
        # before ``physicsClientId`` are parsed and ignored (pybullet.c), so ``unused``.
        if self.n_arms == 1:  # the single env: no loops, no list building
            body = self.bodies[0]
            control(body, joints, _TORQUE, unused, unused, tau[0].tolist(), unused, unused, c)
            pb.stepSimulation(c)
            s0, s1, s2 = get(body, joints, c)
            out[0] = (s0[0], s1[0], s2[0], s0[1], s1[1], s2[1])
            return
        # Every per-arm call through map (C-level loops, no Python bytecode per arm):
        # ~24 µs less per step of 16 arms than a for loop (measured, 73 → 49 µs).
        n, bodies = self.n_arms, self.bodies
        deque(map(control, bodies, repeat(joints), repeat(_TORQUE), repeat(unused),
                  repeat(unused), tau.tolist(), repeat(unused), repeat(unused), repeat(c)), 0)
        pb.stepSimulation(c)
        # Each arm's states are ((q, q̇, reactions, torque) per joint); (q, q̇) of every
        # joint of every arm in one flat array (n, 3, 2), written to out as (n, 2, 3).
        states = chain.from_iterable(map(get, bodies, repeat(joints), repeat(c)))
        flat = np.fromiter(chain.from_iterable(map(_Q_QD, states)), np.float64, 6 * n)
        out.reshape(n, 2, N_JOINTS)[:] = flat.reshape(n, N_JOINTS, 2).transpose(0, 2, 1)

    def state(self, i: int = 0) -> tuple[NDArray, NDArray]:
        """Arm ``i``'s joint positions [rad] and velocities [rad/s], each (3,)."""
        states = pb.getJointStates(self.bodies[i], self.joints, physicsClientId=self.client)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def render(self, width: int = 480, height: int = 360) -> NDArray:
        """An RGB frame (height, width, 3) uint8 from the headless tiny renderer."""
        view = pb.computeViewMatrixFromYawPitchRoll([0.0, 0.0, 0.4], 1.8, 45.0, -20.0, 0.0, 2,
                                                     physicsClientId=self.client)
        proj = pb.computeProjectionMatrixFOV(50.0, width / height, 0.05, 10.0,
                                             physicsClientId=self.client)
        _, _, rgba, _, _ = pb.getCameraImage(width, height, view, proj,
                                            renderer=pb.ER_TINY_RENDERER,
                                            physicsClientId=self.client)
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[..., :3]

    def close(self) -> None:
        """Release the world: kept idle for the next env with the same arms (arms reset
        to q = q̇ = 0) or disconnected; safe to call more than once."""
        if self.client < 0:
            return
        c, self.client = self.client, -1
        if not pb.getConnectionInfo(c)["isConnected"]:
            return
        idle = _IDLE.setdefault(self._key, []) if self._key is not None else None
        if (idle is not None and len(idle) < _IDLE_PER_KEY
                and _idle_arms() + len(self.bodies) <= _IDLE_MAX_ARMS):
            for body in self.bodies:
                for j in self.joints:
                    pb.resetJointState(body, j, 0.0, 0.0, physicsClientId=c)
            idle.append((c, self.bodies))
        else:
            pb.disconnect(c)


    def mass_matrix(self, q: NDArray, arm: int = 0) -> NDArray:
        """PyBullet's own W(q) (3, 3) of arm ``arm``, for cross-checks."""
        return np.array(pb.calculateMassMatrix(self.bodies[arm], np.asarray(q).tolist(),
                                               physicsClientId=self.client))

    def inverse_dynamics(self, q: NDArray, qd: NDArray, qdd: NDArray, arm: int = 0) -> NDArray:
        """PyBullet's own τ = W q̈ + Q q̇ + g (3,) of arm ``arm``, for cross-checks."""
        return np.array(pb.calculateInverseDynamics(
            self.bodies[arm], np.asarray(q).tolist(), np.asarray(qd).tolist(),
            np.asarray(qdd).tolist(), physicsClientId=self.client))


class BulletArm(BulletWorld):
    """One FARA-AT2 in its own PyBullet client (a world of one arm), with PyBullet's own
    dynamics for cross-checks.

    Args:
        dt: physics step [s].
        gui: open a window (``pybullet.GUI``) instead of ``pybullet.DIRECT``.
        params: link inertia to load instead of the file's (e.g. with a payload); the
            packaged URDF is rewritten to a temporary file for the load.
    """

    def __init__(self, dt: float, gui: bool = False, params: ArmParameters | None = None) -> None:
        super().__init__(dt, [params], gui=gui)
        self.body = self.bodies[0]
        self._out = np.empty((1, 6))

    def reset(self, q: NDArray, qd: NDArray) -> None:  # type: ignore[override]
        """Set joint positions [rad] and velocities [rad/s], each (3,)."""
        super().reset(0, q, qd)

    def step(self, tau: NDArray) -> None:  # type: ignore[override]
        """Apply joint torques (3,) [N·m] for one step; PyBullet forgets them afterwards."""
        super().step(np.asarray(tau, dtype=np.float64)[None], self._out)


